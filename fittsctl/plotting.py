"""The ``plot`` stage: the paper's figures from run folders (matplotlib, Agg; nothing is solved).

Each figure function takes data read from run folders and returns a :class:`matplotlib.figure.Figure`
(no pyplot state), so a script or test can inspect it; :func:`save_figure` writes it atomically.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Ellipse  # noqa: E402

from fittsctl.fitting import (  # noqa: E402
    HUMAN_B_RANGE_S_PER_BIT,
    ID_FORMULAS,
    MODES,
    FitOptions,
    FitReport,
    TrialRecord,
    fit_records,
    read_records,
)
from fittsctl.errors import InputError  # noqa: E402
from fittsctl.kinematics import STATE_NAMES, STATE_UNITS  # noqa: E402
from fittsctl.metrics import velocity_peak  # noqa: E402
from fittsctl.outputs import atomic_path  # noqa: E402
from fittsctl.storage import RunData, find_results, read_run  # noqa: E402

FORMATS = ("png", "pdf", "svg")
DPI_RANGE = (10, 1200)
"""Raster resolutions allowed: a 7 x 4.8 in figure at 1200 dpi is 8400 x 5760 pixels."""
SINGLE_RUN_KINDS = ("activations", "trajectory", "states", "check-noise")
KINDS = ("fitts", "velocity", *SINGLE_RUN_KINDS)
FIGURE_SIZE_IN = (7.0, 4.8)
MODE_COLOURS = {"plan": "tab:blue", "mpc": "tab:orange"}
# chi-square quantile with 2 degrees of freedom at 95 %: the 2-D 95 % ellipse is sqrt(5.991) std wide
CHI2_95_2DOF = 5.991464547107979
MAX_CHOSEN_TASKS = 6
STATE_LABELS = tuple(f"{name.replace('_', ' ')} ({unit})" for name, unit in zip(STATE_NAMES, STATE_UNITS))


def _figure(size=FIGURE_SIZE_IN) -> Figure:
    figure = Figure(figsize=size, layout="constrained")
    return figure


def save_figure(figure: Figure, path: Path, file_format: str, dpi: int) -> Path:
    """Write ``figure`` to ``path`` atomically (a temporary file in the same folder, then a rename)."""
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format=file_format, dpi=dpi)
    return path


def _caption(figure: Figure, text: str) -> None:
    figure.suptitle(displayable(text), fontsize=10)


def displayable(text: str) -> str:
    """``text`` with any byte of a non-UTF-8 file name (held as a lone surrogate) shown as ``\\xNN``."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


# --- Fitts -----------------------------------------------------------------------------------


def fit_label(mode: str, line) -> str:
    """The legend entry of a fitted line; the same numbers ``fittsctl fit`` reports."""
    return f"{mode}: MD = {line.a:.3f} + {line.b:.3f} ID  (R² = {line.r2:.3f}, n = {line.n_trials})"


def fitts_figure(report: FitReport, title: str) -> Figure:
    """Movement duration against index of difficulty, one colour per mode, with the fitted lines and the
    human experimental band of slopes drawn through the data's centroid."""
    used = [row for row in report.rows if row["used"]]
    if not any(line is not None for line in report.fits.values()):
        raise InputError("kind 'fitts' needs at least two usable trials with different IDs in one mode")
    figure = _figure()
    axes = figure.add_subplot()
    ids = np.array([row["id"] for row in used])
    span = np.linspace(ids.min() - 0.1, ids.max() + 0.1, 50)
    centre_id, centre_md = ids.mean(), np.mean([row["duration"] for row in used])
    low, high = HUMAN_B_RANGE_S_PER_BIT
    axes.fill_between(
        span, centre_md + low * (span - centre_id), centre_md + high * (span - centre_id), color="0.85",
        label=f"human slopes {low}–{high} s/bit (through the data's centre)",
    )
    for mode in MODES:
        rows = [row for row in used if row["mode"] == mode]
        if not rows:
            continue
        colour = MODE_COLOURS[mode]
        x = np.array([row["id"] for row in rows])
        y = np.array([row["duration"] for row in rows])
        spread = np.array([row["duration_std"] for row in rows])
        if mode == "mpc" and np.any(spread > 0):
            axes.errorbar(x, y, yerr=spread, fmt="o", ms=3.5, color=colour, alpha=0.7, elinewidth=0.8, label=f"{mode} trials (mean ± std of repeats)")
        else:
            axes.plot(x, y, "o", ms=3.5, color=colour, alpha=0.7, label=f"{mode} trials")
        line = report.fits.get(mode)
        if line is not None:
            axes.plot(span, line.a + line.b * span, "-", color=colour, lw=2, label=fit_label(mode, line))
    durations = np.array([row["duration"] for row in used])
    axes.set_ylim(max(0.0, durations.min() - 0.25 * np.ptp(durations) - 0.02), durations.max() + 0.5 * np.ptp(durations) + 0.02)
    axes.set_xlim(span[0], span[-1])
    axes.set_xlabel(f"index of difficulty ID = {ID_FORMULAS[report.options.id_formula]} (bits)")
    axes.set_ylabel("movement duration MD (s)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8, loc="upper left")
    _caption(figure, title)
    return figure


# --- velocity profiles -----------------------------------------------------------------------


@dataclass(frozen=True)
class VelocityCurve:
    label: str
    mode: str
    time: np.ndarray
    hand_velocity: np.ndarray


def select_extremes(records: list[TrialRecord], report: FitReport) -> list[tuple[str, TrialRecord]]:
    """Per mode, the fastest and the slowest used trial by peak hand speed (the paper's Figs. 4-5)."""
    chosen = []
    for mode in MODES:
        used = [record for record, row in zip(records, report.rows) if row["mode"] == mode and row["used"]]
        if not used:
            continue
        ordered = sorted(used, key=lambda record: float(np.mean(record.peak_speeds)))
        chosen.append(("fast", ordered[-1]))
        if len(ordered) > 1:
            chosen.append(("slow", ordered[0]))
    return chosen


def velocity_figure(curves: list[VelocityCurve], title: str) -> Figure:
    """Normalized hand speed against normalized time, one panel per mode, peaks marked."""
    modes = [mode for mode in MODES if any(curve.mode == mode for curve in curves)]
    figure = _figure((5.2 * len(modes) + 0.8, 5.0))
    axes_by_mode = dict(zip(modes, figure.subplots(1, len(modes), squeeze=False)[0]))
    for index, curve in enumerate(curves):
        axes = axes_by_mode[curve.mode]
        peak_speed, peak_time = velocity_peak(curve.time, curve.hand_velocity)
        duration = curve.time[-1] - curve.time[0]
        colour = f"C{index % 10}"
        axes.plot((curve.time - curve.time[0]) / duration, np.linalg.norm(curve.hand_velocity, axis=1) / peak_speed,
                  color=colour, label=displayable(f"{curve.label}: MD {duration:.3f} s, V_max {peak_speed:.2f} m/s at t/MD = {peak_time:.2f}"))
        axes.axvline(peak_time, color=colour, ls=":", lw=1)
        axes.plot(peak_time, 1.0, "v", color=colour)
    for mode, axes in axes_by_mode.items():
        axes.set_title("offline plan" if mode == "plan" else "online MPC (executed)", fontsize=10)
        axes.set_xlabel("normalized time t / MD")
        axes.set_ylabel("normalized hand speed |v| / V_max")
        axes.set_xlim(0, 1)
        axes.set_ylim(0, 1.08)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    _caption(figure, title)
    return figure


# --- single runs -----------------------------------------------------------------------------


def _plans(run: RunData):
    return run.plans if run.mode == "mpc" else []


def activations_figure(run: RunData, title: str) -> Figure:
    """The six muscle activations against time; for MPC the executed activations and every plan."""
    figure = _figure((9.0, 5.2))
    grid = figure.subplots(2, 3, sharex=True, sharey=True)
    executed = run.trajectory
    for muscle, axes in enumerate(grid.ravel()):
        for number, plan in enumerate(_plans(run)):
            axes.plot(plan.time, plan.activation[:, muscle], "--", lw=0.9, color=f"C{number % 10}", alpha=0.8,
                      label=f"plan {number} (from {plan.attrs.get('start_time', 0):.2f} s)")
        axes.plot(executed.time, executed.activation[:, muscle], "-", lw=1.8, color="black",
                  label="executed" if run.mode == "mpc" else "planned")
        axes.set_title(run.muscle_names[muscle].replace("_", " "), fontsize=9)
        axes.grid(alpha=0.3)
    highest = max(float(np.max(trajectory.activation)) for trajectory in [executed, *_plans(run)])
    grid[0, 0].set_ylim(0, 1.05 * highest)
    for axes in grid[-1]:
        axes.set_xlabel("time (s)")
    for axes in grid[:, 0]:
        axes.set_ylabel("activation u")
    grid[0, 0].legend(fontsize=6, loc="upper right")
    _caption(figure, title)
    return figure


def _plane(figure: Figure, axes, title: str, what: str) -> Figure:
    """Equal-aspect axes of the hand plane, labelled, with legend and caption."""
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel(f"{what} x (m)")
    axes.set_ylabel(f"{what} y (m)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="best")
    _caption(figure, title)
    return figure


def _ellipse(centre, covariance, **style) -> Ellipse:
    values, vectors = np.linalg.eigh(covariance)
    values = np.clip(values, 0, None)
    angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    width, height = 2 * np.sqrt(CHI2_95_2DOF * values[1]), 2 * np.sqrt(CHI2_95_2DOF * values[0])
    return Ellipse(centre, width, height, angle=angle, fill=False, **style)


def trajectory_figure(run: RunData, title: str, ellipses: int = 8) -> Figure:
    """The hand path in the plane with the start, the target circle and 95 % position ellipses of the
    propagated covariance along the path; for MPC the executed path and every plan."""
    figure = _figure((6.4, 6.0))
    axes = figure.add_subplot()
    target, radius = np.asarray(run.task["target"]), float(run.task["radius"])
    axes.add_patch(Circle(target, radius, color="tab:green", alpha=0.25, label=f"target, radius {radius:g} m"))
    sources = _plans(run) if run.mode == "mpc" else [run.trajectory]
    for number, plan in enumerate(sources):
        colour = f"C{number % 10}"
        style = "--" if run.mode == "mpc" else "-"
        label = f"plan {number}" if run.mode == "mpc" else "planned mean path"
        axes.plot(plan.hand_position[:, 0], plan.hand_position[:, 1], style, color=colour, lw=1.2, label=label)
        if plan.hand_position_covariance is not None:
            points = np.unique(np.linspace(0, len(plan.time) - 1, ellipses).round().astype(int))
            for k, point in enumerate(points):
                axes.add_patch(_ellipse(plan.hand_position[point], plan.hand_position_covariance[point], color=colour,
                                        lw=0.8, label="95 % ellipse of the hand position" if number == 0 and k == 0 else None))
    if run.mode == "mpc":
        executed = run.trajectory.hand_position
        axes.plot(executed[:, 0], executed[:, 1], "-", color="black", lw=1.8, label="executed path")
        axes.plot(executed[-1, 0], executed[-1, 1], "x", color="black", ms=8, label="stop")
    start = run.trajectory.hand_position[0]
    axes.plot(start[0], start[1], "o", color="black", label="start")
    return _plane(figure, axes, title, "hand")


def states_figure(run: RunData, title: str) -> Figure:
    """Joint angles and velocities against time; for MPC executed (solid) and planned (dashed)."""
    figure = _figure((8.0, 5.6))
    grid = figure.subplots(2, 2, sharex=True)
    for column, axes in enumerate(grid.T.ravel()):
        for number, plan in enumerate(_plans(run)):
            axes.plot(plan.time, plan.state[:, column], "--", lw=0.9, color=f"C{number % 10}", label=f"plan {number}")
        axes.plot(run.trajectory.time, run.trajectory.state[:, column], "-", color="black", lw=1.6,
                  label="executed" if run.mode == "mpc" else "planned")
        axes.set_ylabel(STATE_LABELS[column])
        axes.grid(alpha=0.3)
    for axes in grid[-1]:
        axes.set_xlabel("time (s)")
    grid[0, 0].legend(fontsize=7)
    _caption(figure, title)
    return figure


def check_noise_figure(run: RunData, title: str) -> Figure:
    """The Monte Carlo end points of ``fittsctl check-noise`` with the predicted (propagated) and the
    empirical 95 % ellipses of the final hand position, and the target circle."""
    if run.check_noise is None:
        raise InputError(f"{run.path}: no /check_noise results; run 'fittsctl check-noise {run.path.parent}' first")
    check = run.check_noise
    figure = _figure((6.4, 6.0))
    axes = figure.add_subplot()
    target, radius = np.asarray(run.task["target"]), float(run.task["radius"])
    end_points = check["end_points"]
    axes.add_patch(Circle(target, radius, color="tab:green", alpha=0.2, label=f"target, radius {radius:g} m"))
    axes.plot(end_points[:, 0], end_points[:, 1], ".", ms=2, color="0.35", alpha=0.5,
              label=f"{len(end_points)} executions ({check['inside_target_fraction']:.1%} inside the circle)")
    predicted = run.trajectory.hand_position_covariance[-1]
    axes.add_patch(_ellipse(run.trajectory.hand_position[-1], predicted, color="tab:blue", lw=2,
                            label="predicted 95 % ellipse (propagation)"))
    axes.add_patch(_ellipse(check["hand_mean"][-1], check["hand_covariance"][-1], color="tab:red", lw=2, ls="--",
                            label="empirical 95 % ellipse (Monte Carlo)"))
    error = check["relative_error"]
    axes.plot([], [], " ", label=f"end-point std error x {error[0]:+.1%}, y {error[1]:+.1%}")
    return _plane(figure, axes, title, "final hand")


SINGLE_RUN_FIGURES = {
    "activations": activations_figure,
    "trajectory": trajectory_figure,
    "states": states_figure,
    "check-noise": check_noise_figure,
}


def _run_title(kind: str, run: RunData, note: str = "") -> str:
    return f"{kind}: {run.task.get('name', run.path.parent.name)} ({run.mode}, {run.attrs.get('status', '')}) {note}— {run.path.parent}"


def plot_runs(
    paths: list[Path], kinds: list[str], out_dir: Path, file_format: str = "png", dpi: int = 150,
    fit_options: FitOptions = FitOptions(),
) -> list[Path]:
    """Render ``kinds`` (or ``["all"]``) from the runs under ``paths`` into ``out_dir/KIND.FORMAT``;
    the fitts figure fits with ``fit_options``, as ``fittsctl fit`` with the same options would.

    ``all`` is every kind that applies: for one task velocity, activations, trajectory and states; for
    several tasks fitts and velocity. Raises :class:`InputError` for a kind that does not apply.
    """
    records = read_records(paths)
    if not records:
        raise InputError(f"no runs found under {', '.join(map(str, paths))}")
    single = len(records) == 1
    if "all" in kinds:
        kinds = ["velocity", "activations", "trajectory", "states"] if single else ["fitts", "velocity"]
        if single and _has_noise_check(records[0], paths):
            kinds.append("check-noise")
    for kind in kinds:
        if kind == "fitts" and single:
            raise InputError("kind 'fitts' needs several tasks (found one); give a sweep folder or several run folders")
        if kind in SINGLE_RUN_KINDS and not single:
            raise InputError(f"kind '{kind}' draws one run; give one run folder (found {len(records)} tasks)")
    report = fit_records(records, fit_options)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for kind in dict.fromkeys(kinds):
        if kind == "fitts":
            counts = ", ".join(f"{sum(r.mode == m for r in records)} {m}" for m in MODES if any(r.mode == m for r in records))
            title = f"Fitts' law over {counts} tasks — {_where(paths)}"
            figure = fitts_figure(report, title)
        elif kind == "velocity":
            figure = velocity_figure(*_velocity_curves(records, report, paths))
        else:
            record = records[0]
            result = _first_result(record, paths)
            run = read_run(result, with_plans=True)
            note = f"[{result.parent.name} of {record.repeats} repeats] " if record.repeats > 1 else ""
            figure = SINGLE_RUN_FIGURES[kind](run, _run_title(kind, run, note))
        written.append(save_figure(figure, out_dir / f"{kind}.{file_format}", file_format, dpi))
    return written


def _where(paths: list[Path]) -> str:
    """The paths for a title: one as it is, several as their count."""
    return str(paths[0]) if len(paths) == 1 else f"{len(paths)} run folders"


def _first_result(record: TrialRecord, paths: list[Path]) -> Path:
    """The run a one-run figure draws: the task's first reached (converged) run, else the first found."""
    return Path(record.results[0]) if record.results else find_results(paths)[0]


def _has_noise_check(record: TrialRecord, paths: list[Path]) -> bool:
    return read_run(_first_result(record, paths)).check_noise is not None


def _velocity_curves(records: list[TrialRecord], report: FitReport, paths: list[Path]) -> tuple[list[VelocityCurve], str]:
    """One task: each of its runs (MPC repeats). Up to :data:`MAX_CHOSEN_TASKS` tasks (a chosen set of run
    folders): each task's first used run. More (a sweep): the fastest and slowest task per mode."""
    where = _where(paths)
    if len(records) == 1:
        chosen = [(Path(result).parent.name, records[0], result) for result in records[0].results]
        title = f"velocity profiles: {Path(records[0].path).name}"
    elif len(records) <= MAX_CHOSEN_TASKS:
        chosen = [(Path(record.path).name, record, record.results[0]) for record in records if record.results]
        title = f"velocity profiles of {len(records)} tasks — {where}"
    else:
        chosen = [(f"{speed} {Path(record.path).name}", record, record.results[0])
                  for speed, record in select_extremes(records, report)]
        title = f"velocity profiles of the fastest and slowest trials (peak hand speed) — {where}"
    if not chosen:
        raise InputError("kind 'velocity' needs at least one converged (or reached) run")
    curves = []
    for label, record, result in chosen:
        run = read_run(Path(result))
        if record.repeats > 1 and len(records) > 1:
            label += f" ({Path(result).parent.name})"
        curves.append(VelocityCurve(label, record.mode, run.trajectory.time, run.trajectory.hand_velocity))
    return curves, title
