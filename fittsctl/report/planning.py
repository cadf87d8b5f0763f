"""The reproduction report's section "Planning variability": the paper's tasks planned from random first guesses.

Runs the multi-start sweep (``configs/fitts-planning.yaml``: the paper's 128 tasks, 20 starts each) and the
example reach with as many starts, and renders how many distinct optima the plan NLP has, how often a random
start finds the best one and whether that depends on target size (Al Borno et al. 2020's prediction), the
Fitts fit of the mean over starts beside that of the best plan, and whether the slow family of local optima
appears from random starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fittsctl.analysis.fitting import LineFit, NotEnoughTrials, fit_line, planning_statistics
from fittsctl.config import SweepConfig, TaskConfig
from fittsctl.metrics import index_of_difficulty
from fittsctl.runs.stages import run_plan
from fittsctl.runs.storage import read_run
from fittsctl.runs.sweep import run_sweep, trial_folder

SLOW_FACTOR = 2.0
"""A converged start belongs to the slow family when its duration exceeds this many times its task's best."""


@dataclass(frozen=True)
class PlanningTask:
    """One task's starts, as the section uses them."""

    distance_m: float
    radius_m: float
    id_bits: float
    """log2(2A/W), W = 2r."""
    starts: int
    durations: np.ndarray
    """(converged,) s: the converged starts' durations."""
    objectives: np.ndarray
    statistics: dict[str, float]
    """:func:`fittsctl.analysis.fitting.planning_statistics` of the task: the numbers ``fit`` reports."""

    @property
    def converged(self) -> int:
        return int(self.durations.size)

    @property
    def best_duration(self) -> float:
        return float(self.durations[np.argmin(self.objectives)]) if self.converged else np.nan

    @property
    def at_best_fraction(self) -> float:
        return self.statistics["starts_at_best_fraction"]

    @property
    def optima(self) -> int:
        return int(self.statistics["optima"])

    @property
    def spread(self) -> float:
        """Std (ddof 1) of the duration over the converged starts, s; NaN under two."""
        return self.statistics["duration_std_over_starts_s"]


@dataclass
class PlanningExperiment:
    """What the section shows."""

    sweep_dir: Path
    example_dir: Path
    settings: dict = field(default_factory=dict)
    """The sweep's ``planning`` settings (of its first trial; the seeds differ per trial)."""
    tasks: list[PlanningTask] = field(default_factory=list)


def run_planning_experiment(sweep: SweepConfig, trials: list, example: TaskConfig, out_dir: Path, workers: int) -> PlanningExperiment:
    """Run the multi-start sweep into ``out_dir/sweep`` and the example reach with the sweep's planning settings
    into ``out_dir/example``."""
    experiment = PlanningExperiment(out_dir / "sweep", out_dir / "example")
    run_sweep(sweep, trials, experiment.sweep_dir, workers)
    planning = trials[0].task.planning
    experiment.settings = planning.model_dump(mode="json")
    experiment.tasks = [planning_task(trial_folder(experiment.sweep_dir, trial)) for trial in trials]
    run_plan(example.with_changes(planning={**experiment.settings, "seed": 0}), experiment.example_dir, force=True)
    return experiment


def planning_task(run_folder: Path) -> PlanningTask:
    """The starts of one multi-start plan run."""
    run = read_run(run_folder)
    starts, config = run.starts, run.config
    converged = starts.success
    return PlanningTask(
        distance_m=config.distance_m, radius_m=config.radius,
        id_bits=index_of_difficulty("fitts", config.distance_m, config.radius), starts=starts.duration.size,
        durations=starts.duration[converged], objectives=starts.objective[converged], statistics=planning_statistics(starts),
    )


# --- rendering -------------------------------------------------------------------------------------


def _line(ids: np.ndarray, values: np.ndarray) -> LineFit | str:
    try:
        return fit_line(ids, values)
    except NotEnoughTrials as error:
        return str(error)


def _trend(ids: np.ndarray, values: np.ndarray) -> str:
    """Least-squares slope per bit and Pearson r of ``values`` against ID."""
    usable = np.isfinite(values)
    if usable.sum() < 3 or np.ptp(values[usable]) == 0:
        return "constant" if usable.sum() >= 3 else "too few tasks"
    slope = np.polyfit(ids[usable], values[usable], 1)[0]
    return f"{slope:+.3g} per bit (r = {np.corrcoef(ids[usable], values[usable])[0, 1]:+.2f})"


def render_planning(experiment: PlanningExperiment, default_fit: dict | None, figure_links: list[str]) -> list[str]:
    """The Markdown lines of the section (without its heading). ``default_fit`` is the plan mode's Fitts fit of
    the paper's sweep (one plan per task from the default guess), shown beside the multi-start fits."""
    tasks, settings = experiment.tasks, experiment.settings
    starts = sum(task.starts for task in tasks)
    converged = sum(task.converged for task in tasks)
    low, high = settings["duration_range_s"]
    lines = [
        f"`configs/fitts-planning.yaml` plans each of the paper's {len(tasks)} tasks from {settings['starts']} random first "
        f"guesses (docs/MODEL.md, \"Planning variability\"): T ~ U({low:g}, {high:g}) s, activations ~ U(0.001, "
        f"{settings['activation_max']:g}) per point and muscle, the smooth joint path plus a random perturbation of "
        f"amplitude {settings['path_perturbation_rad']:g} rad; each start is solved on the one built NLP with IPOPT's "
        f"`{settings['mu_strategy']}` barrier update and a budget of {settings['max_iter']} iterations (a start that needs "
        f"more has failed). {converged} of {starts} starts ({converged / starts:.1%}) converged.",
        "",
        "### Distinct optima",
        "",
        *_optima_rows(tasks),
        "",
        *_slow_family(tasks),
        "",
        "### Dependence on target size",
        "",
        *_size_rows(tasks),
        "",
        "### Fitts' law from the best plan and from the mean over starts",
        "",
        *_fit_rows(tasks, default_fit),
        "",
        *figure_links,
    ]
    return lines


def _optima_rows(tasks: list[PlanningTask]) -> list[str]:
    counts = np.array([task.optima for task in tasks])
    at_best = np.array([task.at_best_fraction for task in tasks])
    lines = ["Starts whose cost and duration agree within 0.1 % reached one optimum. Distinct optima per task:", "",
             "| optima | tasks |", "| ---: | ---: |"]
    lines += [f"| {value} | {int(np.sum(counts == value))} |" for value in range(counts.min(), counts.max() + 1) if np.any(counts == value)]
    lines += ["", f"A random start reached the task's best optimum in {at_best.mean():.1%} of all starts on average "
              f"(per task {at_best.min():.0%}-{at_best.max():.0%})."]
    return lines


def _slow_family(tasks: list[PlanningTask]) -> list[str]:
    """The converged starts far slower than their task's best: the slow family of local optima."""
    slow_durations, cost_ratios, slow_tasks = [], [], 0
    for task in tasks:
        if not task.converged:
            continue
        best_cost = task.objectives.min()
        slow = task.durations > SLOW_FACTOR * task.best_duration
        slow_tasks += bool(np.any(slow))
        slow_durations += list(task.durations[slow])
        cost_ratios += list(task.objectives[slow] / best_cost)
    if not slow_durations:
        return [f"No converged start is slower than {SLOW_FACTOR:g} times its task's best plan: random starts do not "
                "reach a slow family of optima here."]
    return [f"Slow family: {len(slow_durations)} converged starts in {slow_tasks} tasks end more than {SLOW_FACTOR:g} times "
            f"slower than their task's best plan, at T = {min(slow_durations):.2f}-{max(slow_durations):.2f} s and "
            f"{min(cost_ratios):.1f}-{max(cost_ratios):.1f} times the best cost (a poorly scaled covariance formulation "
            "reached optima of T 0.75-1.6 s, see \"Local optima\" above)."]


def _mean_cell(values: list[float], spec: str) -> str:
    """The mean of the finite ``values`` formatted with ``spec``; n/a without any."""
    finite = [value for value in values if np.isfinite(value)]
    return format(float(np.mean(finite)), spec) if finite else "n/a"


def _size_rows(tasks: list[PlanningTask]) -> list[str]:
    """Per radius, means over the tasks; and each measure's trend against ID over all tasks."""
    radii = sorted({round(task.radius_m, 6) for task in tasks})
    lines = ["Means over the 16 targets of each radius (Al Borno et al. 2020: smaller targets leave fewer good solutions "
             "and a larger spread of durations):", "",
             "| radius (mm) | converged starts | starts at the best optimum | distinct optima | MD spread over starts (ms) | mean MD over starts (s) |",
             "| ---: | ---: | ---: | ---: | ---: | ---: |"]
    for radius in radii:
        group = [task for task in tasks if round(task.radius_m, 6) == radius]
        converged = np.mean([task.converged / task.starts for task in group])
        at_best = np.mean([task.at_best_fraction for task in group])
        optima = np.mean([task.optima for task in group])
        spread = _mean_cell([task.spread * 1e3 for task in group], ".1f")
        mean_md = _mean_cell([task.durations.mean() for task in group if task.converged], ".3f")
        lines.append(f"| {radius * 1e3:g} | {converged:.1%} | {at_best:.1%} | {optima:.2f} | {spread} | {mean_md} |")
    ids = np.array([task.id_bits for task in tasks])
    measures = {
        "fraction of starts at the best optimum": np.array([task.at_best_fraction for task in tasks]),
        "distinct optima": np.array([task.optima for task in tasks], float),
        "MD spread over starts (s)": np.array([task.spread for task in tasks]),
    }
    lines += ["", "Against ID over all tasks (least-squares slope, Pearson r):", ""]
    lines += [f"- {name}: {_trend(ids, values)}" for name, values in measures.items()]
    return lines


def _fit_rows(tasks: list[PlanningTask], default_fit: dict | None) -> list[str]:
    usable = [task for task in tasks if task.converged]
    ids = np.array([task.id_bits for task in usable])
    rows = {"best start (least cost)": _line(ids, np.array([task.best_duration for task in usable])),
            "mean over converged starts": _line(ids, np.array([task.durations.mean() for task in usable]))}
    lines = ["| plan | tasks | a (s) | b (s/bit) | R^2 |", "| --- | ---: | ---: | ---: | ---: |"]
    if default_fit and "a" in default_fit:
        lines.append(f"| default guess (the paper's sweep) | {default_fit['n_trials']} | {default_fit['a']:.3f} | "
                     f"{default_fit['b']:.3f} | {default_fit['r2']:.3f} |")
    for label, fit in rows.items():
        if isinstance(fit, str):
            lines.append(f"| {label} | {len(usable)} | {fit} | | |")
        else:
            lines.append(f"| {label} | {len(usable)} | {fit.a:.3f} | {fit.b:.3f} | {fit.r2:.3f} |")
    lines += ["", "`fittsctl fit runs/reproduce/planning/sweep --planning best` and `--planning mean` give these fits "
              "(ID = log2(2A/W), W = 2r)."]
    return lines
