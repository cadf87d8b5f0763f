"""The reproduction report generator on a small sweep: every number in it comes from the runs."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from fittsctl.analysis.fitting import ACTIVE_USAGE, FitOptions, fit_records, read_records
from fittsctl.errors import InputError
from fittsctl.report.reproduction import reproduce
from fittsctl.report.sensing import CHI2_95_4DOF, mean_nees_band
from fittsctl.runs.storage import read_run
from tests.conftest import CONFIGS


def _shipped(name: str, folder: Path, out_name: str | None = None, **changes) -> Path:
    """The shipped config ``name`` with its model path made absolute and the top-level ``changes`` (a mapping
    merges into the section of that name), written into ``folder``."""
    data = yaml.safe_load((CONFIGS / name).read_text())
    data["model"] = str(CONFIGS / "model.yaml")
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) and key != "grid" else value
    path = folder / (out_name or name)
    path.write_text(yaml.safe_dump(data))
    return path


def _reduced_width_sweep(folder: Path) -> Path:
    """The shipped width experiment cut to plans at two distances and three radii, one of them infeasible open loop."""
    return _shipped("fitts-width.yaml", folder, modes=["plan"],
                    grid={"target": [[0.0, 0.40], [0.0, 0.45]], "radius": [0.012, 0.03, 0.04]})


def _reduced_feedback_sweep(folder: Path) -> Path:
    """The shipped feedback sweep cut to one target and two radii, the smaller infeasible open loop."""
    return _shipped("fitts-feedback.yaml", folder,
                    grid={"formulation": ["open-loop", "feedback"], "target": [[0.0, 0.45]], "radius": [0.005, 0.03]})


def _reduced_sensing_sweep(folder: Path) -> Path:
    """The shipped sensing sweep cut to two targets at one radius, two repeats each."""
    return _shipped("fitts-sensing.yaml", folder, grid={"target": [[0.0, 0.40], [0.0, 0.55]], "radius": [0.03]},
                    mpc={"repeats": 2})


def _check_sensing_section(section: str, runs: Path) -> None:
    """The section "MPC with sensing", recomputed from the summaries of its run folders."""
    conditions = {"true state (the paper's MPC)": "true-state", "EKF, delay 0 s": "ekf-delay-0",
                  "EKF, delay 0.05 s": "ekf-delay-0.05", "EKF, delay 0.1 s": "ekf-delay-0.1"}
    nees_means = {}
    for label, name in conditions.items():
        summaries = [json.loads(path.read_text()) for path in sorted((runs / "sensing" / name).glob("trials/*/summary.json"))]
        assert len(summaries) == 2
        repeats = [entry for summary in summaries for entry in summary["per_repeat"]]
        assert all(entry["estimator"] == ("true-state" if name == "true-state" else "ekf") for entry in repeats)
        reached = np.mean([entry["reached"] for entry in repeats])
        inside = np.mean([entry["reached"] and entry["true_end_inside"] for entry in repeats])
        error_mm = np.mean([entry["end_error"] for entry in repeats if entry["reached"]]) * 1e3
        assert f"| {label} | {reached:.1%} | {inside:.1%} | {error_mm:.1f} |" in section, label
        if name != "true-state":
            nees_means[label] = np.mean([entry["end_nees"] for entry in repeats])
            assert f"| {label} | 4 | {nees_means[label]:.3f} | [" in section
    # the paper's MPC sees the state: the true end point is where the stop test found it
    assert "| true state (the paper's MPC) | 100.0% | 100.0% |" in section
    example = json.loads((runs / "sensing" / "example" / "summary.json").read_text())
    assert f"`configs/reach-sensing.yaml` (delay 0.05 s), {example['repeats']} repeats" in section
    assert "![sensing: sensing-task-estimation]" in section and "![sensing: sensing-task-trajectory]" in section


def _check_feedback_section(section: str, runs: Path) -> None:
    """The section "Feedback plan", recomputed from its run folders."""
    records = {(record.mode, record.radius): record for record in read_records([runs / "feedback" / "sweep"])}
    open_small, feedback_small = records[("plan", 0.005)], records[("plan-feedback", 0.005)]
    assert open_small.failure and feedback_small.durations  # the small target: infeasible open loop, not with feedback
    row = (f"| 5 | infeasible | {feedback_small.duration:.3f} |")
    assert row in section, section
    assert f"| 30 | {records[('plan', 0.03)].duration:.3f} | {records[('plan-feedback', 0.03)].duration:.3f} |" in section
    assert "Smallest feasible radius open loop: 30 mm at each of the 1 target(s); 1 of 2 plans converged." in section
    assert "Smallest feasible radius with feedback: 5 mm at each of the 1 target(s); 2 of 2 plans converged." in section
    for formulation in ("open-loop", "feedback"):
        run = read_run(runs / "feedback" / f"example-{formulation}")
        activation, time = run.trajectory.activation, run.trajectory.time
        pair = activation[:, [0, 1]]  # brachialis, lateral triceps
        mean_sum = np.sum((pair.sum(axis=1)[1:] + pair.sum(axis=1)[:-1]) / 2 * np.diff(time)) / time[-1]
        assert f"{mean_sum:.4f}" in section.split("| elbow (brachialis, lateral triceps) |")[1].splitlines()[0]
    check = read_run(runs / "feedback" / "example-feedback").check_noise
    assert check["formulation"] == "feedback" and 0 <= check["clipped_command_fraction"] < 0.01
    assert f"| x | {check['predicted_endpoint_std'][0] * 1e3:.2f} | {check['empirical_endpoint_std'][0] * 1e3:.2f} |" in section


def _check_planning_section(section: str, sweep: Path) -> None:
    """The section "Planning variability", recomputed from the /starts of its runs with h5py."""
    ids, best, mean, at_best, optima, converged, total = [], [], [], [], [], 0, 0
    for result_path in sorted((sweep / "trials").glob("*/result.h5")):
        with h5py.File(result_path) as result:
            success, optimum = result["starts/success"][:], result["starts/optimum"][:]
            duration, objective = result["starts/duration"][:], result["starts/objective"][:]
            distance = math.dist(result["hand/position"][0], result["task"].attrs["target"])
            radius = float(result["task"].attrs["radius"])
        converged, total = converged + int(success.sum()), total + success.size
        ids.append(math.log2(distance / radius))
        best.append(duration[success][np.argmin(objective[success])])
        mean.append(duration[success].mean())
        at_best.append(np.mean(optimum == 0))
        optima.append(optimum.max() + 1)
    assert f"{converged} of {total} starts ({converged / total:.1%}) converged." in section
    for count in set(optima):
        assert f"| {count} | {optima.count(count)} |" in section
    assert f"in {np.mean(at_best):.1%} of all starts on average" in section
    for label, durations in (("best start (least cost)", best), ("mean over converged starts", mean)):
        a, b = _line(ids, durations)
        assert f"| {label} | {len(ids)} | {a:.3f} | {b:.3f} |" in section, label


def _two_part_slopes(rows: list[dict], mode: str) -> tuple[float, float]:
    """(b_A, b_W) by numpy least squares of ``MD = a + b_A log2(A) - b_W log2(W)`` over the used rows of ``mode``."""
    used = [row for row in rows if row["mode"] == mode and row["used"]]
    design = np.array([[1.0, math.log2(row["distance_m"]), -math.log2(row["width_m"])] for row in used])
    coefficients, *_ = np.linalg.lstsq(design, np.array([row["duration_s"] for row in used]), rcond=None)
    return float(coefficients[1]), float(coefficients[2])


def _line(ids: list[float], durations: list[float]) -> tuple[float, float]:
    """(a, b) of ``durations = a + b ids`` by numpy's polyfit."""
    slope, intercept = np.polyfit(ids, durations, 1)
    return float(intercept), float(slope)


def _check_bound_states(text: str, rows: list[dict], mode: str) -> None:
    """The active count and the subset sizes of ``mode``, recomputed from the bound-usage columns."""
    used = [row for row in rows if row["mode"] == mode and row["used"]]
    active = [max(row["position_bound_usage_x"], row["position_bound_usage_y"]) >= ACTIVE_USAGE for row in used]
    on_x = sum(1 for row in used if row["position_bound_usage_x"] >= max(ACTIVE_USAGE, row["position_bound_usage_y"]))
    on_y = sum(active) - on_x
    along = ", ".join(f"{count} on {axis}" for axis, count in (("x", on_x), ("y", on_y)) if count)
    sentence = f"- {mode}: the accuracy bound is active in {sum(active)} of {len(used)} used trials"
    assert sentence + (f" (the axis at its bound: {along})." if along else ".") in text
    assert f"| {mode} | bound active | {sum(active)} |" in text
    assert f"| {mode} | bound inactive | {len(used) - sum(active)} |" in text
    for state, members in (("active", [row for row, flag in zip(used, active) if flag]),
                           ("inactive", [row for row, flag in zip(used, active) if not flag])):
        if len({row["id_bits"] for row in members}) >= 2:
            a, b = _line([row["id_bits"] for row in members], [row["duration_s"] for row in members])
            assert f"| {mode} | bound {state} | {len(members)} | {a:.3f} ± " in text and f"| {b:.3f} ± " in text


@pytest.mark.slow
def test_report_of_a_small_sweep(tmp_path: Path, quick_sweep, planning_sweep):
    # the session's quick sweep, already run: the report resumes it (and says so) instead of solving it again
    shutil.copytree(quick_sweep.out, tmp_path / "runs" / "sweep")
    shutil.copytree(planning_sweep.out, tmp_path / "runs" / "planning" / "sweep")
    report_path = tmp_path / "docs" / "REPRODUCTION.md"
    width_file = _reduced_width_sweep(tmp_path)
    result = reproduce(quick_sweep.sweep_file, CONFIGS / "reach.yaml", tmp_path / "runs", report_path, workers=1, samples=200,
                       width_file=width_file, feedback_file=_reduced_feedback_sweep(tmp_path),
                       planning_file=planning_sweep.sweep_file, sensing_file=_reduced_sensing_sweep(tmp_path),
                       sensing_task_file=_shipped("reach-sensing.yaml", tmp_path, mpc={"repeats": 2}))
    text = report_path.read_text()

    for name in ("fitts", "shannon", "paper-code"):
        for mode in ("plan", "mpc"):
            line = result.reports[name].fits[mode]
            assert f"| {mode} | `{name}` " in text and f"| {line.a:.3f} ± " in text and f"| {line.b:.3f} ± " in text
    noise = result.noise
    assert f"| x | {noise['predicted_endpoint_std'][0] * 1e3:.2f} | {noise['empirical_endpoint_std'][0] * 1e3:.2f} |" in text
    assert "- plan: 4 of 4 plans converged (100%)." in text and "8 of 8 executions reached the target" in text
    assert [name for name, _, _ in result.stage_times] == [
        "sweep (plan and mpc)", "width sweep (plan and mpc)", "feedback sweep (plans, open loop and feedback)",
        "planning sweep (random starts per task)", "sensing sweeps (MPC with an EKF, three delays, and the true state)",
        "fit (every ID formula)", "plan of the example task",
        "check-noise of the example task", "plot", "local-optimum probe", "noise linearization comparison",
        "MPC replan covariance comparison",
    ]
    code_error = result.linearization["paper-code"]["relative_error"]
    assert f"misses the end-point std by {code_error[0]:+.1%} (x)" in text
    assert "0 run, 8 already complete" in text and "6 trials on 1 workers; 6 run, 0 already complete" in text
    for link in re.findall(r"\]\(([^)]+\.png)\)", text):
        assert (report_path.parent / link).stat().st_size > 5000, link
    assert "nan" not in text.lower().replace("nanoseconds", "")
    # the report leads with the verdict of every experiment's modes, as `fittsctl fit` states it
    verdict = text[text.index("## Verdict"):text.index("## Convergence")]
    assert text.index("## Verdict") < text.index("## Convergence") and "The paper concludes" in verdict
    for report in (result.reports["fitts"], result.width_reports["fitts"], result.feedback.report):
        for mode, line in report.verdicts.items():
            assert f"{line.text}." in verdict and f"**{line.conclusion}** |" in verdict
    assert sum(condition.verdict.text in verdict for condition in result.sensing.conditions) == len(result.sensing.conditions)
    for heading in ("## Convergence", "## Fitts' law", "## Kinematics", "## Which mechanism makes the fit",
                    "## Feedback plan", "## Planning variability", "## MPC with sensing", "## Monte Carlo check",
                    "## Differences", "## Wall time"):
        assert heading in text
    _check_sensing_section(text[text.index("## MPC with sensing"):text.index("## Monte Carlo check")], tmp_path / "runs")
    _check_planning_section(text[text.index("## Planning variability"):text.index("## Monte Carlo check")],
                            tmp_path / "runs" / "planning" / "sweep")
    assert "4 trials x 4 starts on 1 workers" in text
    assert result.figures["planning-starts"].exists() and result.figures["planning-task-starts"].exists()
    _check_feedback_section(text[text.index("## Feedback plan"):text.index("## Monte Carlo check")], tmp_path / "runs")

    # "Which mechanism makes the fit", recomputed from the run folders themselves
    section = text[text.index("## Which mechanism makes the fit"):text.index("## Monte Carlo check")]
    grid_rows = fit_records(read_records([tmp_path / "runs" / "sweep"]), FitOptions()).rows
    for mode in ("plan", "mpc"):
        _check_bound_states(section[:section.index("### Two-part")], grid_rows, mode)
        b_a, b_w = _two_part_slopes(grid_rows, mode)
        assert re.search(rf"\| paper's grid \| {mode} \| [-0-9.]+ ± [0-9.]+ \| {b_a:.3f} ± [0-9.]+ \| {b_w:.3f} ± ", section), mode
        assert f"**{mode}.** On the paper's grid b_W = {b_w:.3f} ± " in section
    plan_targets: dict[float, list[bool]] = {}
    for row in grid_rows:
        if row["mode"] == "plan":
            plan_targets.setdefault(row["target_y_m"], []).append(row["bound_active"])
    never = [y for y, flags in plan_targets.items() if not any(flags)]
    sometimes = [y for y, flags in plan_targets.items() if any(flags)]
    if never and sometimes and max(never) < min(sometimes):
        assert f"- plan: every reach to a target at y <= {max(never):.2f} m has an inactive bound at every radius" in section

    width_records = read_records([tmp_path / "runs" / "width"])
    failed = {(round(record.distance, 3), record.radius) for record in width_records if record.failure}
    assert failed == {(0.15, 0.012)}  # the smallest radius is infeasible open loop at A = 15 cm, feasible at 10 cm
    width_part = section[section.index("### The width experiment"):]
    assert "| plan | 10 | 1/1 | 1/1 | 1/1 |" in width_part and "| plan | 15 | 0/1 | 1/1 | 1/1 |" in width_part
    assert "plan: 5 of 6 tasks usable; no usable execution at A = 15 cm for r <= 0.012 m (solver failure: " in width_part
    width_rows = fit_records(width_records, FitOptions()).rows
    _check_bound_states(width_part, width_rows, "plan")
    b_a, b_w = _two_part_slopes(width_rows, "plan")
    assert re.search(rf"\| width experiment \| plan \| [-0-9.]+ ± [0-9.]+ \| {b_a:.3f} ± [0-9.]+ \| {b_w:.3f} ± ", section)
    effective = [row for row in fit_records(width_records, FitOptions(id_formula="effective")).rows if row["used"]]
    a, b = _line([row["id_effective_bits"] for row in effective], [row["duration_s"] for row in effective])
    assert f"| plan | all, effective `MD = a + b ID_e` | 5 | {a:.3f} ± " in width_part and f"| {b:.3f} ± " in width_part
    throughput = [row["id_effective_bits"] / row["duration_s"] for row in effective]
    assert f"mean throughput: plan {np.mean(throughput):.2f} ± {np.std(throughput, ddof=1):.2f} bits/s over 5 tasks." in width_part
    assert "In the width experiment b_W = " in width_part


def test_the_nees_band_against_chi_square_tables():
    # chi-square quantiles (0.025, 0.975) for 40 and 160 degrees of freedom: 24.433, 59.342; 126.870, 196.916
    for repeats, (low, high) in ((10, (24.433, 59.342)), (40, (126.870, 196.916))):
        band = mean_nees_band(repeats)
        assert band[0] * repeats == pytest.approx(low, rel=2e-3) and band[1] * repeats == pytest.approx(high, rel=2e-3)
    assert 1 - math.exp(-CHI2_95_4DOF / 2) * (1 + CHI2_95_4DOF / 2) == pytest.approx(0.95, abs=1e-12)


def test_every_input_is_checked_before_the_first_stage(tmp_path: Path):
    report_folder = tmp_path / "docs"
    report_folder.mkdir()
    for arguments, expected in (
        ({"report_path": report_folder}, "--report: .* is a folder"),
        ({"samples": 0}, "--samples: 0 must be between 2 and"),
        ({"workers": 0}, "--workers: 0 must be at least 1"),
        ({"task_file": tmp_path / "missing.yaml"}, "missing.yaml: file not found"),
        ({"width_file": tmp_path / "no-width.yaml"}, "no-width.yaml: file not found"),
        ({"feedback_file": tmp_path / "no-feedback.yaml"}, "no-feedback.yaml: file not found"),
        ({"sensing_file": tmp_path / "no-sensing.yaml"}, "no-sensing.yaml: file not found"),
        ({"sensing_file": CONFIGS / "fitts-sensing.yaml", "sensing_task_file": tmp_path / "no-task.yaml"}, "no-task.yaml: file not found"),
        ({"sensing_file": CONFIGS / "fitts-sensing.yaml", "sensing_task_file": CONFIGS / "reach.yaml"},
         "reach.yaml: mpc.estimator: true-state: the sensing section's example reach needs mpc.estimator ekf"),
        ({"sensing_file": _shipped("fitts-sensing.yaml", tmp_path, "changed.yaml", mpc={"replan_interval": 0.05})},
         r"sensing.delay_s: trial mpc-0000-\S+: 0.1: the sensory delay is longer than the replan interval"),
    ):
        call = {"sweep_file": CONFIGS / "fitts-quick.yaml", "task_file": CONFIGS / "reach.yaml", "out_dir": tmp_path / "runs",
                "report_path": tmp_path / "R.md", "workers": 1, "samples": 100, "width_file": CONFIGS / "fitts-width.yaml",
                **arguments}
        with pytest.raises(InputError, match=expected):
            reproduce(**call)
        assert not (tmp_path / "runs").exists()
