"""The ``reproduce`` stage: the paper's experiment, the checks, and a report generated from them.

Runs the sweep (plan and MPC) and the width experiment, fits Fitts' law with every ID formula (and, for
the question which mechanism makes the fit, the bound-state subsets, the two-part model and the
effective width), draws the figures, plans the paper's example task and checks its covariance by Monte Carlo, probes the local optima of the plan
NLP with the first guess of the paper's MATLAB code, compares the two replan covariances of MPC, and writes a Markdown report
in which every number comes from these results (nothing is typed by hand), with the wall time of
every stage on the machine it ran on.
"""

from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import casadi as ca
import numpy as np

from fittsctl import __version__
from fittsctl.config import load_sweep_config, load_task
from fittsctl.analysis.fitting import (
    ACTIVE_USAGE,
    EFFECTIVE,
    HUMAN_A_RANGE_S,
    HUMAN_B_RANGE_S_PER_BIT,
    HUMAN_T_DELAY,
    ID_FORMULAS,
    PAPER_FITS,
    PAPER_T_DELAY,
    FitOptions,
    FitReport,
    bound_state,
    fit_records,
    index_of_difficulty,
    r2_text,
    read_records,
)
from fittsctl.analysis.noise_check import MAX_SAMPLES, check_noise, store_noise_check
from fittsctl.control.mpc import check_mpc_task
from fittsctl.errors import ConfigError
from fittsctl.ocp.problem import plan_parameters, problem_for
from fittsctl.report.feedback import FeedbackExperiment, render_feedback, run_feedback_experiment
from fittsctl.report.planning import PlanningExperiment, render_planning, run_planning_experiment
from fittsctl.report.plotting import plot_runs, select_extremes
from fittsctl.report.sensing import SensingExperiment, render_sensing, run_sensing_experiment, sensing_conditions
from fittsctl.runs.outputs import make_folder, write_text_atomic
from fittsctl.runs.stages import run_mpc, run_plan
from fittsctl.runs.storage import repeat_folder_name
from fittsctl.runs.sweep import run_sweep
from fittsctl.runs.trials import enumerate_trials

# The paper's captions of Figs. 4-5: peak hand speed (m/s) at normalized time.
PAPER_KINEMATICS = {
    "plan": {"highest V_max": (1.05, 0.68), "lowest V_max": (0.76, 0.50)},
    "mpc": {"highest V_max": (2.04, 0.67), "lowest V_max": (0.76, 0.50)},
}
PAPER_ID_RANGE = (2.14, 3.22)
# The local-optimum probe: the first guess of the paper's MATLAB code, alone and with covariance variables scaled ten times coarser.
PAPER_CODE_GUESS = ["initial_guess.state=hold", "initial_guess.duration_s=0.8", "solver.constr_mult_init_max=1000"]
PAPER_CODE_LIKE = [*PAPER_CODE_GUESS, "solver.covariance_scale=[0.1, 0.1, 1.0, 1.0]"]
PROBE_TARGETS = ((0.0, 0.35), (0.0, 0.45), (0.0, 0.60), (0.1, 0.45), (0.1, 0.60))


@dataclass
class Reproduction:
    """Everything the report shows."""

    sweep_dir: Path
    task_dir: Path
    figures: dict[str, Path] = field(default_factory=dict)
    reports: dict[str, FitReport] = field(default_factory=dict)
    records: list = field(default_factory=list)
    stage_times: list[tuple[str, float, str]] = field(default_factory=list)
    noise: dict = field(default_factory=dict)
    probe: list[dict] = field(default_factory=list)
    replan_covariance: dict[str, dict] = field(default_factory=dict)
    linearization: dict[str, dict] = field(default_factory=dict)
    """Per noise linearization: the example task's planned T and its Monte Carlo check."""
    sweep_radii: tuple[float, float] = (0.0, 0.0)
    width_dir: Path | None = None
    """The width experiment's sweep folder; None when it was skipped."""
    width_records: list = field(default_factory=list)
    width_reports: dict[str, FitReport] = field(default_factory=dict)
    """The width experiment's fits with the ``fitts`` ID and with the effective ID."""
    feedback: FeedbackExperiment | None = None
    """Open-loop and feedback plans side by side; None when skipped."""
    planning: PlanningExperiment | None = None
    """The paper's tasks planned from random first guesses; None when skipped."""
    sensing: SensingExperiment | None = None
    """The paper's tasks executed by MPC with sensing and an EKF at several delays; None when skipped."""


class _Stage:
    """Times a block and records it as a row of the report's wall-time table."""

    def __init__(self, result: Reproduction, name: str):
        self.result, self.name, self.note = result, name, ""

    def __enter__(self):
        self.started = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if exc[0] is None:
            self.result.stage_times.append((self.name, time.perf_counter() - self.started, self.note))


def reproduce(
    sweep_file: Path, task_file: Path, out_dir: Path, report_path: Path, workers: int, samples: int = 2000, dpi: int = 160,
    width_file: Path | None = None, feedback_file: Path | None = None, feedback_task_file: Path | None = None,
    planning_file: Path | None = None, sensing_file: Path | None = None, sensing_task_file: Path | None = None,
) -> Reproduction:
    """Run every stage into ``out_dir`` and write the report to ``report_path`` (figures beside it).
    ``width_file`` is the width experiment's sweep (run into ``out_dir/width``), ``feedback_file`` the sweep of
    open-loop and feedback plans (into ``out_dir/feedback``, with the example ``feedback_task_file``, by default
    ``task_file``, planned both ways), ``planning_file`` the multi-start sweep (into ``out_dir/planning``, with
    ``task_file`` planned from as many starts), ``sensing_file`` the sweep of MPC with sensing (into
    ``out_dir/sensing``, once per delay and once with the true state, with the example ``sensing_task_file``,
    which must use ``mpc.estimator: ekf``; by default ``task_file`` with it);
    None skips each. Every input (the sweeps, the tasks, ``workers``,
    ``samples``) is validated before the first solve."""
    if workers < 1:
        raise ConfigError("--workers", f"{workers} must be at least 1")
    if not 2 <= samples <= MAX_SAMPLES:
        raise ConfigError("--samples", f"{samples} must be between 2 and {MAX_SAMPLES}")
    sweep = load_sweep_config(sweep_file)
    trials = enumerate_trials(sweep, sweep_file)
    width = None
    if width_file is not None:
        width_sweep = load_sweep_config(width_file)
        width = (width_sweep, enumerate_trials(width_sweep, width_file))
    feedback = None
    if feedback_file is not None:
        feedback_sweep = load_sweep_config(feedback_file)
        feedback = (feedback_sweep, enumerate_trials(feedback_sweep, feedback_file), load_task(feedback_task_file or task_file))
    planning = None
    if planning_file is not None:
        planning_sweep = load_sweep_config(planning_file)
        planning = (planning_sweep, enumerate_trials(planning_sweep, planning_file))
    sensing = None
    if sensing_file is not None:
        conditions = sensing_conditions(load_sweep_config(sensing_file), sensing_file)
        if sensing_task_file is None:
            sensing_task = load_task(task_file, overrides=["mpc.estimator=ekf"])
        else:
            sensing_task = load_task(sensing_task_file)
            if sensing_task.mpc.estimator != "ekf":
                raise ConfigError(str(sensing_task_file), f"{sensing_task.mpc.estimator}: the sensing section's example "
                                  "reach needs mpc.estimator ekf (configs/reach-sensing.yaml)", key="mpc.estimator")
        check_mpc_task(sensing_task, str(sensing_task_file or task_file))
        sensing = (conditions, sensing_task)
    task = load_task(task_file)
    if report_path.is_dir():
        raise ConfigError("--report", f"{report_path} is a folder; give the Markdown file to write")
    result = Reproduction(out_dir / "sweep", out_dir / "task")
    figures_dir = report_path.parent / "figures"
    make_folder(figures_dir, "--report")

    with _Stage(result, "sweep (plan and mpc)") as stage:
        run = run_sweep(sweep, trials, result.sweep_dir, workers)
        stage.note = f"{len(trials)} trials on {workers} workers; {len(run.ran)} run, {run.skipped} already complete"
        radii = sweep.grid.get("radius", [])
        result.sweep_radii = (min(radii), max(radii)) if radii else (math.nan, math.nan)
    if width is not None:
        with _Stage(result, "width sweep (plan and mpc)") as stage:
            result.width_dir = out_dir / "width"
            run = run_sweep(*width, result.width_dir, workers)
            stage.note = f"{len(width[1])} trials on {workers} workers; {len(run.ran)} run, {run.skipped} already complete"
    if feedback is not None:
        with _Stage(result, "feedback sweep (plans, open loop and feedback)") as stage:
            result.feedback = run_feedback_experiment(*feedback, out_dir / "feedback", workers, samples)
            stage.note = (f"{len(feedback[1])} trials on {workers} workers, the example reach both ways, "
                          f"{samples} closed-loop executions")
    if planning is not None:
        with _Stage(result, "planning sweep (random starts per task)") as stage:
            result.planning = run_planning_experiment(*planning, task, out_dir / "planning", workers)
            starts = result.planning.settings["starts"]
            stage.note = (f"{len(planning[1])} trials x {starts} starts on {workers} workers, "
                          f"the example reach from {starts} starts")
    if sensing is not None:
        with _Stage(result, "sensing sweeps (MPC with an EKF, three delays, and the true state)") as stage:
            result.sensing = run_sensing_experiment(*sensing, out_dir / "sensing", workers)
            trials = len(result.sensing.conditions[0].tasks)
            stage.note = (f"{len(result.sensing.conditions)} x {trials} trials on {workers} workers, "
                          "the example reach with sensing")
    with _Stage(result, "fit (every ID formula)") as stage:
        result.records = read_records([result.sweep_dir])
        result.reports = {name: fit_records(result.records, FitOptions(id_formula=name)) for name in ID_FORMULAS}
        stage.note = f"{len(result.records)} tasks read"
        if result.width_dir is not None:
            result.width_records = read_records([result.width_dir])
            result.width_reports = {name: fit_records(result.width_records, FitOptions(id_formula=name)) for name in ("fitts", EFFECTIVE)}
            stage.note += f", {len(result.width_records)} of the width experiment (fitts and effective ID)"
    with _Stage(result, "plan of the example task") as stage:
        run_plan(task, result.task_dir, force=True)
        stage.note = f"{task.name}: target {list(task.target)} m, radius {task.radius} m"
    with _Stage(result, "check-noise of the example task") as stage:
        check = check_noise(result.task_dir, samples=samples, seed=0)
        store_noise_check(result.task_dir, check)
        result.noise = check.summary()
        stage.note = f"{samples} Monte Carlo executions"
    with _Stage(result, "plot") as stage:
        for path in plot_runs([result.sweep_dir], ["fitts", "two-part", "velocity"], figures_dir, "png", dpi):
            result.figures[path.stem] = path
        if result.width_dir is not None:
            for path in plot_runs([result.width_dir], ["fitts", "two-part"], figures_dir / "width", "png", dpi):
                result.figures[f"width-{path.stem}"] = path
        for path in plot_runs([result.task_dir], ["trajectory", "activations", "check-noise"], figures_dir / "task", "png", dpi):
            result.figures[f"task-{path.stem}"] = path
        if result.feedback is not None:
            two_part = any(not isinstance(fit, str) for fit in result.feedback.report.two_part.values())
            kinds = ["fitts", "two-part"] if two_part else ["fitts"]
            for path in plot_runs([result.feedback.sweep_dir], kinds, figures_dir / "feedback", "png", dpi):
                result.figures[f"feedback-{path.stem}"] = path
            example = result.feedback.example_dirs["feedback"]
            for path in plot_runs([example], ["feedback", "check-noise", "activations"], figures_dir / "feedback-task", "png", dpi):
                result.figures[f"feedback-task-{path.stem}"] = path
        if result.planning is not None:
            for path in plot_runs([result.planning.sweep_dir], ["starts"], figures_dir / "planning", "png", dpi):
                result.figures[f"planning-{path.stem}"] = path
            for path in plot_runs([result.planning.example_dir], ["starts"], figures_dir / "planning-task", "png", dpi):
                result.figures[f"planning-task-{path.stem}"] = path
        if result.sensing is not None:
            for condition in result.sensing.conditions:
                for path in plot_runs([condition.sweep_dir], ["fitts"], figures_dir / "sensing" / condition.sweep_dir.name, "png", dpi):
                    result.figures[f"sensing-{condition.sweep_dir.name}-{path.stem}"] = path
            example = result.sensing.example_dir / repeat_folder_name(result.sensing.example["per_repeat"][0]["repeat"])
            for path in plot_runs([example], ["trajectory", "estimation"], figures_dir / "sensing-task", "png", dpi):
                result.figures[f"sensing-task-{path.stem}"] = path
        stage.note = f"{len(result.figures)} figures"
    with _Stage(result, "local-optimum probe") as stage:
        result.probe = _probe_local_optima(task_file)
        stage.note = f"{len(result.probe)} tasks, solved three ways"
    with _Stage(result, "noise linearization comparison") as stage:
        for choice in ("zero", "paper-code"):
            folder = out_dir / f"task-linearization-{choice}"
            run = run_plan(load_task(task_file, overrides=[f"noise_linearization={choice}"]), folder, force=True)
            result.linearization[choice] = {"duration": run.solution.duration, **check_noise(folder, samples, 0).summary()}
        stage.note = f"the example task planned with w = 0 and with the paper's MATLAB code's w, {samples} executions each"
    with _Stage(result, "MPC replan covariance comparison") as stage:
        for choice in ("initial", "predicted"):
            folder = out_dir / f"mpc-{choice}"
            summary = run_mpc(load_task(task_file, overrides=[f"mpc.replan_covariance={choice}"]), folder, force=True).summary.to_json()
            result.replan_covariance[choice] = summary
        stage.note = f"the example task, {summary['repeats']} repeats each"
    write_text_atomic(report_path, render(result, report_path))
    return result


def _probe_local_optima(task_file: Path) -> list[dict]:
    rows = []
    for target in PROBE_TARGETS:
        row = {"target": target}
        for label, overrides in (("default", []), ("code_guess", PAPER_CODE_GUESS), ("code_like", PAPER_CODE_LIKE)):
            task = load_task(task_file, overrides=[*overrides, f"target=[{target[0]}, {target[1]}]"])
            problem = problem_for(task)
            parameters = plan_parameters(task)
            solution = problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess))
            row[label] = {"duration": solution.duration, "objective": solution.objective, "status": solution.return_status}
        rows.append(row)
    return rows


# --- rendering -------------------------------------------------------------------------------


def _f(value, digits: int = 3) -> str:
    return "–" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}f}"


def _percent(value: float | None, signed: bool = True) -> str:
    return "n/a" if value is None else f"{value:{'+' if signed else ''}.1%}"


def _yes(flag: bool) -> str:
    return "yes" if flag else "**no**"


def render(result: Reproduction, report_path: Path) -> str:
    """The report as Markdown; figure links are relative to ``report_path``."""
    fitts = result.reports["fitts"]
    lines = [
        "# Reproduction of the paper's Fitts experiment",
        "",
        f"Generated by `make reproduce` ({datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}; fittsctl {__version__}, "
        f"CasADi {ca.__version__}, Python {platform.python_version()}, {platform.machine()} with {os.cpu_count()} CPUs). "
        "Every number below is computed from the run folders; do not edit this file, run `make reproduce` again.",
        "",
        "## Verdict",
        "",
        *_verdicts(result),
        "",
        "## Convergence",
        "",
    ]
    lines += _convergence(result)
    lines += ["", "## Fitts' law", "", "Least squares `MD = a + b ID` per mode; MPC repeats averaged per task first. "
              "`A` is the distance from the start hand position to the target centre, `W = 2 r`.", ""]
    lines += _fit_table(result)
    lines += ["", f"![Fitts' law]({_relative(result.figures['fitts'], report_path)})", ""]
    lines += ["## Kinematics", ""]
    lines += _kinematics(result, fitts)
    lines += ["", f"![velocity profiles]({_relative(result.figures['velocity'], report_path)})", ""]
    lines += ["## Which mechanism makes the fit", ""]
    lines += _mechanism(result, report_path)
    lines += [""]
    lines += ["## Feedback plan", ""]
    if result.feedback is None:
        lines += ["The feedback experiment was not run (`fittsctl reproduce --skip-feedback`).", ""]
    else:
        lines += [*render_feedback(result.feedback, _figure_links(result, "feedback", report_path)), ""]
    lines += ["## Planning variability", ""]
    if result.planning is None:
        lines += ["The planning-variability experiment was not run (`fittsctl reproduce --skip-planning`).", ""]
    else:
        lines += [*render_planning(result.planning, result.reports["fitts"].to_json()["fits"].get("plan"),
                                   _figure_links(result, "planning", report_path)), ""]
    lines += ["## MPC with sensing", ""]
    if result.sensing is None:
        lines += ["The sensing experiment was not run (`fittsctl reproduce --skip-sensing`).", ""]
    else:
        lines += [*render_sensing(result.sensing, _figure_links(result, "sensing", report_path)), ""]
    lines += ["## Monte Carlo check of the covariance approximation", ""]
    lines += _noise(result)
    lines += ["", f"![check-noise]({_relative(result.figures['task-check-noise'], report_path)}) "
              f"![trajectory]({_relative(result.figures['task-trajectory'], report_path)})", ""]
    lines += ["## Differences from the paper, and why", ""]
    lines += _differences(result)
    lines += ["", "## Wall time of each stage", "", "| stage | wall time (s) | what |", "| --- | ---: | --- |"]
    lines += [f"| {name} | {seconds:.1f} | {note} |" for name, seconds, note in result.stage_times]
    lines += ["", f"Activations of the example plan: ![activations]({_relative(result.figures['task-activations'], report_path)})", ""]
    return "\n".join(lines)


def _verdicts(result: Reproduction) -> list[str]:
    """The report's lead: the paper's claim, then per experiment and mode the single-slope fit beside the two-part
    slopes and the verdict of ``fittsctl fit`` (docs/MODEL.md, "Fitts' law and its analysis")."""
    rows = [("paper's grid", result.reports["fitts"])]
    if result.width_reports:
        rows.append(("width experiment", result.width_reports["fitts"]))
    if result.feedback is not None and result.feedback.report is not None:
        rows.append(("feedback experiment", result.feedback.report))
    lines = [
        "The paper concludes that both its offline plan (a = 0.25 s, b = 0.19 s/bit, R² 0.81) and its MPC (a = 0.30 s, "
        "b = 0.13 s/bit, R² 0.72) follow Fitts' law `MD = a + b ID`. A single line fits here too, but a good R² does not "
        "show that distance and width act through one ID: Welford's two-part model `MD = a + b_A log2(A) - b_W log2(W)` "
        "separates them, and Fitts' law needs `b_A = b_W` with the accuracy bound, through which the width acts, active "
        "(docs/MODEL.md, \"Fitts' law and its analysis\"). What the runs below say, mode by mode:",
        "",
        "| experiment | mode | b of `MD = a + b ID` (s/bit), R² | b_A (s/bit) | b_W (s/bit) | bound active | verdict |",
        "| --- | --- | --- | ---: | ---: | ---: | --- |",
    ]
    for experiment, report in rows:
        document = report.to_json()
        for mode, verdict in document["verdict"].items():
            fit, two_part = document["fits"][mode], document["two_part"][mode]
            line = f"{_f(fit['b'])} ± {_f(fit['b_stderr'])}, {_f(fit['r2'])}" if "b" in fit else fit["error"]
            slopes = ([f"{_f(two_part[key])} ± {_f(two_part[key + '_stderr'])}" for key in ("b_A", "b_W")]
                      if "b_A" in two_part else ["", ""])
            active = f"{fit['n_bound_active']} of {fit['n_trials']}"
            lines.append(f"| {experiment} | {mode} | {line} | {' | '.join(slopes)} | {active} | **{verdict['conclusion']}** |")
    lines += [""]
    for experiment, report in rows:
        lines += [f"- {experiment}, {mode}: {verdict.text}." for mode, verdict in report.verdicts.items()]
    if result.sensing is not None:
        lines += [f"- MPC with sensing, {condition.label}: {condition.verdict.text}."
                  for condition in result.sensing.conditions if condition.verdict is not None]
    return lines


def _figure_links(result: Reproduction, section: str, report_path: Path) -> list[str]:
    """Markdown image links to the figures of ``section`` (those named ``section-...``)."""
    return [f"![{section}: {name}]({_relative(path, report_path)})" for name, path in result.figures.items()
            if name.startswith(f"{section}-")]


def _relative(path: Path, report_path: Path) -> str:
    return os.path.relpath(path, report_path.parent)


def _convergence(result: Reproduction) -> list[str]:
    lines = []
    for mode in ("plan", "mpc"):
        records = [record for record in result.records if record.mode == mode]
        if not records:
            continue
        usable = sum(record.failure is None for record in records)
        if mode == "plan":
            lines.append(f"- plan: {usable} of {len(records)} plans converged ({usable / len(records):.0%}).")
        else:
            executions = sum(record.repeats for record in records)
            reached = sum(len(record.durations) for record in records)
            lines.append(
                f"- mpc: {reached} of {executions} executions reached the target ({reached / executions:.0%}); "
                f"{usable} of {len(records)} tasks have at least one reached repeat."
            )
    return lines


def _fit_table(result: Reproduction) -> list[str]:
    lines = [
        "| mode | ID formula | a (s) | b (s/bit) | R² | trials | skipped | ID range (bits) | paper a, b, R² | a in human range | b in human range |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- | --- | --- | --- |",
    ]
    for name, report in result.reports.items():
        document = report.to_json()
        for mode, entry in document["fits"].items():
            if "error" in entry:
                lines.append(f"| {mode} | {name} | {entry['error']} | | | {entry['n_trials']} | {entry['n_skipped']} | | | | |")
                continue
            paper = PAPER_FITS[mode]
            lines.append(
                f"| {mode} | `{name}` {ID_FORMULAS[name]} | {_f(entry['a'])} ± {_f(entry['a_stderr'])} | "
                f"{_f(entry['b'])} ± {_f(entry['b_stderr'])} | {_f(entry['r2'])} | {entry['n_trials']} | {entry['n_skipped']} | "
                f"{_f(entry['id_range'][0], 2)} – {_f(entry['id_range'][1], 2)} | {paper['a']}, {paper['b']}, {paper['r2']} | "
                f"{_yes(entry['in_human_range']['a'])} | {_yes(entry['in_human_range']['b'])} |"
            )
    lines += [
        "",
        f"Human ranges (Goldberg et al. 2015): a in [{HUMAN_A_RANGE_S[0]}, {HUMAN_A_RANGE_S[1]}] s, "
        f"b in [{HUMAN_B_RANGE_S_PER_BIT[0]}, {HUMAN_B_RANGE_S_PER_BIT[1]}] s/bit. Trials skipped by a formula have ID <= 0.",
    ]
    return lines


def _kinematics(result: Reproduction, fitts: FitReport) -> list[str]:
    lines = [
        "| mode | reach | task | MD (s) | V_max (m/s) | T_max (normalized) | paper V_max at T_max |",
        "| --- | --- | --- | ---: | ---: | ---: | --- |",
    ]
    for label, record in select_extremes(result.records, fitts):
        paper_speed, paper_time = PAPER_KINEMATICS[record.mode][label]
        lines.append(
            f"| {record.mode} | {label} | {Path(record.path).name} | {_f(record.duration)} | {_f(float(np.mean(record.peak_speeds)), 2)} | "
            f"{_f(float(np.mean(record.peak_times)), 2)} | {paper_speed} m/s at {paper_time} |"
        )
    lines += ["", "The reaches are the used trials with the highest and the lowest peak hand speed (the paper's fast and "
              "slow). (The paper's MPC caption repeats the offline slow values.)", "",
              "| mode | t_delay (ours) | over targets | paper | human |", "| --- | ---: | ---: | ---: | ---: |"]
    for mode, metrics in fitts.metrics.items():
        lines.append(f"| {mode} | {_f(metrics['t_delay'])} | {metrics['t_delay_targets']} | {PAPER_T_DELAY[mode]} | ~{HUMAN_T_DELAY} |")
    lines += ["", f"t_delay: the normalized peak time of the largest radius ({result.sweep_radii[1]} m) minus that of the "
              f"smallest ({result.sweep_radii[0]} m) at the same start and target, averaged over the targets."]
    return lines


def _mechanism(result: Reproduction, report_path: Path) -> list[str]:
    """The section "Which mechanism makes the fit": bound states, subset fits, two-part slopes, the width experiment."""
    paper = result.reports["fitts"]
    paper_json = paper.to_json()
    lines = [
        "The accuracy bound of a trial is active when its largest end-point position bound usage "
        f"`sqrt([H P_N H^T]_kk) / (r/2)` is at least {ACTIVE_USAGE} (for MPC: of the last converged plan of each repeat, "
        "averaged over the repeats). Where it is inactive the plan does not use the target size, and the duration "
        "follows the distance alone; Welford's two-part model `MD = a + b_A log2(A) - b_W log2(W)` separates the two "
        "effects, and Fitts' law holds when `b_A = b_W`.",
        "",
        "### On the paper's grid",
        "",
    ]
    lines += _bound_counts(paper_json)
    lines += [""]
    lines += _subset_table(paper_json)
    lines += [""]
    lines += [f"- {mode}: {_never_active(paper.rows, mode)}" for mode in paper.fits]
    lines += ["", "### Two-part model", ""]
    experiments = [("paper's grid", paper_json)]
    width_json = result.width_reports["fitts"].to_json() if result.width_reports else None
    if width_json:
        experiments.append(("width experiment", width_json))
    lines += _two_part_table(experiments)
    if "two-part" in result.figures:
        lines += ["", f"![two-part model on the paper's grid]({_relative(result.figures['two-part'], report_path)})"]
    lines += ["", "### The width experiment", ""]
    if not width_json:
        lines.append("The width experiment was not run (`fittsctl reproduce --skip-width`).")
        return [*lines, "", *_interpretation(paper_json, None)]
    lines += _width_convergence(result.width_records)
    lines += [""]
    lines += _bound_counts(width_json)
    lines += [""]
    effective_json = result.width_reports[EFFECTIVE].to_json()
    lines += _subset_table(width_json, effective_json)
    lines += [""]
    throughput = [
        f"{mode} {_f(stats['mean'], 2)} ± {_f(stats['std'], 2)} bits/s over {stats['n']} tasks"
        for mode, stats in effective_json["throughput"].items() if stats
    ]
    lines.append(
        "Effective width (ISO 9241-411): `W_e = 4.133 SD` of the end points on the task axis (plans: the predicted "
        "covariance; MPC: the executed end points of the repeats), `ID_e = log2(A_e/W_e + 1)`, throughput `TP = ID_e / MD`; "
        f"mean throughput: {'; '.join(throughput) if throughput else 'none (no usable trial)'}."
        + "".join(f" Warning: {warning}." for warning in effective_json["warnings"])
        + " The two are not alike: a plan's spread is its predicted end-point covariance, while MPC stops on the first "
        "executed point inside the target, which cuts its end points off at the target's edge."
    )
    lines += ["", _axis_note(width_json)]
    lines += ["", *[f"![width experiment: {name}]({_relative(result.figures[f'width-{name}'], report_path)})"
                     for name in ("fitts", "two-part") if f"width-{name}" in result.figures]]
    lines += ["", *_interpretation(paper_json, width_json)]
    mpc = paper_json["fits"].get("mpc")
    if mpc is not None:
        usage = [max(row["position_bound_usage_x"], row["position_bound_usage_y"]) for row in paper.rows
                 if row["mode"] == "mpc" and row["used"]]
        largest = f"{max(usage):.2f}" if usage else "n/a"
        lines += ["", f"For MPC the bound usage is that of the last converged plan of each repeat, solved near the end of "
                  f"the reach from `P_0` (`mpc.replan_covariance`): on the paper's grid it is active in {mpc['n_bound_active']} "
                  f"of {mpc['n_trials']} tasks (largest usage {largest}), so the active/inactive split says little about MPC; "
                  "the effective width of its executed end points measures its accuracy instead."]
    return lines


def _axis_note(document: dict) -> str:
    """Which hand axis is at its bound, against the task axis (y for a reach straight ahead)."""
    parts = []
    for mode, entry in document["fits"].items():
        axes = entry["n_bound_active_by_axis"]
        if entry["n_bound_active"]:
            parts.append(f"{mode}: {axes['x']} of the {entry['n_bound_active']} active bounds are on x, {axes['y']} on y")
    if not parts:
        return "No trial of the width experiment has an active accuracy bound."
    return ("Which axis binds: " + "; ".join(parts) + ". The width experiment's targets lie straight ahead, so the task "
            "axis is y: a bound on x limits the spread across the reach, and the effective width (along the task axis) "
            "then measures the unconstrained direction.")


def _bound_counts(document: dict) -> list[str]:
    """One line per mode: how many used trials have an active bound."""
    lines = []
    for mode, entry in document["fits"].items():
        by_bound = document["fits_by_bound"][mode]
        known = by_bound["active"]["n_trials"] + by_bound["inactive"]["n_trials"]
        unknown = entry["n_trials"] - known
        axes = entry["n_bound_active_by_axis"]
        along = ", ".join(f"{count} on {axis}" for axis, count in axes.items() if count)
        lines.append(
            f"- {mode}: the accuracy bound is active in {entry['n_bound_active']} of {entry['n_trials']} used trials"
            + (f" (the axis at its bound: {along})" if along else "")
            + (f"; {unknown} without a covariance to tell." if unknown else ".")
        )
    return lines


def _line_cells(entry: dict) -> str:
    """The table cells ``trials | a | b | R² | ID range`` of one fit entry of :meth:`FitReport.to_json`."""
    if "error" in entry:
        return f"{entry['n_trials']} | {entry['error']} | | | |"
    return (
        f"{entry['n_trials']} | {_f(entry['a'])} ± {_f(entry['a_stderr'])} | {_f(entry['b'])} ± {_f(entry['b_stderr'])} | "
        f"{r2_text(entry['r2'], entry['distinct_ids'])} | {_f(entry['id_range'][0], 2)} – {_f(entry['id_range'][1], 2)} |"
    )


def _subset_table(document: dict, effective: dict | None = None) -> list[str]:
    """Per mode: the Fitts fit of all used trials, of the active and of the inactive subsets (and the effective-ID fit)."""
    lines = ["| mode | trials fitted | used trials | a (s) | b (s/bit) | R² | ID range (bits) |",
             "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for mode, entry in document["fits"].items():
        lines.append(f"| {mode} | all, `MD = a + b ID` | {_line_cells(entry)}")
        for state in ("active", "inactive"):
            lines.append(f"| {mode} | bound {state} | {_line_cells(document['fits_by_bound'][mode][state])}")
        if effective and mode in effective["fits"]:
            lines.append(f"| {mode} | all, effective `MD = a + b ID_e` | {_line_cells(effective['fits'][mode])}")
    return lines


def _never_active(rows: list[dict], mode: str) -> str:
    """Which targets never activate the bound at any radius, as a threshold on y or on A when one separates them."""
    by_target: dict[tuple, list[dict]] = {}
    for row in rows:
        if row["mode"] == mode and row["used"] and bound_state(row) is not None:
            by_target.setdefault((row["target_x_m"], row["target_y_m"]), []).append(row)
    never = {target: group for target, group in by_target.items() if not any(row["bound_active"] for row in group)}
    sometimes = {target: group for target, group in by_target.items() if target not in never}
    if not by_target:
        return "no used trial with a known bound state."
    if not never:
        return f"each of the {len(by_target)} targets has an active bound at one radius at least."
    spread = max(max(row["duration_s"] for row in group) / min(row["duration_s"] for row in group) - 1 for group in never.values())
    durations = (f"; at each of these targets the durations of its radii differ by at most {spread:.1%}"
                 if any(len(group) > 1 for group in never.values()) else "")
    if not sometimes:
        return f"no target activates the bound at any radius ({len(never)} targets){durations}."
    for name, unit, key in (("y", "m", lambda target, group: target[1]), ("A", "m", lambda target, group: group[0]["distance_m"])):
        low, high = max(key(*item) for item in never.items()), min(key(*item) for item in sometimes.items())
        if low < high:
            return (
                f"every reach to a target at {name} <= {low:.2f} {unit} has an inactive bound at every radius ({len(never)} of "
                f"{len(by_target)} targets){durations}; each target at {name} >= {high:.2f} {unit} has an active bound at one "
                "radius at least."
            )
    listed = ", ".join(f"({x:g}, {y:g})" for x, y in sorted(never))
    return f"{len(never)} of {len(by_target)} targets have an inactive bound at every radius: {listed}{durations}."


def _two_part_table(experiments: list[tuple[str, dict]]) -> list[str]:
    lines = ["| experiment | mode | a (s) | b_A (s/bit) | b_W (s/bit) | R² | trials | b_A and b_W differ (> 2 SE) |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for label, document in experiments:
        for mode, fit in document["two_part"].items():
            if "error" in fit:
                lines.append(f"| {label} | {mode} | {fit['error']} | | | | | |")
                continue
            lines.append(
                f"| {label} | {mode} | {_f(fit['a'])} ± {_f(fit['a_stderr'])} | {_f(fit['b_A'])} ± {_f(fit['b_A_stderr'])} | "
                f"{_f(fit['b_W'])} ± {_f(fit['b_W_stderr'])} | {_f(fit['r2'])} | {fit['n']} | "
                f"{'**yes**: not Fitts' if fit['slopes_differ'] else 'no'} |"
            )
    return lines


def _width_convergence(records: list) -> list[str]:
    """Converged executions per mode, distance and radius, and which radii fail at which distance."""
    radii = sorted({record.radius for record in records})
    lines = ["Executions that converged (plan) or reached the target (MPC), per distance `A` and radius `r` (m):", "",
             "| mode | A (cm) | " + " | ".join(f"r = {radius:g}" for radius in radii) + " |",
             "| --- | ---: | " + " | ".join("---:" for _ in radii) + " |"]
    sentences = []
    for mode in ("plan", "mpc"):
        mode_records = [record for record in records if record.mode == mode]
        if not mode_records:
            continue
        by_distance: dict[float, dict[float, object]] = {}
        for record in mode_records:
            by_distance.setdefault(round(record.distance, 4), {})[record.radius] = record
        failures = []
        for distance, row in sorted(by_distance.items()):
            cells = [f"{len(row[radius].durations)}/{row[radius].repeats}" if radius in row else "" for radius in radii]
            lines.append(f"| {mode} | {distance * 100:.0f} | " + " | ".join(cells) + " |")
            failed = sorted(radius for radius, record in row.items() if record.failure is not None)
            if failed:
                smallest = failed == sorted(row)[: len(failed)]
                which = f"r <= {failed[-1]:g} m" if smallest else "r = " + ", ".join(f"{radius:g}" for radius in failed) + " m"
                failures.append(f"A = {distance * 100:.0f} cm for {which}")
        failed_records = [record for record in mode_records if record.failure is not None]
        reasons = sorted({record.failure for record in failed_records})
        sentences.append(
            f"{mode}: {len(mode_records) - len(failed_records)} of {len(mode_records)} tasks usable"
            + (f"; no usable execution at {', '.join(failures)} ({'; '.join(reasons)}), skipped by the fit" if failures else "")
            + "."
        )
    return [*lines, "", " ".join(sentences)]


def _describe_slopes(fit: dict) -> str:
    """b_W against zero and against b_A, from one two-part entry of :meth:`FitReport.to_json`."""
    near_zero = abs(fit["b_W"]) <= 2 * fit["b_W_stderr"]
    zero = "within two standard errors of zero" if near_zero else "more than two standard errors from zero"
    verdict = ("so Fitts' single slope does not hold (b_A and b_W differ)" if fit["slopes_differ"]
               else "consistent with Fitts' single slope")
    return (f"b_W = {_f(fit['b_W'])} ± {_f(fit['b_W_stderr'])} s/bit ({zero}) against "
            f"b_A = {_f(fit['b_A'])} ± {_f(fit['b_A_stderr'])} s/bit, {verdict}")


def _interpretation(paper: dict, width: dict | None) -> list[str]:
    """Per mode: b_W (and b_A) on the paper's grid and in the width experiment, and how they compare."""
    lines = []
    for mode in paper["fits"]:
        parts = []
        fits = {}
        for label, document in (("On the paper's grid", paper), ("In the width experiment", width or {"two_part": {}, "fits": {}})):
            fit, entry = document["two_part"].get(mode), document["fits"].get(mode)
            if not fit or "error" in fit or not entry:
                continue
            fits[label] = fit
            share = entry["n_bound_active"] / entry["n_trials"]
            parts.append(f"{label} {_describe_slopes(fit)}; the bound is active in {share:.0%} of its trials.")
        if len(fits) == 2:
            grid_fit, width_fit = fits.values()
            comparison = "larger" if abs(width_fit["b_W"]) > abs(grid_fit["b_W"]) else "not larger"
            parts.append(f"|b_W| is {comparison} in the width experiment than on the grid.")
            if abs(grid_fit["b_W"]) <= 2 * grid_fit["b_W_stderr"] and abs(width_fit["b_W"]) > 2 * width_fit["b_W_stderr"]:
                parts.append("The width effect is measurable in the width experiment but not on the paper's grid, whose "
                             "Fitts slope is thus carried mainly by the distance.")
        if parts:
            lines += [f"**{mode}.** " + " ".join(parts), ""]
    return lines[:-1]


def _noise(result: Reproduction) -> list[str]:
    noise = result.noise
    predicted, empirical, error = noise["predicted_endpoint_std"], noise["empirical_endpoint_std"], noise["relative_error"]
    within = all(abs(value) <= 0.05 for value in error)
    return [
        f"{noise['samples']} open-loop executions of the example plan (start drawn from P_0, one noise sample per interval "
        "held over it, the implicit trapezoid) against the propagated covariance:",
        "",
        "| axis | predicted end-point std (mm) | empirical (mm) | relative error |",
        "| --- | ---: | ---: | ---: |",
        f"| x | {predicted[0] * 1e3:.2f} | {empirical[0] * 1e3:.2f} | {_percent(error[0])} |",
        f"| y | {predicted[1] * 1e3:.2f} | {empirical[1] * 1e3:.2f} | {_percent(error[1])} |",
        "",
        f"Both within the 5 % bar: {_yes(within)}. The largest relative error of a state std along the whole plan is "
        f"{_percent(noise['max_state_std_relative_error'], signed=False)}. {noise['inside_target_fraction']:.1%} of the end points lie inside the "
        "target circle: the radius bounds each axis's std by r/2, a per-axis 95 % bound, which is not a 95 % circle "
        f"(for independent axes both at the bound the circle would hold {1 - math.exp(-2):.1%}).",
    ]


def _differences(result: Reproduction) -> list[str]:
    fitts, code_formula = result.reports["fitts"], result.reports["paper-code"]
    plan_rows = [row for row in fitts.rows if row["mode"] == "plan"] or fitts.rows
    durations = [row["duration_s"] for row in plan_rows if row["used"]]
    shoulder_ids = [index_of_difficulty("paper-code", math.hypot(*row_target), row["radius_m"])
                    for row in plan_rows for row_target in [(row["target_x_m"], row["target_y_m"])]]
    lines = []
    line_fitts, line_code = fitts.fits.get("plan"), code_formula.fits.get("plan")
    skipped_by_code = sum(not row["used"] for row in code_formula.rows if row["mode"] == "plan")
    formula_text = (
        "1. **The ID formula.** The paper writes `ID = log2(2A/W)`; its code computed `log2(D/(2r))`. With `W = 2r` "
        "and `D = A` the two differ by exactly one bit for every task, so over the same trials `b` would be the same and "
        "`a` would move by `b`."
    )
    if line_fitts and line_code:
        formula_text += (
            f" Under the code's formula {skipped_by_code} short reaches get ID <= 0 and are skipped, as the code skipped "
            f"negative IDs, so the fits differ in more than `a`: plan a = {_f(line_fitts.a)} s, b = {_f(line_fitts.b)} s/bit "
            f"with the paper's formula, a = {_f(line_code.a)} s, b = {_f(line_code.b)} s/bit with the code's."
        )
    formula_text += (
        f" The paper's ID range {PAPER_ID_RANGE[0]}–{PAPER_ID_RANGE[1]} bits matches neither with `A` measured from the "
        f"start hand position (the table's ranges); with `D` measured from the shoulder, the code's formula gives "
        f"{min(shoulder_ids):.2f}–{max(shoulder_ids):.2f} bits, close to the paper's: the paper's code plausibly measured the "
        "distance from the shoulder. docs/MODEL.md defines `A` from the start hand position."
    )
    lines.append(formula_text)
    probe = result.probe
    slower = [row for row in probe if row["code_like"]["duration"] > 1.5 * row["default"]["duration"]]
    same_from_code_guess = [row for row in probe
                            if abs(row["code_guess"]["duration"] - row["default"]["duration"]) < 1e-3 * row["default"]["duration"]]
    probe_text = "; ".join(
        f"({row['target'][0]:g}, {row['target'][1]:g}): T = {row['default']['duration']:.3f} s, cost {row['default']['objective']:.1f} "
        f"vs T = {row['code_like']['duration']:.3f} s, cost {row['code_like']['objective']:.1f} ({row['code_like']['status']})"
        for row in probe
    )
    lines.append(
        f"2. **Movement durations.** Our planned durations are {min(durations):.3f}–{max(durations):.3f} s; the paper's fit "
        f"(a = 0.25, b = 0.19 over {PAPER_ID_RANGE[0]}–{PAPER_ID_RANGE[1]} bits) implies "
        f"{0.25 + 0.19 * PAPER_ID_RANGE[0]:.2f}–{0.25 + 0.19 * PAPER_ID_RANGE[1]:.2f} s. From the first guess of the paper's code (the start "
        f"state held, T = 0.8 s) our formulation reaches the same optimum as from our default guess on "
        f"{len(same_from_code_guess)} of {len(probe)} probe tasks (T equal to 0.1 %). With the covariance variables scaled "
        f"ten times coarser as well, IPOPT reports a much slower optimum (T more than 1.5 times ours) on {len(slower)} of "
        f"{len(probe)} (default vs the paper's code's guess and coarse scaling: {probe_text})."
        + (" The plan NLP thus has more than one local optimum, and the paper's durations resemble the slower ones."
           if slower else "")
    )
    zero, code = result.linearization.get("zero"), result.linearization.get("paper-code")
    text = (
        "3. **The noise Jacobian point.** The paper's MATLAB code evaluated `df/dx` and `df/dw` at `w = diag(Sigma_w)` instead of `w = 0`. "
        "The muscle force is linear in the excitation `u (1 + w)`, so `df/dw = (df/du_bar) diag(u)` is unchanged, but the "
        "active-force terms of `df/dx` scale by `1 + w` (`w = sigma_m^2 / dt`, about 0.26 at dt = 5 ms)."
    )
    if zero and code:
        text += (
            f" Measured on the example task (`noise_linearization: paper-code`): the planned duration is {code['duration']:.3f} s "
            f"against {zero['duration']:.3f} s with w = 0 ({code['duration'] / zero['duration'] - 1:+.1%}), so this choice "
            "does not explain the durations of item 2; and against Monte Carlo of the noisy system the code's propagation "
            f"misses the end-point std by {_percent(code['relative_error'][0])} (x) and {_percent(code['relative_error'][1])} (y), "
            f"where w = 0 misses by {_percent(zero['relative_error'][0])} and {_percent(zero['relative_error'][1])}. We follow the "
            "paper's equations (w = 0)."
        )
    lines.append(text)
    initial, predicted = result.replan_covariance.get("initial"), result.replan_covariance.get("predicted")
    if initial and predicted and initial["duration"] and predicted["duration"]:
        lines.append(
            "4. **P_0 of the MPC replans.** The paper's code restarted every replan from the task's P_0, as our default does. With the "
            f"previous plan's predicted covariance instead, the example task's mean MPC duration is "
            f"{predicted['duration']['mean']:.3f} s against {initial['duration']['mean']:.3f} s "
            f"({predicted['reached']}/{predicted['repeats']} and {initial['reached']}/{initial['repeats']} reached)."
        )
    mpc_fit, plan_fit = fitts.fits.get("mpc"), fitts.fits.get("plan")
    if mpc_fit and plan_fit:
        mpc_mean, plan_mean = fitts.metrics["mpc"]["duration_s"]["mean"], fitts.metrics["plan"]["duration_s"]["mean"]
        comparison = "shorter" if mpc_mean < plan_mean else "longer"
        lines.append(
            f"5. **MPC against the plan.** The paper found MPC faster and less sensitive to ID (b 0.13 vs 0.19). Here MPC's "
            f"slope is {mpc_fit.b:.3f} against the plan's {plan_fit.b:.3f} s/bit and its mean duration {mpc_mean:.3f} s, "
            f"{comparison} than the plan's {plan_mean:.3f} s. MPC may stop before its plan ends: the stop test (the paper's code's) "
            "accepts any point inside the target that is slower than the velocity accuracy, and we check it after every "
            "executed interval, where the paper's code checked it once per replan and so rounded durations up to t_iter."
        )
    delay = fitts.metrics.get("plan", {}).get("t_delay")
    if delay is not None:
        by_target: dict[tuple, dict[float, float]] = {}
        for row in plan_rows:
            by_target.setdefault((row["target_x_m"], row["target_y_m"]), {})[row["radius_m"]] = row["duration_s"]
        pairs = [values for values in by_target.values() if len(values) > 1]
        unchanged = sum(abs(values[max(values)] - values[min(values)]) < 0.01 * values[min(values)] for values in pairs)
        later = "later" if delay > 0 else "earlier"
        lines.append(
            f"6. **t_delay.** Ours is {delay:+.3f} (plan): the normalized speed peak of the largest targets comes {later} "
            f"than that of the smallest, against 0.18 in the paper and ~0.08 in human data. On {unchanged} of {len(pairs)} "
            "targets the planned duration differs by less than 1 % between the smallest and the largest radius, so there the "
            "target size hardly shapes the plan."
        )
    return lines

