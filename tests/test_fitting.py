"""Fitts' law fits and kinematic metrics: against numpy, hand-computed and synthetic references, and
over run folders of a real small sweep."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from fittsctl.cli import app, commands as cli
from fittsctl.analysis.fitting import (
    ACTIVE_USAGE,
    FIT_ID_FORMULAS,
    ID_FORMULAS,
    MODES,
    FitOptions,
    NotEnoughTrials,
    TrialRecord,
    fit_line,
    fit_mode,
    fit_records,
    fit_two_part,
    index_of_difficulty,
    peak_delay,
    read_records,
    velocity_peak,
)
from fittsctl.config import load_task
from fittsctl.errors import ConfigError
from fittsctl.runs.stages import run_plan
from fittsctl.runs.storage import Starts
from tests.conftest import CONFIGS, PLANNING_STARTS

@pytest.fixture()
def plan_runs(quick_sweep) -> list[str]:
    """The quick sweep's four plan trials, as fit arguments (a plan-only set of run folders)."""
    return [str(folder) for folder in quick_sweep.plan_folders]


def _record(mode="plan", target=(0.0, 0.45), radius=0.03, durations=(0.3,), peak_times=(0.5,), failure=None, path=None):
    return TrialRecord(
        path=path or f"{mode}-{target}-{radius}", mode=mode, start=(0.0, 0.30), target=target, radius=radius,
        durations=list(durations), peak_speeds=[1.0] * len(durations), peak_times=list(peak_times),
        repeats=len(durations) or 1, failure=failure,
    )


def test_fit_matches_numpy_lstsq_and_the_textbook_standard_errors():
    rng = np.random.default_rng(4)
    ids = rng.uniform(1, 4, 30)
    durations = 0.2 + 0.15 * ids + rng.normal(0, 0.03, 30)
    line = fit_line(ids, durations)
    (a, b), *_ = np.linalg.lstsq(np.column_stack([np.ones(30), ids]), durations, rcond=None)
    assert (line.a, line.b) == pytest.approx((a, b), rel=1e-12)
    sxx = np.sum((ids - ids.mean()) ** 2)
    residual_variance = np.sum((durations - a - b * ids) ** 2) / 28
    assert line.b_stderr == pytest.approx(math.sqrt(residual_variance / sxx), rel=1e-9)
    assert line.a_stderr == pytest.approx(math.sqrt(residual_variance * (1 / 30 + ids.mean() ** 2 / sxx)), rel=1e-9)
    assert line.r2 == pytest.approx(np.corrcoef(ids, durations)[0, 1] ** 2, rel=1e-9)


def test_hand_computed_three_points():
    line = fit_line(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 4.0]))
    # b = Sxy / Sxx = 3 / 2; a = 7/3 - 2 b; SSres = 1/6, SStot = 42/9
    assert (line.a, line.b) == pytest.approx((-2 / 3, 1.5))
    assert line.r2 == pytest.approx(1 - (1 / 6) / (42 / 9))
    assert line.b_stderr == pytest.approx(math.sqrt((1 / 6) / 1 / 2))  # s^2 = SSres / (n - 2), Sxx = 2


def test_r2_of_synthetic_data_with_known_noise():
    rng = np.random.default_rng(11)
    ids = rng.uniform(1, 4, 4000)
    durations = 0.2 + 0.15 * ids + rng.normal(0, 0.02, 4000)
    line = fit_line(ids, durations)
    expected_r2 = 0.15**2 * 0.75 / (0.15**2 * 0.75 + 0.02**2)  # Var(U[1, 4]) = 9 / 12
    assert line.r2 == pytest.approx(expected_r2, abs=0.003)
    assert abs(line.a - 0.2) < 4 * line.a_stderr and abs(line.b - 0.15) < 4 * line.b_stderr


def test_two_points_fit_exactly_without_standard_errors_and_one_point_is_refused():
    line = fit_line(np.array([1.0, 2.0]), np.array([0.3, 0.5]))
    assert (line.a, line.b, line.r2) == pytest.approx((0.1, 0.2, 1.0))
    assert line.a_stderr is None and line.b_stderr is None
    with pytest.raises(NotEnoughTrials):
        fit_line(np.array([1.0]), np.array([0.3]))
    with pytest.raises(NotEnoughTrials):
        fit_line(np.array([2.0, 2.0]), np.array([0.3, 0.4]))


def test_index_of_difficulty_formulas_by_hand():
    assert index_of_difficulty("fitts", 0.15, 0.03) == pytest.approx(math.log2(5))  # 2A/W = 0.3/0.06
    assert index_of_difficulty("shannon", 0.15, 0.03) == pytest.approx(math.log2(3.5))  # A/W + 1
    assert index_of_difficulty("paper-code", 0.15, 0.03) == pytest.approx(math.log2(2.5))  # A/(2r)
    with pytest.raises(ValueError):
        index_of_difficulty("welford", 0.15, 0.03)


def test_skipping_rules_are_recorded():
    records = [
        _record(target=(0.0, 0.40), durations=(0.2,)),
        _record(target=(0.0, 0.50), durations=(0.3,)),
        _record(target=(0.0, 0.60), durations=(1.4,)),
        _record(target=(0.0, 0.31), durations=(0.1,)),  # A = 0.01 < r: ID < 0
        _record(target=(0.0, 0.55), durations=(), failure="solver failure: Maximum_Iterations_Exceeded"),
    ]
    report = fit_records(records, FitOptions(max_duration=1.0))
    reasons = {row["target_y_m"]: row["skip_reason"] for row in report.rows}
    assert reasons[0.4] == reasons[0.5] == ""
    assert reasons[0.6] == "duration 1.4 s > 1 s" and reasons[0.31].startswith("ID -") and "Maximum_Iterations" in reasons[0.55]
    fit = report.to_json()["fits"]["plan"]
    assert fit["n_trials"] == 2 and fit["n_skipped"] == 3
    assert len(report.skipped) == 3
    keep_all = fit_records(records, FitOptions(min_id=-math.inf))
    assert keep_all.to_json()["fits"]["plan"]["n_trials"] == 4


def test_mpc_repeats_are_averaged_before_fitting():
    records = [
        _record("mpc", target=(0.0, 0.40), durations=(0.18, 0.22)),
        _record("mpc", target=(0.0, 0.50), durations=(0.30, 0.26, 0.28)),
        _record("mpc", target=(0.0, 0.60), durations=(0.35,)),
    ]
    report = fit_records(records, FitOptions())
    assert [row["duration_s"] for row in report.rows] == pytest.approx([0.20, 0.28, 0.35])
    assert report.rows[0]["duration_std_s"] == pytest.approx(np.std([0.18, 0.22], ddof=1))
    ids = [index_of_difficulty("fitts", 0.1 * k, 0.03) for k in (1, 2, 3)]
    expected = np.polyfit(ids, [0.20, 0.28, 0.35], 1)
    fit = report.fits["mpc"]
    assert (fit.b, fit.a) == pytest.approx(tuple(expected))
    assert report.metrics["mpc"]["repeat_duration_std_mean_s"] == pytest.approx(
        np.mean([np.std([0.18, 0.22], ddof=1), np.std([0.30, 0.26, 0.28], ddof=1)]))


def test_t_delay_from_constructed_velocity_profiles():
    time = np.linspace(0.0, 0.5, 501)

    def profile(peak_fraction: float) -> np.ndarray:
        s = time / time[-1]
        speed = np.where(s <= peak_fraction, np.sin(np.pi / 2 * s / peak_fraction),
                         np.cos(np.pi / 2 * (s - peak_fraction) / (1 - peak_fraction)))
        return np.column_stack([0.6 * speed, 0.8 * speed])

    peaks = {}
    for target, small, large in (((0.0, 0.4), 0.40, 0.60), ((0.0, 0.5), 0.45, 0.55)):
        for radius, fraction in ((0.03, small), (0.035, 0.5), (0.04, large)):
            speed, normalized = velocity_peak(time, profile(fraction))
            assert speed == pytest.approx(1.0) and normalized == pytest.approx(fraction, abs=1e-3)
            peaks[(target, radius)] = normalized
    records = [_record(target=t, radius=r, peak_times=(p,)) for (t, r), p in peaks.items()]
    delay, targets = peak_delay(records)
    assert targets == 2 and delay == pytest.approx(np.mean([0.60 - 0.40, 0.55 - 0.45]), abs=2e-3)


def test_json_schema_of_a_real_sweep_fit(plan_runs: list[str], tmp_path: Path):
    out, table = tmp_path / "fit.json", tmp_path / "trials.csv"
    result = CliRunner().invoke(app, ["fit", *plan_runs, "--json", "--out", str(out), "--csv", str(table)])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    assert json.loads(out.read_text()) == document
    assert document["id_formula"] == "fitts" and "log2(2A/W)" in document["id_expression"]
    plan = document["fits"]["plan"]
    assert {"a", "b", "r2", "a_stderr", "b_stderr", "n_trials", "n_skipped"} <= set(plan)
    assert plan["n_trials"] == 4 and plan["n_skipped"] == 0 and "mpc" not in document["fits"]
    assert {"duration_s", "peak_speed_m_s", "peak_time_normalized", "t_delay"} <= set(document["metrics"]["plan"])
    assert document["skipped"] == [] and document["reference"]["human_b_range_s_per_bit"] == [0.0393, 0.1987]
    with open(table, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 4
    assert list(rows[0])[:4] == ["trial_id", "mode", "sweep", "path"]
    assert {"duration_s", "radius_m", "distance_m", "id_bits", "peak_speed_m_s", "target_x_m"} <= set(rows[0])
    sweep = Path(plan_runs[0]).parents[1]
    for row, folder in zip(rows, sorted(plan_runs)):
        # as in the sweep's index.csv: the trial id, and the path relative to the sweep folder
        assert row["sweep"] == str(sweep) and row["path"] == f"trials/{Path(folder).name}" == str(Path(folder).relative_to(sweep))
        assert row["trial_id"] == Path(folder).name
        with h5py.File(Path(folder) / "result.h5") as result:
            assert float(row["duration_s"]) == pytest.approx(result.attrs["duration"], rel=1e-12)


def test_fit_over_run_folders_matches_an_independent_reading(quick_sweep):
    ids, durations = [], []
    for result_path in sorted(quick_sweep.out.glob("trials/*/result.h5")):
        with h5py.File(result_path) as result:
            distance = np.linalg.norm(result["task"].attrs["target"] - result["hand/position"][0])
            ids.append(math.log2(2 * distance / (2 * result["task"].attrs["radius"])))
            durations.append(result.attrs["duration"])
    slope, intercept = np.polyfit(ids, durations, 1)
    assert len(ids) == 4
    fit = fit_records(read_records([quick_sweep.out]), FitOptions()).fits["plan"]
    assert (fit.a, fit.b) == pytest.approx((intercept, slope), rel=1e-9)
    assert fit.b > 0  # farther and smaller targets take longer


def test_a_fit_over_one_setting_warns_nothing_and_one_over_two_settings_names_the_setting(quick_sweep, tmp_path: Path):
    records = read_records([quick_sweep.out])
    plans = [record for record in records if record.mode == "plan"]
    assert not [warning for warning in fit_records(plans, FitOptions()).warnings if "pools" in warning]
    # the same sweep's plans beside one plan of another motor noise: two conditions in one fit
    task = load_task(CONFIGS / "reach.yaml", overrides=["motor_noise_std=0.03", "target=[0.0, 0.5]"])
    run_plan(task, tmp_path / "other-noise")
    mixed = plans + read_records([tmp_path / "other-noise"])
    warnings = [warning for warning in fit_records(mixed, FitOptions()).warnings if "pools" in warning]
    assert warnings == ["plan: the fit pools trials that differ in motor_noise_std = 0.03, 0.036; fit each setting apart "
                        "(one run folder or sweep per setting)"]


def test_mpc_run_folder_repeats_form_one_task(tmp_path: Path):
    from fittsctl.runs.stages import run_mpc

    run = run_mpc(load_task(CONFIGS / "reach.yaml", overrides=["mpc.repeats=3"]), tmp_path / "mpc")
    records = read_records([tmp_path])
    assert len(records) == 1 and records[0].mode == "mpc" and records[0].repeats == 3
    assert records[0].duration == pytest.approx(run.summary.duration["mean"])
    assert Path(records[0].path) == tmp_path / "mpc"


def test_bad_inputs(tmp_path: Path, plan_runs: list[str]):
    runner = CliRunner()
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["fit", str(empty)])
    assert result.exit_code == 2 and "no run folders (result.h5) found" in result.stderr
    corrupt = tmp_path / "corrupt" / "result.h5"
    corrupt.parent.mkdir()
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 40)
    result = runner.invoke(app, ["fit", str(corrupt.parent)])
    assert result.exit_code == 2 and "corrupt or incomplete result.h5" in result.stderr and "Traceback" not in result.output
    foreign = tmp_path / "foreign" / "result.h5"
    foreign.parent.mkdir()
    with h5py.File(foreign, "w") as other:
        other.create_dataset("x", data=[1, 2])
    result = runner.invoke(app, ["fit", str(foreign.parent)])
    assert result.exit_code == 2 and "not a fittsctl result" in result.stderr
    result = runner.invoke(app, ["fit", plan_runs[0], "--json"])
    assert result.exit_code == 3 and "cannot fit plan" in result.stderr
    assert "error" in json.loads(result.stdout)["fits"]["plan"]
    assert runner.invoke(app, ["fit", *plan_runs, "--id-formula", "log"]).exit_code == 2
    assert runner.invoke(app, ["fit", *plan_runs, "--mode", "mpc"]).exit_code == 2
    assert runner.invoke(app, ["fit", str(tmp_path / "missing")]).exit_code == 2
    shannon = runner.invoke(app, ["fit", *plan_runs, "--id-formula", "shannon", "--json"])
    assert json.loads(shannon.stdout)["id_formula"] == "shannon"


def test_repeats_of_an_incomplete_mpc_run_are_not_read(tmp_path: Path):
    from fittsctl.config import load_task
    from fittsctl.runs.stages import run_mpc

    run_mpc(load_task(CONFIGS / "reach.yaml", overrides=["mpc.repeats=2"]), tmp_path / "mpc")
    (tmp_path / "mpc" / "summary.json").unlink()  # as if the run had been killed before its summary
    assert read_records([tmp_path / "mpc" / "repeat-000"])[0].repeats == 1  # a repeat given explicitly is read
    with pytest.raises(Exception, match="no run folders"):
        read_records([tmp_path])


def test_a_hand_edited_result_is_a_format_error_not_a_traceback(tmp_path: Path, plan_runs: list[str]):
    import shutil

    edited = tmp_path / "edited"
    shutil.copytree(plan_runs[0], edited)
    with h5py.File(edited / "result.h5", "r+") as result:
        result.attrs["duration"] = "abc"
    outcome = CliRunner().invoke(app, ["fit", str(edited)])
    assert outcome.exit_code == 2 and "not a valid fittsctl result" in outcome.stderr and "Traceback" not in outcome.output
    with h5py.File(edited / "result.h5", "r+") as result:
        result.attrs["duration"] = 0.2
        result["state"][3, 1] = np.nan
    outcome = CliRunner().invoke(app, ["check-noise", str(edited)])
    assert outcome.exit_code == 2 and "/state holds NaN or infinite values" in outcome.stderr


# --- beyond the paper: bound usage, two-part model, effective width ---------------------------------


def _task_axis_of(result: h5py.File) -> np.ndarray:
    direction = result["task"].attrs["target"] - result["hand/position"][0]
    return direction / np.linalg.norm(direction)


def _finite_difference_velocity_jacobian(arm, state: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """dv/dx (2, 4) of the hand velocity by central differences: independent of the model's CasADi Jacobian."""
    columns = []
    for index in range(4):
        offset = np.zeros(4)
        offset[index] = step
        columns.append((np.array(arm.hand_velocity(state + offset)).ravel() - np.array(arm.hand_velocity(state - offset)).ravel()) / (2 * step))
    return np.column_stack(columns)


def test_bound_usage_per_trial_matches_the_stored_covariances(quick_sweep, arm):
    report = fit_records(read_records([quick_sweep.out]), FitOptions())
    rows = {row["trial_id"]: row for row in report.rows}
    assert ACTIVE_USAGE == 0.99
    for result_path in sorted(quick_sweep.out.glob("trials/plan-*/result.h5")):
        row = rows[result_path.parent.name]
        with h5py.File(result_path) as result:
            half_radius = result["task"].attrs["radius"] / 2
            position_std = np.sqrt(np.diag(result["hand/position_covariance"][-1]))
            velocity_jacobian = _finite_difference_velocity_jacobian(arm, result["state"][-1])
            velocity_std = np.sqrt(np.diag(velocity_jacobian @ result["covariance"][-1] @ velocity_jacobian.T))
            half_velocity = result["task"].attrs["velocity_accuracy"] / 2
        assert [row["position_bound_usage_x"], row["position_bound_usage_y"]] == pytest.approx(position_std / half_radius, rel=1e-6)
        assert [row["velocity_bound_usage_x"], row["velocity_bound_usage_y"]] == pytest.approx(velocity_std / half_velocity, rel=1e-5)
        assert row["bound_active"] == (max(position_std / half_radius) >= 0.99)
    # MPC: the last converged plan of each repeat, averaged over the repeats
    for folder in sorted(quick_sweep.out.glob("trials/mpc-*")):
        usages = []
        for result_path in sorted(folder.glob("repeat-*/result.h5")):
            with h5py.File(result_path) as result:
                plans = [result["plans"][name] for name in sorted(result["plans"]) if result["plans"][name].attrs["success"]]
                usages.append(np.sqrt(np.diag(plans[-1]["hand/position_covariance"][-1])) / (result["task"].attrs["radius"] / 2))
        row = rows[folder.name]
        assert [row["position_bound_usage_x"], row["position_bound_usage_y"]] == pytest.approx(np.mean(usages, axis=0), rel=1e-6)
    document = report.to_json()
    for mode in ("plan", "mpc"):
        used = [row for row in report.rows if row["mode"] == mode and row["used"]]
        assert document["fits"][mode]["n_bound_active"] == sum(row["bound_active"] for row in used)
        assert set(document["fits_by_bound"][mode]) == {"active", "inactive"}
        by_bound = document["fits_by_bound"][mode]
        assert by_bound["active"]["n_trials"] + by_bound["inactive"]["n_trials"] == len(used)


def _usage_record(target, radius, duration, usage, mode="plan"):
    record = _record(mode=mode, target=target, radius=radius, durations=(duration,))
    record.position_usage, record.velocity_usage = [usage], [(0.5, 0.5)]
    return record


def test_active_and_inactive_subsets_are_fitted_apart():
    rng = np.random.default_rng(3)
    records = []
    for index, (target_y, radius) in enumerate((y, r) for y in (0.40, 0.45, 0.55, 0.62) for r in (0.015, 0.025, 0.04)):
        usage = (0.3, 1.0) if target_y > 0.5 else (0.8, 0.7 - 0.01 * index)
        records.append(_usage_record((0.0, target_y), radius, 0.15 + 0.1 * target_y + rng.normal(0, 0.01), usage))
    report = fit_records(records, FitOptions())
    document = report.to_json()
    assert document["fits"]["plan"]["n_bound_active"] == 6
    for state, active in (("active", True), ("inactive", False)):
        rows = [row for row in report.rows if row["bound_active"] == active]
        ids, durations = np.array([row["id_bits"] for row in rows]), np.array([row["duration_s"] for row in rows])
        (a, b), *_ = np.linalg.lstsq(np.column_stack([np.ones(len(ids)), ids]), durations, rcond=None)
        entry = document["fits_by_bound"]["plan"][state]
        assert (entry["a"], entry["b"]) == pytest.approx((a, b), rel=1e-10) and entry["n_trials"] == 6
        assert {"a_stderr", "b_stderr", "r2", "id_range", "paper", "in_human_range", "n_skipped"} <= set(entry)
    # one active trial: no line, its count and the reason
    records[-1].position_usage = [(0.2, 0.2)]
    lonely = fit_records([records[0], records[6], records[-1]], FitOptions()).to_json()["fits_by_bound"]["plan"]
    assert lonely["active"]["n_trials"] == 1 and "no line to fit" in lonely["active"]["error"]
    assert lonely["inactive"]["n_trials"] == 2 and "a" in lonely["inactive"]


def _two_part_data(b_distance: float, b_width: float, noise: float, seed: int):
    rng = np.random.default_rng(seed)
    distances, widths = np.meshgrid([0.08, 0.12, 0.18, 0.25], [0.016, 0.024, 0.04, 0.06, 0.08])
    distances, widths = np.repeat(distances.ravel(), 3), np.repeat(widths.ravel(), 3)
    durations = 0.3 + b_distance * np.log2(distances) - b_width * np.log2(widths) + rng.normal(0, noise, len(distances))
    return distances, widths, durations


def _textbook_two_part(distances, widths, durations):
    design = np.column_stack([np.ones(len(durations)), np.log2(distances), -np.log2(widths)])
    coefficients = np.linalg.lstsq(design, durations, rcond=None)[0]
    residuals = durations - design @ coefficients
    covariance = residuals @ residuals / (len(durations) - 3) * np.linalg.inv(design.T @ design)
    r2 = 1 - residuals @ residuals / np.sum((durations - durations.mean()) ** 2)
    return coefficients, covariance, r2


@pytest.mark.parametrize(("b_distance", "b_width", "differ"), [(0.18, 0.06, True), (0.12, 0.12, False)])
def test_two_part_model_against_numpy_and_the_textbook_covariance(b_distance, b_width, differ):
    distances, widths, durations = _two_part_data(b_distance, b_width, 0.01, seed=5)
    fit = fit_two_part(distances, widths, durations)
    coefficients, covariance, r2 = _textbook_two_part(distances, widths, durations)
    assert (fit.a, fit.b_A, fit.b_W) == pytest.approx(tuple(coefficients), rel=1e-10)
    assert (fit.a_stderr, fit.b_A_stderr, fit.b_W_stderr) == pytest.approx(tuple(np.sqrt(np.diag(covariance))), rel=1e-9)
    assert fit.r2 == pytest.approx(r2, rel=1e-12) and fit.n == 60
    assert abs(fit.b_A - b_distance) < 4 * fit.b_A_stderr and abs(fit.b_W - b_width) < 4 * fit.b_W_stderr
    difference_stderr = math.sqrt(covariance[1, 1] + covariance[2, 2] - 2 * covariance[1, 2])
    assert fit.slopes_differ == (abs(fit.b_A - fit.b_W) > 2 * difference_stderr) == differ


def test_slopes_differ_uses_the_covariance_of_the_two_slopes():
    # widths growing with the distance: log2(A) and log2(W) correlate, so the slope estimates co-vary and the
    # standard error of b_A - b_W is well below sqrt(se_A^2 + se_W^2)
    distances = np.repeat([0.08, 0.12, 0.18, 0.25], 3)
    widths = distances / 5 * np.tile([0.7, 1.0, 1.4], 4)
    durations = 0.3 + 0.15 * np.log2(distances) - 0.10 * np.log2(widths) + np.random.default_rng(3).normal(0, 0.02, 12)
    fit = fit_two_part(distances, widths, durations)
    _, covariance, _ = _textbook_two_part(distances, widths, durations)
    difference = abs(fit.b_A - fit.b_W)
    assert difference > 2 * math.sqrt(covariance[1, 1] + covariance[2, 2] - 2 * covariance[1, 2])
    assert difference < 2 * math.sqrt(fit.b_A_stderr**2 + fit.b_W_stderr**2)  # ignoring the covariance would say "same"
    assert fit.slopes_differ


def test_two_part_model_refuses_too_few_trials_and_an_inseparable_design():
    distances, widths, durations = _two_part_data(0.15, 0.1, 0.01, seed=1)
    with pytest.raises(NotEnoughTrials, match="at least 4"):
        fit_two_part(distances[:3], widths[:3], durations[:3])
    with pytest.raises(NotEnoughTrials, match="1 distance"):
        fit_two_part(np.full(6, 0.1), widths[:6] * np.arange(1, 7), durations[:6])
    with pytest.raises(NotEnoughTrials, match="cannot be separated"):
        fit_two_part(distances[:5], distances[:5] / 5, durations[:5])  # W proportional to A
    records = [_record(target=(0.0, 0.30 + distance), radius=0.02, durations=(0.3,)) for distance in (0.1, 0.2, 0.3, 0.4)]
    document = fit_records(records, FitOptions()).to_json()
    assert "1 width" in document["two_part"]["plan"]["error"]


def test_two_part_of_the_report_is_that_of_the_used_trials():
    distances, widths, durations = _two_part_data(0.16, 0.08, 0.01, seed=9)
    records = [_record(target=(0.0, 0.30 + a), radius=w / 2, durations=(d,)) for a, w, d in zip(distances, widths, durations)]
    two_part = fit_records(records, FitOptions()).to_json()["two_part"]["plan"]
    coefficients, covariance, _ = _textbook_two_part(distances, widths, durations)
    assert (two_part["a"], two_part["b_A"], two_part["b_W"]) == pytest.approx(tuple(coefficients), rel=1e-8)
    assert set(two_part) == {"a", "b_A", "b_W", "a_stderr", "b_A_stderr", "b_W_stderr", "r2", "n", "difference_stderr", "slopes_differ"}


def test_effective_width_of_plans_matches_the_stored_covariance(quick_sweep, plan_runs):
    result = CliRunner().invoke(app, ["fit", *plan_runs, "--id-formula", "effective", "--json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    assert document["id_formula"] == "effective" and "W_e = 4.133 SD" in document["id_expression"]
    report = fit_records(read_records([Path(folder) for folder in plan_runs]), FitOptions(id_formula="effective"))
    throughputs = []
    for row in report.rows:
        with h5py.File(Path(plan_runs[0]).parents[1] / row["path"] / "result.h5") as stored:
            axis = _task_axis_of(stored)
            sd = math.sqrt(axis @ stored["hand/position_covariance"][-1] @ axis)
            amplitude = (stored["hand/position"][-1] - stored["hand/position"][0]) @ axis
            duration = stored.attrs["duration"]
        effective_id = math.log2(amplitude / (4.133 * sd) + 1)
        assert row["effective_width_m"] == pytest.approx(4.133 * sd, rel=1e-6)
        assert row["id_effective_bits"] == pytest.approx(effective_id, rel=1e-6) == row["id_bits"]
        assert row["throughput_bits_s"] == pytest.approx(effective_id / duration, rel=1e-6)
        assert row["effective_width_source"] == "covariance"
        throughputs.append(effective_id / duration)
    ids = [row["id_bits"] for row in report.rows]
    slope, intercept = np.polyfit(ids, [row["duration_s"] for row in report.rows], 1)
    assert (document["fits"]["plan"]["a"], document["fits"]["plan"]["b"]) == pytest.approx((intercept, slope), rel=1e-6)
    assert document["throughput"]["plan"] == pytest.approx(
        {"mean": np.mean(throughputs), "std": np.std(throughputs, ddof=1), "n": 4}, rel=1e-6
    )
    assert document["warnings"] == []


def test_effective_width_of_mpc_comes_from_the_repeats_end_points_with_a_warning(quick_sweep):
    runner_result = CliRunner().invoke(app, ["fit", str(quick_sweep.out), "--mode", "mpc", "--json"])
    assert runner_result.exit_code == 0, runner_result.output
    document = json.loads(runner_result.stdout)
    assert len(document["warnings"]) == 1 and "fewer than 10 repeats" in document["warnings"][0]
    assert "warning: mpc" in runner_result.stderr
    rows = {row["trial_id"]: row for row in fit_records(read_records([quick_sweep.out], ("mpc",)), FitOptions()).rows}
    for folder in sorted(quick_sweep.out.glob("trials/mpc-*")):
        projected = []
        for result_path in sorted(folder.glob("repeat-*/result.h5")):
            with h5py.File(result_path) as stored:
                projected.append((stored["hand/position"][-1] - stored["hand/position"][0]) @ _task_axis_of(stored))
        row = rows[folder.name]
        assert len(projected) == 2 and row["effective_width_source"] == "repeats"
        assert row["effective_sd_m"] == pytest.approx(np.std(projected, ddof=1), rel=1e-9)
        assert row["effective_amplitude_m"] == pytest.approx(np.mean(projected), rel=1e-12)


def test_effective_width_of_a_checked_plan_comes_from_its_samples(tmp_path: Path, plan_runs: list[str]):
    import shutil

    checked = tmp_path / "checked"
    shutil.copytree(plan_runs[2], checked)
    with h5py.File(checked / "result.h5", "r+") as stored:
        start = stored["hand/position"][0]
        axis = _task_axis_of(stored)
        along = np.array([0.240, 0.252, 0.247, 0.255, 0.249, 0.244])
        end_points = start + np.outer(along, axis) + np.outer([0.01, -0.02, 0.0, 0.03, -0.01, 0.02], [-axis[1], axis[0]])
        stored.create_group("check_noise").create_dataset("end_points", data=end_points)
    (row,) = fit_records(read_records([checked]), FitOptions(id_formula="effective")).rows
    assert row["effective_width_source"] == "check-noise samples"
    assert row["effective_sd_m"] == pytest.approx(np.std(along, ddof=1), rel=1e-9)
    assert row["id_bits"] == pytest.approx(math.log2(along.mean() / (4.133 * np.std(along, ddof=1)) + 1), rel=1e-9)


def test_a_trial_without_an_effective_width_is_skipped_with_the_reason():
    single = _record(mode="mpc", target=(0.0, 0.45), durations=(0.3,))
    single.end_points = [(0.0, 0.449)]
    rows = fit_records([single], FitOptions(id_formula="effective")).rows
    assert not rows[0]["used"] and rows[0]["skip_reason"].startswith("no effective width")
    assert rows[0]["throughput_bits_s"] != rows[0]["throughput_bits_s"]  # NaN


def test_the_fit_id_formulas_extend_the_nominal_ones():
    assert list(FIT_ID_FORMULAS)[:-1] == list(ID_FORMULAS) and list(FIT_ID_FORMULAS)[-1] == "effective"
    with pytest.raises(ValueError, match="unknown ID formula"):
        fit_records([_record()], FitOptions(id_formula="welford"))


def test_the_fit_tables_show_the_bound_subsets_and_the_two_part_model(quick_sweep):
    result = CliRunner().invoke(app, ["fit", str(quick_sweep.out), "--json"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    active_rows = [line for line in result.stderr.splitlines() if line.startswith("|   active ")]
    inactive_rows = [line for line in result.stderr.splitlines() if line.startswith("|   inactive ")]
    assert len(active_rows) == len(inactive_rows) == 2  # one of each per mode
    plan_row = next(line for line in result.stderr.splitlines() if line.startswith("| plan "))
    assert plan_row.split("|")[4].strip() == str(document["fits"]["plan"]["n_bound_active"])
    assert "two-part model" in result.stderr and f"{document['two_part']['plan']['b_A']:.3f}" in result.stderr


@pytest.mark.parametrize(
    "usage, axis",
    [((0.9899, 0.5), ""), ((0.5, 0.99), "y"), ((1.0, 0.999), "x"), ((0.3, 0.98999), ""), ((math.nan, 1.0), "")],
)
def test_the_bound_is_active_from_a_usage_of_0_99_on_the_axis_at_its_bound(usage, axis):
    from fittsctl.analysis.fitting import ACTIVE_USAGE, binding_axis

    assert ACTIVE_USAGE == 0.99
    assert binding_axis(np.array(usage)) == axis


def test_the_two_part_fit_recovers_exact_coefficients_and_the_se_of_their_difference():
    """Noise-free data: the coefficients exactly, R^2 = 1, zero standard errors; then one hand-made residual
    pattern whose difference SE is computed from the textbook formula written out in full."""
    from fittsctl.analysis.fitting import fit_two_part

    distances = np.array([0.1, 0.1, 0.2, 0.2, 0.4, 0.4])
    widths = np.array([0.02, 0.04, 0.02, 0.08, 0.04, 0.08])
    exact = 0.3 + 0.08 * np.log2(distances) - 0.05 * np.log2(widths)
    fit = fit_two_part(distances, widths, exact)
    assert (fit.a, fit.b_A, fit.b_W) == pytest.approx((0.3, 0.08, 0.05), abs=1e-12)
    assert fit.r2 == pytest.approx(1.0) and fit.difference_stderr == pytest.approx(0.0, abs=1e-9) and fit.slopes_differ
    noise = np.array([0.004, -0.003, -0.002, 0.003, 0.001, -0.003])
    noisy = fit_two_part(distances, widths, exact + noise)
    design = np.column_stack([np.ones(6), np.log2(distances), -np.log2(widths)])
    coefficients = np.linalg.solve(design.T @ design, design.T @ (exact + noise))
    residual = exact + noise - design @ coefficients
    covariance = residual @ residual / 3 * np.linalg.inv(design.T @ design)
    assert noisy.difference_stderr == pytest.approx(math.sqrt(covariance[1, 1] + covariance[2, 2] - 2 * covariance[1, 2]))


@pytest.mark.parametrize("paper_mode, new_mode, paper", [
    ("plan", "plan-feedback", {"a": 0.25, "b": 0.19, "r2": 0.81}),
    ("mpc", "mpc-ekf", {"a": 0.30, "b": 0.13, "r2": 0.72}),
])
def test_a_feedback_plan_and_mpc_with_an_ekf_are_modes_of_their_own_without_a_paper_reference(paper_mode, new_mode, paper):
    # two tasks per mode: MD 0.3 s at ID log2(2 * 0.15 / 0.06) and 0.4 s at ID log2(2 * 0.15 / 0.02) -> b = 0.1 / log2(3)
    records = [
        _record(mode, radius=radius, durations=(duration,))
        for mode in (paper_mode, new_mode) for radius, duration in ((0.03, 0.3), (0.01, 0.4))
    ]
    document = fit_records(records, FitOptions()).to_json()
    assert list(document["fits"]) == [paper_mode, new_mode]
    assert document["fits"][new_mode]["b"] == pytest.approx(0.1 / math.log2(3))
    assert document["fits"][new_mode]["paper"] is None
    assert document["fits"][paper_mode]["paper"] == paper
    assert document["options"]["mpc_success"] == "stop"
    assert fit_mode("plan", "open-loop", "ekf") == "plan" and fit_mode("plan", "feedback", "ekf") == "plan-feedback"
    assert MODES == ("plan", "plan-feedback", "mpc", "mpc-ekf")
    with pytest.raises(ValueError, match="unknown MPC success 'maybe'"):
        fit_records(records, FitOptions(mpc_success="maybe"))


def test_fit_names_the_formulations_of_a_sweep_plan_and_plan_feedback(tmp_path: Path, formulation_sweep):
    out, table = tmp_path / "fit.json", tmp_path / "trials.csv"
    result = CliRunner().invoke(app, ["fit", str(formulation_sweep.out), "--out", str(out), "--csv", str(table)])
    assert result.exit_code == 3  # one task per mode: no line, but the report is written
    document = json.loads(out.read_text())
    assert list(document["fits"]) == ["plan", "plan-feedback"]
    assert all(entry["n_trials"] == 1 for entry in document["fits"].values())
    with table.open() as handle:
        rows = {row["trial_id"]: row["mode"] for row in csv.DictReader(handle)}
    assert rows == {formulation_sweep.folder("open-loop").name: "plan", formulation_sweep.folder("feedback").name: "plan-feedback"}
    only = CliRunner().invoke(app, ["fit", str(formulation_sweep.out), "--mode", "plan-feedback", "--json"])
    assert list(json.loads(only.stdout)["fits"]) == ["plan-feedback"]
    assert "cannot fit plan-feedback" in only.stderr


def _starts_by_hand(folder: Path) -> dict:
    """One trial of the planning sweep read directly: its /starts, the stored target and radius, and its
    Fitts ID log2(2A / W) = log2(A / r) with A from the configured start hand position (docs/MODEL.md)."""
    with h5py.File(folder / "result.h5", "r") as result:
        starts = {name: result["starts"][name][:] for name in ("duration", "objective", "success", "optimum")}
        root_duration = float(result.attrs["duration"])
    config = yaml.safe_load((folder / "config.yaml").read_text())
    distance = math.dist(config["start"]["hand"], config["target"])
    converged = starts["duration"][starts["success"].astype(bool)]
    objectives = np.where(starts["success"].astype(bool), starts["objective"], np.inf)
    return {
        "trial_id": folder.name, "distance": distance, "radius": config["radius"], "id": math.log2(distance / config["radius"]),
        "root_duration": root_duration, "mean_duration": float(converged.mean()),
        "best_duration": float(starts["duration"][int(np.argmin(objectives))]),
        "at_best": float(np.mean(starts["optimum"] == 0)), "optima": len(set(starts["optimum"][starts["optimum"] >= 0].tolist())),
        "std_duration": float(np.std(converged, ddof=1)), "starts": len(starts["duration"]), "converged": len(converged),
    }


def _planning_fit(planning_sweep, *options: str, csv_path: Path | None = None) -> dict:
    arguments = ["fit", str(planning_sweep.out), "--json", *options] + (["--csv", str(csv_path)] if csv_path else [])
    result = CliRunner().invoke(app, arguments)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_planning_mean_fits_the_mean_over_the_converged_starts_against_a_hand_computation(planning_sweep, tmp_path: Path):
    trials = [_starts_by_hand(folder) for folder in sorted((planning_sweep.out / "trials").glob("plan-*"))]
    assert len(trials) == 4 and all(trial["starts"] == PLANNING_STARTS and trial["converged"] >= 2 for trial in trials)
    table = tmp_path / "trials.csv"
    document = _planning_fit(planning_sweep, "--planning", "mean", csv_path=table)
    assert document["planning"] == "mean"
    ids = np.array([trial["id"] for trial in trials])
    design = np.column_stack([np.ones(len(ids)), ids])
    (a, b), *_ = np.linalg.lstsq(design, np.array([trial["mean_duration"] for trial in trials]), rcond=None)
    fit = document["fits"]["plan"]
    assert (fit["a"], fit["b"]) == pytest.approx((a, b), rel=1e-9)
    planning = fit["planning"]
    assert planning["n_trials"] == 4
    for name, key in (("duration_mean_over_starts_s", "mean_duration"), ("starts_at_best_fraction", "at_best"), ("optima", "optima")):
        values = np.array([trial[key] for trial in trials], float)
        (_, slope), *_ = np.linalg.lstsq(design, values, rcond=None)
        entry = planning[name]
        assert entry["mean"] == pytest.approx(values.mean(), rel=1e-12)
        assert entry["against_id"]["slope_per_bit"] == pytest.approx(slope, rel=1e-9, abs=1e-12)
        if np.ptp(values) > 0:
            assert entry["against_id"]["r"] == pytest.approx(np.corrcoef(ids, values)[0, 1], rel=1e-9)
        else:
            assert entry["against_id"]["r"] is None
        # two distances (0.10 and 0.25 m), two radii each: the slope is the difference quotient
        by_distance = {}
        for trial in trials:
            by_distance.setdefault(round(trial["distance"], 6), []).append(trial)
        quotients = []
        for group in by_distance.values():
            small, large = sorted(group, key=lambda trial: trial["radius"])
            quotients.append((large[key] - small[key]) / (large["radius"] - small["radius"]))
        radius = entry["against_radius"]
        assert [item["n_trials"] for item in radius["by_distance"]] == [2, 2]
        assert [item["slope_per_m"] for item in radius["by_distance"]] == pytest.approx(quotients, rel=1e-9, abs=1e-9)
        assert radius["mean_slope_per_m"] == pytest.approx(np.mean(quotients), rel=1e-9, abs=1e-9)
    with table.open() as handle:
        rows = {row["trial_id"]: row for row in csv.DictReader(handle)}
    for trial in trials:
        row = rows[trial["trial_id"]]
        assert (int(row["starts"]), int(row["converged_starts"]), int(row["optima"])) == (trial["starts"], trial["converged"], trial["optima"])
        assert float(row["starts_at_best_fraction"]) == pytest.approx(trial["at_best"])
        assert float(row["duration_mean_over_starts_s"]) == pytest.approx(trial["mean_duration"], rel=1e-12)
        assert float(row["duration_std_over_starts_s"]) == pytest.approx(trial["std_duration"], rel=1e-9, abs=1e-15)
        assert float(row["duration_s"]) == pytest.approx(trial["mean_duration"], rel=1e-12)


def test_planning_selected_is_the_default_and_best_is_the_least_cost_converged_start(planning_sweep, tmp_path: Path):
    trials = {trial["trial_id"]: trial for trial in map(_starts_by_hand, sorted((planning_sweep.out / "trials").glob("plan-*")))}
    default, selected = _planning_fit(planning_sweep), _planning_fit(planning_sweep, "--planning", "selected")
    assert default == selected and default["planning"] == "selected"
    for planning, key in (("selected", "root_duration"), ("best", "best_duration")):
        table = tmp_path / f"{planning}.csv"
        _planning_fit(planning_sweep, "--planning", planning, csv_path=table)
        with table.open() as handle:
            durations = {row["trial_id"]: float(row["duration_s"]) for row in csv.DictReader(handle)}
        assert durations == pytest.approx({name: trial[key] for name, trial in trials.items()}, rel=1e-12)


def test_an_unknown_planning_duration_is_one_line_and_exit_2(tmp_path: Path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["fittsctl", "fit", str(tmp_path), "--planning", "worst"])
    with pytest.raises(SystemExit) as stopped:
        cli.run()
    error = capsys.readouterr().err
    assert stopped.value.code == 2 and len(error.strip().splitlines()) == 1, error
    assert "'--planning': 'worst' is not one of 'selected', 'mean', 'best'" in error


def test_best_skips_failed_starts_and_runs_without_starts_keep_their_duration():
    # start 0 failed at the lowest cost, start 2 is the least-cost converged one, start 1 was selected
    starts = Starts(
        duration=np.array([0.2, 0.5, 0.4, 0.9]), objective=np.array([1.0, 3.0, 2.0, 2.5]),
        success=np.array([False, True, True, True]), return_status=["Maximum_Iterations_Exceeded"] + ["Solve_Succeeded"] * 3,
        iterations=np.array([300, 20, 25, 30]), solve_time_s=np.ones(4), optimum=np.array([-1, 2, 0, 1]), selected=1, plans=[],
    )
    with_starts = _record(durations=(0.5,))
    with_starts.starts = starts
    without = _record(radius=0.01, durations=(0.3,))
    for planning, expected in (("selected", 0.5), ("mean", 0.6), ("best", 0.4)):
        report = fit_records([with_starts, without], FitOptions(planning=planning))
        assert [row["duration_s"] for row in report.rows] == pytest.approx([expected, 0.3])
    row = report.rows[0]
    assert (row["starts"], row["converged_starts"], row["optima"], row["starts_at_best_fraction"]) == (4, 3, 3, 0.25)
    assert row["duration_std_over_starts_s"] == pytest.approx(math.sqrt((0.1**2 + 0.2**2 + 0.3**2) / 2))
    assert math.isnan(report.rows[1]["starts"]) and math.isnan(report.rows[1]["duration_mean_over_starts_s"])
    assert report.to_json()["fits"]["plan"]["planning"]["n_trials"] == 1
    assert "planning" not in fit_records([without], FitOptions()).to_json()["fits"]["plan"]


# --- MPC with an EKF (issue 16): mode mpc-ekf and --mpc-success -------------------------------------


@pytest.fixture(scope="module")
def ekf_runs(tmp_path_factory) -> tuple[Path, Path]:
    """One reach run by the true-state MPC and by MPC with an EKF, two repeats each: (mpc folder, ekf folder)."""
    from fittsctl.config import load_task
    from fittsctl.runs.stages import run_mpc

    root = tmp_path_factory.mktemp("ekf-runs")
    task = load_task(CONFIGS / "reach.yaml")
    run_mpc(task.with_changes(**{"mpc.repeats": 2}), root / "mpc")
    run_mpc(task.with_changes(**{"mpc.estimator": "ekf", "mpc.repeats": 2}), root / "ekf")
    return root / "mpc", root / "ekf"


def _repeat_attrs(folder: Path) -> list[dict]:
    """Per repeat of an MPC run folder, read with h5py: duration, reached, true_end_inside (if stored) and the
    distance of the last hand position to the stored target (m)."""
    repeats = []
    for path in sorted(folder.glob("repeat-*/result.h5")):
        with h5py.File(path) as result:
            attrs = dict(result.attrs)
            distance = math.dist(result["hand/position"][-1], result["task"].attrs["target"])
        repeats.append({"duration": float(attrs["duration"]), "reached": bool(attrs["reached"]),
                        "true_end_inside": attrs.get("true_end_inside"), "distance": distance})
    return repeats


def _copy_with_inside(source: Path, destination: Path, inside: list[bool | None]) -> Path:
    """A copy of an MPC run folder whose repeats' root attribute ``true_end_inside`` is set (None: deleted, as
    an older version wrote it)."""
    import shutil

    shutil.copytree(source, destination)
    for path, value in zip(sorted(destination.glob("repeat-*/result.h5")), inside):
        with h5py.File(path, "r+") as result:
            if value is None:
                del result.attrs["true_end_inside"]
            else:
                result.attrs["true_end_inside"] = value
    return destination


def test_fit_mode_names_mpc_with_an_ekf_apart():
    assert fit_mode("mpc", "open-loop", "ekf") == "mpc-ekf"
    assert fit_mode("mpc", "open-loop") == fit_mode("mpc", "open-loop", "true-state") == "mpc"
    assert fit_mode("plan", "open-loop", "ekf") == "plan" and fit_mode("plan", "feedback", "ekf") == "plan-feedback"
    assert MODES == ("plan", "plan-feedback", "mpc", "mpc-ekf")


def test_an_ekf_run_and_a_true_state_run_are_fitted_as_two_modes(ekf_runs):
    mpc, ekf = ekf_runs
    records = read_records([mpc.parent])
    assert [(record.mode, record.repeats) for record in records] == [("mpc", 2), ("mpc-ekf", 2)]
    report = fit_records(records, FitOptions())
    for record, folder in zip(records, (mpc, ekf)):
        repeats = _repeat_attrs(folder)
        assert all(repeat["reached"] for repeat in repeats)
        assert record.durations == pytest.approx([repeat["duration"] for repeat in repeats])
        metrics = report.metrics[record.mode]
        inside = [bool(repeat["true_end_inside"]) for repeat in repeats]
        assert metrics["true_inside_fraction"] == pytest.approx(sum(inside) / 2)
        assert metrics["end_error_m"]["n"] == 2
        assert metrics["end_error_m"]["mean"] == pytest.approx(np.mean([repeat["distance"] for repeat in repeats]), abs=1e-9)
    assert "true_inside_fraction" not in fit_records([_record()], FitOptions()).metrics["plan"]
    only = CliRunner().invoke(app, ["fit", str(mpc.parent), "--mode", "mpc-ekf", "--json"])
    assert only.exit_code == 3 and "cannot fit mpc-ekf" in only.stderr  # one task: no line
    assert list(json.loads(only.stdout)["fits"]) == ["mpc-ekf"]


def test_mpc_success_true_uses_only_the_repeats_truly_inside(ekf_runs, tmp_path: Path):
    _, ekf = ekf_runs
    repeats = _repeat_attrs(ekf)
    assert all(repeat["reached"] for repeat in repeats)
    one_outside = _copy_with_inside(ekf, tmp_path / "one-outside", [True, False])
    stop = fit_records(read_records([one_outside]), FitOptions()).rows[0]
    assert (stop["repeats_used"], stop["repeats_true_inside"]) == (2, 1)
    assert stop["duration_s"] == pytest.approx(np.mean([repeat["duration"] for repeat in repeats]))
    true = fit_records(read_records([one_outside]), FitOptions(mpc_success="true"))
    row = true.rows[0]
    assert row["used"] and row["repeats"] == 2 and row["repeats_used"] == 1
    assert row["duration_s"] == pytest.approx(repeats[0]["duration"])
    assert row["end_error_m"] == pytest.approx(repeats[0]["distance"], abs=1e-9)
    assert true.metrics["mpc-ekf"]["true_inside_fraction"] == 0.5 and true.metrics["mpc-ekf"]["end_error_m"]["n"] == 1

    all_outside = _copy_with_inside(ekf, tmp_path / "all-outside", [False, False])
    skipped = fit_records(read_records([all_outside]), FitOptions(mpc_success="true"))
    assert skipped.skipped[0]["reason"] == "reached by the estimate but the true end point is outside the target (2 reached repeat(s))"
    assert skipped.metrics["mpc-ekf"]["true_inside_fraction"] == 0.0 and skipped.metrics["mpc-ekf"]["end_error_m"] is None
    assert fit_records(read_records([all_outside]), FitOptions()).rows[0]["repeats_used"] == 2

    older = _copy_with_inside(ekf, tmp_path / "older", [None, False])  # repeat 0 without the attribute counts as inside
    row = fit_records(read_records([older]), FitOptions(mpc_success="true")).rows[0]
    assert row["repeats_used"] == 1 and row["duration_s"] == pytest.approx(repeats[0]["duration"])

    outcome = CliRunner().invoke(app, ["fit", str(one_outside), "--mpc-success", "true", "--json"])
    document = json.loads(outcome.stdout)
    assert document["options"]["mpc_success"] == "true"
    assert document["metrics"]["mpc-ekf"]["duration_s"]["mean"] == pytest.approx(repeats[0]["duration"])
    assert "MPC repeats used: true" in outcome.stderr


def _two_part(b_distance, b_width, b_distance_se, b_width_se, difference_se):
    from fittsctl.analysis.fitting import TwoPartFit

    differ = abs(b_distance - b_width) > 2 * difference_se
    return TwoPartFit(0.1, b_distance, b_width, 0.01, b_distance_se, b_width_se, 0.9, 128, difference_se, differ)


@pytest.mark.parametrize(
    "two_part, active, conclusion, words",
    [
        # the paper's grid, plans: slopes 0.069 and 0.028 with a difference SE of 0.011
        (_two_part(0.069, 0.028, 0.002, 0.011, 0.011), 51, "rejected", ["rejected", "distance explains most", "51 of 128"]),
        # width weighs more than distance
        (_two_part(0.03, 0.09, 0.005, 0.005, 0.007), 100, "rejected", ["width explains most"]),
        # a feedback plan without a width effect: b_W = 0.004 +- 0.01
        (_two_part(0.07, 0.004, 0.002, 0.01, 0.01), 0, "rejected", ["no width effect"]),
        # one slope, the bound active in 100 of 128: Fitts' law
        (_two_part(0.10, 0.095, 0.005, 0.006, 0.007), 100, "consistent", ["consistent with Fitts' law", "100 of 128"]),
        # one slope, but the bound rarely active
        (_two_part(0.10, 0.095, 0.005, 0.006, 0.007), 64, "inconclusive", ["64 of 128", "does not limit most"]),
        # slopes that agree only because b_W is uncertain
        (_two_part(0.08, 0.035, 0.011, 0.035, 0.036), 100, "inconclusive", ["too uncertain"]),
    ],
)
def test_the_verdict_follows_the_two_part_slopes_and_the_bound_count(two_part, active, conclusion, words):
    from fittsctl.analysis.fitting import VERDICTS, fitts_verdict

    verdict = fitts_verdict(two_part, 128, active)
    assert verdict.conclusion == conclusion and conclusion in VERDICTS
    assert f"b_A = {two_part.b_A:.3f} ± {two_part.b_A_stderr:.3f} s/bit" in verdict.text
    for word in words:
        assert word in verdict.text
    assert fitts_verdict("2 usable trial(s): the two-part model needs at least 4", 2, 0).conclusion == "no-verdict"
    assert fitts_verdict(_two_part(math.nan, 0.03, 0.01, 0.01, 0.01), 128, 100).conclusion == "no-verdict"


def test_the_verdict_counts_the_bound_over_the_trials_whose_usage_is_known():
    from fittsctl.analysis.fitting import fitts_verdict

    two_part = _two_part(0.10, 0.095, 0.005, 0.006, 0.007)
    # 60 active of 128, but 28 without a covariance: 60 of the 100 known is most
    verdict = fitts_verdict(two_part, 128, 60, bound_unknown=28)
    assert verdict.conclusion == "consistent" and "active in 60 of 100 trials, unknown in 28 (no covariance)" in verdict.text
    assert fitts_verdict(two_part, 128, 60).conclusion == "inconclusive"


def test_the_python_api_reads_the_old_name_of_the_paper_code_formula(plan_runs: list[str]):
    from fittsctl.analysis.fitting import fit_runs

    old, new = fit_runs(plan_runs, FitOptions(id_formula="seed")), fit_runs(plan_runs, FitOptions(id_formula="paper-code"))
    assert old.options.id_formula == "paper-code" and old.to_json()["fits"] == new.to_json()["fits"]


def test_fit_ends_with_one_verdict_line_per_mode_and_stores_it(quick_sweep, tmp_path: Path):
    out = tmp_path / "fit.json"
    result = CliRunner().invoke(app, ["fit", str(quick_sweep.out), "--out", str(out)])
    assert result.exit_code == 0, result.output
    document = json.loads(out.read_text())
    assert set(document["verdict"]) == set(document["fits"]) == {"plan", "mpc"}
    last = result.stderr.strip().splitlines()[-2:]
    for line, (mode, verdict) in zip(last, document["verdict"].items()):
        assert line == f"{mode}: {verdict['text']}"
        two_part = document["two_part"][mode]
        # the conclusion follows from the stored slopes and bound count, recomputed here
        if abs(two_part["b_A"] - two_part["b_W"]) > 2 * two_part["difference_stderr"]:
            assert verdict["conclusion"] == "rejected"
        else:
            assert verdict["conclusion"] == "inconclusive" if (
                abs(two_part["b_W"]) <= 2 * two_part["b_W_stderr"] or 2 * document["fits"][mode]["n_bound_active"] <= two_part["n"]
            ) else "consistent"


def test_fit_tables_in_a_log_file_are_plain_text_and_never_cut(quick_sweep):
    result = CliRunner().invoke(app, ["fit", str(quick_sweep.out)], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert "…" not in result.stderr and "│" not in result.stderr  # no rich ellipsis, no box drawing
    plan_row = next(line for line in lines if line.startswith("| plan "))
    assert "0.25, 0.19, 0.81" in plan_row  # the paper column whole, on the row's own line
    header = next(line for line in lines if line.startswith("| mode ") and "paper a, b, R^2" in line)
    assert len(header) > 80 and len(plan_row) == len(header)


def test_a_fit_through_two_distinct_ids_says_so_instead_of_a_perfect_r2(tmp_path: Path):
    from fittsctl.analysis.fitting import r2_text

    records = [_record(target=(0.0, 0.45), radius=0.03, durations=(0.20,), path="a"),
               _record(target=(0.0, 0.45), radius=0.03, durations=(0.22,), path="b"),
               _record(target=(0.0, 0.55), radius=0.03, durations=(0.30,), path="c")]
    report = fit_records(records, FitOptions(modes=("plan",)))
    entry = report.to_json()["fits"]["plan"]
    assert entry["distinct_ids"] == 2 and entry["n_trials"] == 3
    assert r2_text(entry["r2"], 2) == "- (2 IDs: no test of a line)"
    three = fit_records([*records, _record(target=(0.0, 0.60), durations=(0.35,), path="d")], FitOptions(modes=("plan",)))
    assert three.fits["plan"].distinct_ids == 3 and r2_text(three.fits["plan"].r2, 3) == f"{three.fits['plan'].r2:.3f}"
    # IDs equal but for rounding are one ID: A = 0.1 m, r = 0.03 m and A = 0.2 m, r = 0.06 m
    same = fit_line(np.array([index_of_difficulty("fitts", 0.1, 0.03), index_of_difficulty("fitts", 0.2, 0.06), 3.0]),
                    np.array([0.2, 0.21, 0.3]))
    assert same.distinct_ids == 2


def test_the_quick_sweep_active_subset_prints_no_r2_through_two_ids(quick_sweep):
    """In the quick sweep each bound subset of the plans holds two distances: the table says so."""
    result = CliRunner().invoke(app, ["fit", str(quick_sweep.out), "--mode", "plan", "--json"])
    document = json.loads(result.stdout)
    for state in ("active", "inactive"):
        entry = document["fits_by_bound"]["plan"][state]
        row = next(line for line in result.stderr.splitlines() if line.startswith(f"|   {state} "))
        if entry.get("distinct_ids") == 2:
            assert "2 IDs: no test of a line" in row and f"{entry['r2']:.3f}" not in row.split("|")[7]


def test_the_old_name_of_the_paper_code_formula_is_accepted_with_a_notice(plan_runs: list[str]):
    old = CliRunner().invoke(app, ["fit", *plan_runs, "--id-formula", "seed", "--json"])
    assert old.exit_code == 0, old.output
    assert "--id-formula seed is deprecated; use paper-code" in old.stderr
    new = CliRunner().invoke(app, ["fit", *plan_runs, "--id-formula", "paper-code", "--json"])
    assert json.loads(old.stdout)["fits"] == json.loads(new.stdout)["fits"]
    assert json.loads(new.stdout)["id_formula"] == "paper-code" and "deprecated" not in new.stderr
    wrong = CliRunner().invoke(app, ["fit", *plan_runs, "--id-formula", "sead"])
    assert wrong.exit_code == 2 and "'sead' is not one of" in wrong.stderr


def test_csv_numbers_are_the_shortest_text_of_the_rounded_value(plan_runs: list[str], tmp_path: Path):
    table = tmp_path / "trials.csv"
    assert CliRunner().invoke(app, ["fit", *plan_runs, "--csv", str(table)]).exit_code == 0
    with open(table, newline="") as handle:
        rows = list(csv.DictReader(handle))
    # the start hand at y = 0.30 m and targets at y = 0.40, 0.55 m: A = 0.1 and 0.25 m, W = 0.06, 0.08 m
    assert sorted({row["distance_m"] for row in rows}) == ["0.1", "0.25"]
    assert sorted({row["width_m"] for row in rows}) == ["0.06", "0.08"]
    index = (Path(plan_runs[0]).parents[1] / "index.csv").read_text()
    assert "0.09999999999999998" not in index and ",0.1," in index


@pytest.mark.parametrize(
    "option, value, expected",
    [("--min-id", "nan", "--min-id: nan: give an ID in bits"), ("--min-id", "inf", "--min-id: inf: give an ID in bits"),
     ("--max-duration", "0", "--max-duration: 0.0: give a duration in seconds, more than 0"),
     ("--max-duration", "-0.5", "--max-duration: -0.5: give a duration"), ("--max-duration", "nan", "--max-duration: nan:")],
)
def test_a_bound_that_selects_nothing_is_bad_input_naming_the_option(quick_sweep, tmp_path: Path, option, value, expected):
    for command in ("fit", "plot"):
        arguments = [command, str(quick_sweep.out), option, value] + (["--out", str(tmp_path / "figures")] if command == "plot" else [])
        result = CliRunner().invoke(app, arguments)
        assert result.exit_code == 2 and expected in result.stderr, (command, result.output)
        assert len(result.stderr.strip().splitlines()) == 1
    with pytest.raises(ConfigError, match=f"^{option}: "):
        FitOptions(**{option.removeprefix("--").replace("-", "_"): float(value)})
