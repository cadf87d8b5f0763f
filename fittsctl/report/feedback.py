"""The reproduction report's section "Feedback plan": open-loop and feedback plans side by side.

Runs the feedback sweep (``configs/fitts-feedback.yaml``: the paper's grid plus small radii, both
formulations), plans the example reach both ways, checks the feedback plan's closed loop by Monte Carlo,
and renders durations against radius, the smallest feasible radius of each formulation, the Fitts and
two-part fits per formulation, the Monte Carlo agreement and the co-contraction that emerges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fittsctl.analysis.fitting import FitOptions, FitReport, TrialRecord, fit_records, read_records
from fittsctl.analysis.noise_check import check_noise, store_noise_check
from fittsctl.config import SweepConfig, TaskConfig
from fittsctl.runs.stages import run_plan
from fittsctl.runs.storage import read_run
from fittsctl.runs.sweep import run_sweep

OPEN_LOOP_MODE, FEEDBACK_MODE = "plan", "plan-feedback"
ANTAGONIST_PAIRS = {
    "elbow (brachialis, lateral triceps)": ("brachialis", "lateral_triceps"),
    "shoulder (anterior, posterior deltoid)": ("anterior_deltoid", "posterior_deltoid"),
    "biarticular (biceps short, triceps long)": ("biceps_short", "triceps_long"),
}
"""Flexor-extensor pairs of the arm's six muscles (docs/MODEL.md's order), by the joint they act on."""


@dataclass
class FeedbackExperiment:
    """What the section shows."""

    sweep_dir: Path
    example_dirs: dict[str, Path]
    """The example reach's run folder per formulation (``open-loop``, ``feedback``)."""
    records: list[TrialRecord] = field(default_factory=list)
    report: FitReport | None = None
    noise: dict = field(default_factory=dict)
    """The closed-loop Monte Carlo check of the example feedback plan (its summary)."""
    co_contraction: dict[str, dict[str, tuple[float, float]]] = field(default_factory=dict)
    """Per formulation and antagonist pair: the time means of the summed commands and of the smaller one."""


def run_feedback_experiment(sweep: SweepConfig, trials: list, example: TaskConfig, out_dir: Path, workers: int,
                            samples: int) -> FeedbackExperiment:
    """Run the feedback sweep into ``out_dir/sweep`` and the example reach both ways into ``out_dir/example-*``."""
    experiment = FeedbackExperiment(out_dir / "sweep", {name: out_dir / f"example-{name}" for name in ("open-loop", "feedback")})
    run_sweep(sweep, trials, experiment.sweep_dir, workers)
    experiment.records = read_records([experiment.sweep_dir])
    experiment.report = fit_records(experiment.records, FitOptions(modes=(OPEN_LOOP_MODE, FEEDBACK_MODE)))
    for formulation, folder in experiment.example_dirs.items():
        run_plan(example.with_changes(formulation=formulation), folder, force=True)
        experiment.co_contraction[formulation] = co_contraction(folder)
    check = check_noise(experiment.example_dirs["feedback"], samples=samples, seed=0)
    store_noise_check(experiment.example_dirs["feedback"], check)
    experiment.noise = check.summary()
    return experiment


def co_contraction(run_folder: Path) -> dict[str, tuple[float, float]]:
    """Per antagonist pair of a plan: the time means over the movement of the pair's summed commands and of the
    smaller of the two (a co-contraction index, after Falconer and Winter 1985), by the trapezoid rule over the
    plan's points; means, so that plans of different durations compare."""
    run = read_run(run_folder)
    time, activation = run.trajectory.time, run.trajectory.activation
    column = {name: index for index, name in enumerate(run.muscle_names)}
    integrals = {}
    for label, (flexor, extensor) in ANTAGONIST_PAIRS.items():
        pair = activation[:, [column[flexor], column[extensor]]]
        integrals[label] = (float(_trapezoid(pair.sum(axis=1), time) / time[-1]),
                            float(_trapezoid(pair.min(axis=1), time) / time[-1]))
    return integrals


def _trapezoid(values: np.ndarray, time: np.ndarray) -> float:
    return float(np.sum((values[1:] + values[:-1]) / 2 * np.diff(time)))


# --- rendering -------------------------------------------------------------------------------------


def _cell(record: TrialRecord | None) -> str:
    if record is None:
        return ""
    return f"{record.duration:.3f}" if record.durations else "infeasible" if "Infeasible" in (record.failure or "") else "failed"


def _by_task(records: list[TrialRecord]) -> dict[tuple, TrialRecord]:
    return {(record.mode, tuple(np.round(record.target, 6)), round(record.radius, 6)): record for record in records}


def render_feedback(experiment: FeedbackExperiment, figure_links: list[str]) -> list[str]:
    """The Markdown lines of the section (without its heading); ``figure_links`` are shown at its end."""
    records, document = experiment.records, experiment.report.to_json()
    tasks = _by_task(records)
    radii = sorted({round(record.radius, 6) for record in records})
    straight = sorted({tuple(np.round(record.target, 6)) for record in records if record.target[0] == 0.0},
                      key=lambda target: target[1])
    shown = [straight[0], straight[len(straight) // 2], straight[-1]] if len(straight) >= 3 else straight
    lines = [
        "The feedback plan (docs/MODEL.md, \"Feedback stochastic plan\") plans the mean movement with time-varying gains on "
        "the sensed hand position and velocity (sensory noise of Van Wouwe et al. 2022, no delay), the closed-loop "
        "covariance and the expected effort. `configs/fitts-feedback.yaml` runs the paper's grid plus radii down to "
        f"{radii[0] * 1e3:g} mm, open loop (mode `plan`) and with feedback (mode `plan-feedback`).",
        "",
        "### Durations against radius",
        "",
        "Planned duration T (s) of the straight-ahead targets at three distances:",
        "",
        "| radius (mm) | " + " | ".join(f"A = {_distance_cm(records, target)} cm open loop | feedback" for target in shown) + " |",
        "| ---: | " + " | ".join("---: | ---:" for _ in shown) + " |",
    ]
    for radius in radii:
        cells = []
        for target in shown:
            cells += [_cell(tasks.get((OPEN_LOOP_MODE, target, radius))), _cell(tasks.get((FEEDBACK_MODE, target, radius)))]
        lines.append(f"| {radius * 1e3:g} | " + " | ".join(cells) + " |")
    lines += ["", *_smallest_feasible(records, radii), "", "### Fitts' law per formulation", ""]
    lines += _fit_rows(document)
    lines += ["", *_closed_loop_check(experiment.noise), "", "### Co-contraction", ""]
    lines += _co_contraction_rows(experiment.co_contraction)
    lines += ["", *figure_links]
    return lines


def _distance_cm(records: list[TrialRecord], target: tuple) -> str:
    record = next(record for record in records if tuple(np.round(record.target, 6)) == target)
    return f"{record.distance * 100:.0f}"


def _smallest_feasible(records: list[TrialRecord], radii: list[float]) -> list[str]:
    """Per formulation: over the targets, the smallest radius whose plan converged."""
    lines = []
    for mode, label in ((OPEN_LOOP_MODE, "open loop"), (FEEDBACK_MODE, "with feedback")):
        smallest = {}
        for record in records:
            if record.mode == mode and record.durations:
                target = tuple(np.round(record.target, 6))
                smallest[target] = min(smallest.get(target, math.inf), record.radius)
        if not smallest:
            lines.append(f"No plan {label} converged.")
            continue
        values = np.array(list(smallest.values())) * 1e3
        solved = sum(1 for record in records if record.mode == mode and record.durations)
        total = sum(1 for record in records if record.mode == mode)
        spread = (f"{values.min():g} mm at each of the {len(smallest)} target(s)" if values.min() == values.max() else
                  f"{values.min():g}-{values.max():g} mm over the {len(smallest)} targets (median {np.median(values):g} mm)")
        lines.append(f"Smallest feasible radius {label}: {spread}; {solved} of {total} plans converged.")
    return lines


def _fit_rows(document: dict) -> list[str]:
    lines = ["| mode | trials used | a (s) | b (s/bit) | R^2 | two-part b_A (s/bit) | b_W (s/bit) | b_A = b_W rejected |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for mode in (OPEN_LOOP_MODE, FEEDBACK_MODE):
        fit, two_part = document["fits"].get(mode, {}), document["two_part"].get(mode, {})
        if "a" not in fit:
            lines.append(f"| {mode} | {fit.get('n_trials', 0)} | {fit.get('error', 'no fit')} | | | | | |")
            continue
        if "b_A" in two_part:
            parts = (f"{two_part['b_A']:.3f} ± {two_part['b_A_stderr']:.3f}", f"{two_part['b_W']:.3f} ± {two_part['b_W_stderr']:.3f}",
                     "yes" if two_part["slopes_differ"] else "no")
        else:
            parts = (two_part.get("error", ""), "", "")
        lines.append(f"| {mode} | {fit['n_trials']} | {fit['a']:.3f} | {fit['b']:.3f} | {fit['r2']:.3f} | " + " | ".join(parts) + " |")
    lines += ["", "ID = log2(2A/W), W = 2r; ± one standard error. The two-part model `MD = a + b_A log2(A) - b_W log2(W)` "
              "separates the distance and the width effect."]
    return lines


def _closed_loop_check(noise: dict) -> list[str]:
    predicted, empirical, error = noise["predicted_endpoint_std"], noise["empirical_endpoint_std"], noise["relative_error"]
    clipped = noise.get("clipped_command_fraction")
    return [
        f"Monte Carlo of the closed loop on the example reach ({noise['samples']} executions: start from P_0, motor and "
        "sensory noise per interval, commands `u + K (s + nu - s_bar)` clipped to [0, 1], the implicit trapezoid):",
        "",
        "| axis | predicted end-point std (mm) | empirical (mm) | relative error |",
        "| --- | ---: | ---: | ---: |",
        f"| x | {predicted[0] * 1e3:.2f} | {empirical[0] * 1e3:.2f} | {error[0]:+.1%} |",
        f"| y | {predicted[1] * 1e3:.2f} | {empirical[1] * 1e3:.2f} | {error[1]:+.1%} |",
        "",
        f"Commands clipped: {clipped:.3%} of all." if clipped is not None else "",
    ]


def _co_contraction_rows(values: dict[str, dict[str, tuple[float, float]]]) -> list[str]:
    lines = ["Means over the example reach of each antagonist pair's summed commands and of the smaller of the two "
             "(a co-contraction index): the sum is the pair's total activation, the smaller one how much both muscles "
             "are active at once.", "",
             "| pair | open loop: sum | open loop: smaller | feedback: sum | feedback: smaller |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for pair in ANTAGONIST_PAIRS:
        open_loop, feedback = values["open-loop"][pair], values["feedback"][pair]
        lines.append(f"| {pair} | {open_loop[0]:.4f} | {open_loop[1]:.4f} | {feedback[0]:.4f} | {feedback[1]:.4f} |")
    return lines
