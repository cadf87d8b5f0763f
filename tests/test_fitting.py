"""Fitts' law fits and kinematic metrics: against numpy, hand-computed and synthetic references, and
over run folders of a real small sweep."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.fitting import (
    FitOptions,
    NotEnoughTrials,
    TrialRecord,
    fit_line,
    fit_records,
    index_of_difficulty,
    peak_delay,
    read_records,
    velocity_peak,
)
from tests.conftest import CONFIGS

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
    assert index_of_difficulty("seed", 0.15, 0.03) == pytest.approx(math.log2(2.5))  # A/(2r)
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


def test_mpc_run_folder_repeats_form_one_task(tmp_path: Path):
    from fittsctl.config import load_task
    from fittsctl.mpc import run_mpc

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
    from fittsctl.mpc import run_mpc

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
