"""The reproduction report's section "MPC with sensing": the paper's grid executed by MPC that senses the hand.

Runs ``configs/fitts-sensing.yaml`` (the paper's 128 tasks, 3 noisy reaches each, ``mpc.estimator: ekf``) once
per sensory delay and once with ``mpc.estimator: true-state`` (the paper's MPC on the same motor noise: the
trials' seeds do not depend on the sensing settings), and the example reach ``configs/reach-sensing.yaml``.
Renders per condition the Fitts fits (of the reaches that stopped, and of those truly inside the target), the
durations against radius, the fraction of truly successful reaches and the filter's consistency (the end NEES
against its chi-square distribution).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fittsctl.analysis.fitting import FitOptions, LineFit, Verdict, fit_mode, fit_records, read_records
from fittsctl.config import SweepConfig, TaskConfig
from fittsctl.runs.stages import run_mpc
from fittsctl.runs.storage import MpcSummary
from fittsctl.runs.sweep import run_sweep, trial_folder
from fittsctl.runs.trials import enumerate_trials

DELAYS_S = (0.0, 0.05, 0.1)
"""The sensory delays of the section (s); humans: about 0.05-0.12 s (docs/MODEL.md, "Sensing")."""
NEES_DEGREES = 4
NORMAL_QUANTILE_975 = 1.959963984540054
CHI2_95_4DOF = 9.487729036781154
"""The 95 % quantile of chi-square with 4 degrees of freedom (exact: the root of 1 - e^(-x/2) (1 + x/2) = 0.95)."""


def chi_square_quantile(degrees: float, normal_quantile: float) -> float:
    """Wilson-Hilferty approximation of the chi-square quantile with ``degrees`` degrees of freedom at the
    standard normal quantile ``normal_quantile`` (relative error under 1e-3 from 40 degrees on: the band of a
    mean over 10 or more reaches; at 4 degrees it is 3e-3 to 7 % off, hence :data:`CHI2_95_4DOF`)."""
    scale = 2.0 / (9.0 * degrees)
    return degrees * (1.0 - scale + normal_quantile * math.sqrt(scale)) ** 3


def mean_nees_band(repeats: int) -> tuple[float, float]:
    """The 95 % band of the mean of ``repeats`` NEES values of a consistent 4-state filter: chi-square(4 R) / R."""
    degrees = NEES_DEGREES * repeats
    return (chi_square_quantile(degrees, -NORMAL_QUANTILE_975) / repeats,
            chi_square_quantile(degrees, NORMAL_QUANTILE_975) / repeats)


@dataclass(frozen=True)
class SensingTask:
    """One task of one condition: its repeats from ``summary.json``."""

    radius_m: float
    distance_m: float
    reached: np.ndarray
    """(repeats,) bool: stopped by the (estimated) stop test."""
    true_inside: np.ndarray
    """(repeats,) bool: the true end point inside the target."""
    durations: np.ndarray
    """(repeats,) s; NaN where not reached."""
    end_errors: np.ndarray
    """(repeats,) m: the true end point's distance to the target centre."""
    end_nees: np.ndarray
    """(repeats,): NaN for the true-state MPC."""


@dataclass
class SensingCondition:
    """One sweep of the section: an estimator and a delay."""

    label: str
    estimator: str
    delay_s: float
    sweep_dir: Path
    tasks: list[SensingTask] = field(default_factory=list)
    fits: dict[str, LineFit | str] = field(default_factory=dict)
    """Per ``--mpc-success`` choice (stop, true): the Fitts fit (ID log2(2A/W)), or why there is none."""
    verdict: Verdict | None = None
    """The verdict on Fitts' law of the repeats that reached by the stop test."""

    def pooled(self, name: str) -> np.ndarray:
        return np.concatenate([getattr(task, name) for task in self.tasks]) if self.tasks else np.array([])


@dataclass
class SensingExperiment:
    """What the section shows."""

    conditions: list[SensingCondition]
    example_dir: Path
    example: dict = field(default_factory=dict)
    """The example reach's ``summary.json``."""
    sensing: dict = field(default_factory=dict)
    """The sweep's sensing settings (besides the delay)."""
    replan_covariance: str = "initial"
    """The sweep's ``mpc.replan_covariance``."""
    example_delay_s: float = math.nan


def sensing_conditions(sweep: SweepConfig, sweep_file: Path) -> list[tuple[SensingCondition, SweepConfig, list]]:
    """The section's conditions: the sweep with the true state, then with the EKF at each of :data:`DELAYS_S`;
    each with its sweep config and its validated trials (a bad condition raises before anything runs)."""
    choices = [("true state (the paper's MPC)", "true-state", 0.0)]
    choices += [(f"EKF, delay {delay:g} s", "ekf", delay) for delay in DELAYS_S]
    conditions = []
    for label, estimator, delay in choices:
        name = "true-state" if estimator == "true-state" else f"ekf-delay-{delay:g}"
        update = {"estimator": estimator}
        if estimator == "true-state" and sweep.mpc.replan_covariance == "estimate":
            update["replan_covariance"] = "initial"
        changed = sweep.model_copy(update={
            "base": {**sweep.base, "sensing": {**sweep.base.get("sensing", {}), "delay_s": delay}},
            "mpc": sweep.mpc.model_copy(update=update),
        })
        conditions.append((SensingCondition(label, estimator, delay, Path(name)), changed, enumerate_trials(changed, sweep_file)))
    return conditions


def run_sensing_experiment(conditions: list[tuple[SensingCondition, SweepConfig, list]], example: TaskConfig,
                           out_dir: Path, workers: int) -> SensingExperiment:
    """Run each of :func:`sensing_conditions` into ``out_dir/<condition>`` and the example reach into
    ``out_dir/example``."""
    experiment = SensingExperiment([], out_dir / "example")
    for condition, sweep, trials in conditions:
        condition.sweep_dir = out_dir / condition.sweep_dir
        run_sweep(sweep, trials, condition.sweep_dir, workers)
        condition.tasks = [_task(trial.task, trial_folder(condition.sweep_dir, trial)) for trial in trials]
        records = read_records([condition.sweep_dir])
        mode = fit_mode("mpc", "open-loop", condition.estimator)
        for success in ("stop", "true"):
            report = fit_records(records, FitOptions(modes=(mode,), mpc_success=success))
            condition.fits[success] = report.fits.get(mode) or report.errors.get(mode, "no fit")
            if success == "stop":
                condition.verdict = report.verdicts.get(mode)
        experiment.conditions.append(condition)
    last_trials = conditions[-1][2]
    experiment.sensing = last_trials[0].task.sensing.model_dump(mode="json")
    experiment.replan_covariance = last_trials[0].task.mpc.replan_covariance
    experiment.example = run_mpc(example, experiment.example_dir, force=True).summary.to_json()
    experiment.example_delay_s = example.sensing.delay_s
    return experiment


def _task(task: TaskConfig, folder: Path) -> SensingTask:
    repeats = MpcSummary.read(folder).per_repeat
    return SensingTask(
        radius_m=task.radius, distance_m=task.distance_m,
        reached=np.array([entry.reached for entry in repeats]),
        true_inside=np.array([entry.true_end_inside is not False for entry in repeats]),
        durations=np.array([entry.duration if entry.reached else np.nan for entry in repeats]),
        end_errors=np.array([entry.end_error for entry in repeats], float),
        end_nees=np.array([np.nan if entry.end_nees is None else entry.end_nees for entry in repeats], float),
    )


# --- rendering -------------------------------------------------------------------------------------


def render_sensing(experiment: SensingExperiment, figure_links: list[str]) -> list[str]:
    """The Markdown lines of the section (without its heading)."""
    sensing, example = experiment.sensing, experiment.example
    first = experiment.conditions[0]
    lines = [
        f"`configs/fitts-sensing.yaml` executes {len(first.tasks)} tasks of the paper's grid by MPC "
        f"({first.pooled('reached').size} reaches per condition) whose controller does not see the arm (docs/MODEL.md, "
        "\"MPC with sensory noise, delay and state estimation\"): every executed interval ends with one measurement "
        f"of the hand position and velocity (sensory noise densities {sensing['position_std']:g} m and "
        f"{sensing['velocity_std']:g} m/s, Van Wouwe et al. 2022), delivered after the delay to an extended Kalman "
        "filter on the arm model; the stop test reads the estimate and every replan starts from it (with "
        f"`mpc.replan_covariance: {experiment.replan_covariance}`). The true end point is scored apart: inside the target by the stop test's per-axis criterion, and "
        "its distance to the target centre. The true-state condition is the paper's MPC on the same motor noise "
        "samples (a trial's seeds do not depend on the sensing settings).",
        "",
        "| condition | reached (stop test) | truly inside | end error (mm) | mean MD (s) | Fitts a (s) | b (s/bit) | R^2 | b, truly inside only (s/bit) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for condition in experiment.conditions:
        reached, inside = condition.pooled("reached"), condition.pooled("true_inside")
        errors = condition.pooled("end_errors")[reached]
        stop, true = condition.fits["stop"], condition.fits["true"]
        lines.append(
            f"| {condition.label} | {reached.mean():.1%} | {(reached & inside).mean():.1%} | "
            f"{_mean(errors * 1e3, '.1f')} | {_mean(condition.pooled('durations'), '.3f')} | {_fit_cells(stop)} | "
            f"{true if isinstance(true, str) else format(true.b, '.3f')} |"
        )
    lines += ["", "Fitts fits: ID = log2(2A/W), W = 2r, repeats averaged per task; "
              "`fittsctl fit runs/reproduce/sensing/ekf-delay-0.05 --mpc-success true` gives the last column's fit.",
              "", "### Durations and true success against target size", ""]
    lines += _radius_rows(experiment.conditions)
    lines += ["", "### Filter consistency", ""]
    lines += _consistency_rows([condition for condition in experiment.conditions if condition.estimator == "ekf"])
    lines += ["", "### The example reach", "",
              f"`configs/reach-sensing.yaml` (delay {experiment.example_delay_s:g} s), {example['repeats']} repeats: "
              f"{example['reached']} reached, true success {example['true_success_fraction']:.0%}, mean end error "
              f"{_stat(example['end_error'], 1e3, '.1f')} mm, mean end NEES {_stat(example['end_nees'], 1, '.2f')}, "
              f"mean MD {_stat(example['duration'], 1, '.3f')} s.", "", *figure_links]
    return lines


def _radius_rows(conditions: list[SensingCondition]) -> list[str]:
    """Per radius and condition, the mean MD of the reached repeats and the fraction truly successful."""
    radii = sorted({round(task.radius_m, 6) for task in conditions[0].tasks})
    targets = sum(1 for task in conditions[0].tasks if round(task.radius_m, 6) == radii[0])
    lines = [f"Means over the {targets} targets of each radius: MD of the reached repeats (s), and the fraction of "
             "reaches that stopped truly inside the target.", "",
             "| radius (mm) | " + " | ".join(condition.label for condition in conditions) + " |",
             "| ---: |" + " ---: |" * len(conditions)]
    for radius in radii:
        cells = []
        for condition in conditions:
            group = [task for task in condition.tasks if round(task.radius_m, 6) == radius]
            durations = np.concatenate([task.durations for task in group])
            inside = np.concatenate([task.reached & task.true_inside for task in group])
            cells.append(f"{_mean(durations, '.3f')} s, {inside.mean():.0%}")
        lines.append(f"| {radius * 1e3:g} | " + " | ".join(cells) + " |")
    return lines


def _consistency_rows(conditions: list[SensingCondition]) -> list[str]:
    lines = [
        "The normalized estimation error squared at the end of each reach, `e^T Sigma^-1 e` with `e` the true minus "
        "the estimated state, is chi-square with 4 degrees of freedom for a consistent filter: its mean over R "
        f"reaches lies in the 95 % band of chi-square(4R)/R, and about 5 % of the values exceed {CHI2_95_4DOF:.2f}. "
        "Two things make the test approximate here: the arm starts exactly at the start state while the filter "
        "starts with the task's `P_0` (too cautious at first), and the reach stops where the estimate passes the "
        "stop test (a selection on the estimate).",
        "",
        "| condition | reaches | mean end NEES | 95 % band of the mean | above the 95 % quantile |",
        "| --- | ---: | ---: | --- | ---: |",
    ]
    for condition in conditions:
        nees = condition.pooled("end_nees")
        nees = nees[np.isfinite(nees)]
        if not nees.size:
            lines.append(f"| {condition.label} | 0 | no finite end NEES (no sensory noise: the filter is certain) | | |")
            continue
        low, high = mean_nees_band(nees.size)
        verdict = "inside" if low <= nees.mean() <= high else "outside"
        lines.append(f"| {condition.label} | {nees.size} | {nees.mean():.3f} | [{low:.3f}, {high:.3f}] ({verdict}) | "
                     f"{np.mean(nees > CHI2_95_4DOF):.1%} |")
    return lines


def _fit_cells(fit: LineFit | str) -> str:
    if isinstance(fit, str):
        return f"{fit} | | "
    return f"{fit.a:.3f} | {fit.b:.3f} | {fit.r2:.2f}"


def _mean(values: np.ndarray, spec: str) -> str:
    finite = values[np.isfinite(values)]
    return format(float(finite.mean()), spec) if finite.size else "n/a"


def _stat(statistics: dict | None, scale: float, spec: str) -> str:
    return "n/a" if statistics is None else format(statistics["mean"] * scale, spec)
