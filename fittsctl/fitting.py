"""The ``fit`` stage: Fitts' law and the paper's kinematic metrics over run folders (no solving).

``MD = a + b ID`` by least squares, per mode, with ``ID`` from a named formula (MODEL.md):
``fitts`` = log2(2A / W), ``shannon`` = log2(A / W + 1), ``seed`` = log2(A / (2 r)), where ``A`` is the
distance from the start hand position to the target centre and ``W = 2 r``. MPC repeats of one task
are averaged first. Trials are skipped, with the reason recorded, when the solver failed, the target
was not reached, ``ID <= min_id`` or the duration exceeds ``max_duration``.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fittsctl.errors import RunFormatError
from fittsctl.metrics import ID_FORMULAS, index_of_difficulty, summary_statistics, velocity_peak
from fittsctl.storage import find_results, read_run, run_folder_of, sweep_folder_of

PAPER_FITS = {"plan": {"a": 0.25, "b": 0.19, "r2": 0.81}, "mpc": {"a": 0.30, "b": 0.13, "r2": 0.72}}
PAPER_T_DELAY = {"plan": 0.18, "mpc": 0.17}
HUMAN_A_RANGE_S = (0.0047, 0.5239)
HUMAN_B_RANGE_S_PER_BIT = (0.0393, 0.1987)
HUMAN_T_DELAY = 0.08
MODES = ("plan", "mpc")


class NotEnoughTrials(ValueError):
    """Fewer than two usable trials for a mode (exit code 3): there is no line to fit."""


@dataclass
class TrialRecord:
    """One task of one mode, read from its run folder(s); MPC repeats already combined."""

    path: str
    """The run folder: relative to ``sweep`` inside a sweep (as in its ``index.csv``), else as found."""
    mode: str
    start: tuple[float, float]
    """Start hand position (m)."""
    target: tuple[float, float]
    radius: float
    durations: list[float]
    """Movement durations (s): one for a plan, one per reached repeat for MPC."""
    peak_speeds: list[float]
    """Peak hand speed (m/s) per duration."""
    peak_times: list[float]
    """Time of the peak speed normalized by the duration, per duration."""
    repeats: int = 1
    failure: str | None = None
    """Why the task has no usable duration (solver failure, not reached), else None."""
    results: list[str] = field(default_factory=list)
    """The ``result.h5`` files behind ``durations``, in the same order."""
    trial_id: str = ""
    """The sweep's trial id (the task name of a single run)."""
    sweep: str = ""
    """The sweep folder holding the run, as found; empty for a run outside a sweep."""

    @property
    def distance(self) -> float:
        return math.dist(self.start, self.target)

    @property
    def duration(self) -> float:
        return float(np.mean(self.durations)) if self.durations else math.nan


@dataclass
class LineFit:
    a: float
    b: float
    r2: float
    a_stderr: float | None
    b_stderr: float | None
    n_trials: int

    def to_json(self) -> dict:
        return asdict(self)


def fit_line(ids: np.ndarray, durations: np.ndarray) -> LineFit:
    """Least squares ``durations = a + b ids`` with R^2 and the standard errors of a and b
    (None with two points, which a line fits exactly)."""
    ids, durations = np.asarray(ids, float), np.asarray(durations, float)
    n = len(ids)
    if n < 2 or np.ptp(ids) == 0:
        raise NotEnoughTrials(f"{n} usable trial(s) with {len(set(ids.tolist()))} distinct ID(s): no line to fit")
    design = np.column_stack([np.ones(n), ids])
    coefficients, *_ = np.linalg.lstsq(design, durations, rcond=None)
    residuals = durations - design @ coefficients
    total = float(np.sum((durations - durations.mean()) ** 2))
    r2 = 1.0 - float(residuals @ residuals) / total if total > 0 else 1.0
    a_stderr = b_stderr = None
    if n > 2:
        covariance = float(residuals @ residuals) / (n - 2) * np.linalg.inv(design.T @ design)
        a_stderr, b_stderr = float(np.sqrt(covariance[0, 0])), float(np.sqrt(covariance[1, 1]))
    return LineFit(float(coefficients[0]), float(coefficients[1]), r2, a_stderr, b_stderr, n)


def peak_delay(records: list[TrialRecord]) -> tuple[float | None, int]:
    """The paper's t_delay: per (start, target), the normalized peak time of the largest radius minus that
    of the smallest, averaged over the targets that have two or more radii. Returns (delay, targets)."""
    by_target: dict[tuple, list[TrialRecord]] = defaultdict(list)
    for record in records:
        by_target[(record.start, record.target)].append(record)
    delays = []
    for group in by_target.values():
        radii = sorted(group, key=lambda record: record.radius)
        if len(radii) >= 2 and radii[0].radius < radii[-1].radius:
            delays.append(np.mean(radii[-1].peak_times) - np.mean(radii[0].peak_times))
    return (float(np.mean(delays)) if delays else None), len(delays)


@dataclass
class FitOptions:
    id_formula: str = "fitts"
    """One of :data:`ID_FORMULAS`."""
    min_id: float = 0.0
    """Trials with ID <= min_id are skipped (a distance under the target width is no difficulty)."""
    max_duration: float | None = None
    """Trials with a duration above this (s) are skipped; None keeps all (the seed used 1 s)."""
    modes: tuple[str, ...] = MODES


@dataclass
class FitReport:
    """Everything ``fittsctl fit`` prints and stores."""

    options: FitOptions
    fits: dict[str, LineFit | None] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, dict] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)

    @property
    def skipped(self) -> list[dict]:
        return [
            {"trial_id": row["trial_id"], "sweep": row["sweep"], "path": row["path"], "mode": row["mode"], "reason": row["skip_reason"]}
            for row in self.rows if not row["used"]
        ]

    def to_json(self) -> dict:
        fits = {}
        for mode, line in self.fits.items():
            used = [row for row in self.rows if row["mode"] == mode and row["used"]]
            entry: dict = {"n_skipped": sum(1 for row in self.rows if row["mode"] == mode and not row["used"])}
            if line is None:
                entry.update(error=self.errors[mode], n_trials=len(used))
            else:
                entry.update(line.to_json())
                entry["id_range"] = [min(row["id_bits"] for row in used), max(row["id_bits"] for row in used)]
                entry["paper"] = PAPER_FITS[mode]
                entry["in_human_range"] = {
                    "a": HUMAN_A_RANGE_S[0] <= line.a <= HUMAN_A_RANGE_S[1],
                    "b": HUMAN_B_RANGE_S_PER_BIT[0] <= line.b <= HUMAN_B_RANGE_S_PER_BIT[1],
                }
            fits[mode] = entry
        return {
            "id_formula": self.options.id_formula,
            "id_expression": ID_FORMULAS[self.options.id_formula] + ", A = |target - start hand|, W = 2 radius",
            "options": {"min_id": self.options.min_id, "max_duration": self.options.max_duration},
            "fits": fits,
            "metrics": self.metrics,
            "reference": {
                "paper": PAPER_FITS,
                "paper_t_delay": PAPER_T_DELAY,
                "human_a_range_s": list(HUMAN_A_RANGE_S),
                "human_b_range_s_per_bit": list(HUMAN_B_RANGE_S_PER_BIT),
                "human_t_delay": HUMAN_T_DELAY,
            },
            "skipped": self.skipped,
        }


def fit_runs(paths: list[Path], options: FitOptions | None = None, allow_duplicates: bool = False) -> FitReport:
    """``fittsctl fit`` over ``paths`` (sweep folders, run folders, result files): read, then fit."""
    options = options or FitOptions()
    return fit_records(read_records([Path(path) for path in paths], options.modes, allow_duplicates), options)


def fit_records(records: list[TrialRecord], options: FitOptions) -> FitReport:
    """Fits and metrics of every mode in ``options.modes`` present in ``records``."""
    report = FitReport(options)
    for record in records:
        identifier = index_of_difficulty(options.id_formula, record.distance, record.radius)
        reason = record.failure
        if reason is None and not identifier > options.min_id:
            reason = f"ID {identifier:.3g} <= {options.min_id:g}"
        if reason is None and options.max_duration is not None and record.duration > options.max_duration:
            reason = f"duration {record.duration:.3g} s > {options.max_duration:g} s"
        report.rows.append(
            {
                "trial_id": record.trial_id, "mode": record.mode, "sweep": record.sweep, "path": record.path,
                "start_x_m": record.start[0], "start_y_m": record.start[1],
                "target_x_m": record.target[0], "target_y_m": record.target[1], "radius_m": record.radius,
                "distance_m": record.distance, "width_m": 2 * record.radius, "id_bits": identifier,
                "duration_s": record.duration,
                "duration_std_s": float(np.std(record.durations, ddof=1)) if len(record.durations) > 1 else 0.0,
                "repeats": record.repeats, "repeats_used": len(record.durations),
                "peak_speed_m_s": float(np.mean(record.peak_speeds)) if record.peak_speeds else math.nan,
                "peak_time_normalized": float(np.mean(record.peak_times)) if record.peak_times else math.nan,
                "used": reason is None, "skip_reason": reason or "",
            }
        )
    for mode in options.modes:
        mode_rows = [row for row in report.rows if row["mode"] == mode]
        if not mode_rows:
            continue
        used = [row for row in mode_rows if row["used"]]
        try:
            report.fits[mode] = fit_line(np.array([row["id_bits"] for row in used]), np.array([row["duration_s"] for row in used]))
        except NotEnoughTrials as error:
            report.fits[mode], report.errors[mode] = None, str(error)
        used_records = [record for record, row in zip(records, report.rows) if row["mode"] == mode and row["used"]]
        delay, targets = peak_delay(used_records)
        spreads = [row["duration_std_s"] for row in used if row["repeats_used"] > 1]
        report.metrics[mode] = {
            "duration_s": summary_statistics([row["duration_s"] for row in used]),
            "peak_speed_m_s": summary_statistics([row["peak_speed_m_s"] for row in used]),
            "peak_time_normalized": summary_statistics([row["peak_time_normalized"] for row in used]),
            "t_delay": delay,
            "t_delay_targets": targets,
            "repeat_duration_std_mean_s": float(np.mean(spreads)) if spreads else None,
        }
    return report


# --- reading run folders ---------------------------------------------------------------------


@dataclass
class _Run:
    path: Path
    mode: str
    name: str
    success: bool
    status: str
    group: str
    start: tuple[float, float]
    target: tuple[float, float]
    radius: float
    duration: float
    peak_speed: float
    peak_time: float


def _read_run(path: Path) -> _Run:
    run = read_run(path)
    peak_speed, peak_time = velocity_peak(run.trajectory.time, run.trajectory.hand_velocity)
    try:
        success = bool(run.attrs["reached"]) if run.mode == "mpc" else bool(run.attrs["success"])
        status, duration = str(run.attrs["status"]), float(run.attrs["duration"])
    except KeyError as error:
        raise RunFormatError(f"{path}: incomplete fittsctl result (no attribute {error})") from None
    except (ValueError, TypeError) as error:
        raise RunFormatError(f"{path}: not a valid fittsctl result ({type(error).__name__}: {error})") from None
    return _Run(
        path=path, mode=run.mode, name=run.config.name, success=success, status=status,
        group=_task_identity(run.config.model_dump(mode="json"), run.mode, path),
        start=tuple(float(v) for v in run.trajectory.hand_position[0]),
        target=tuple(float(v) for v in run.config.target), radius=run.config.radius,
        duration=duration, peak_speed=peak_speed, peak_time=peak_time,
    )


def _task_identity(config: dict, mode: str, path: Path) -> str:
    """Runs with the same identity are repeats of one task: the resolved config without the repeat indexing."""
    if mode != "mpc":
        return str(path)
    mpc = dict(config.get("mpc", {}))
    mpc.pop("first_repeat", None)
    mpc.pop("repeats", None)
    return json.dumps({**config, "mpc": mpc}, sort_keys=True)


def read_records(paths: list[Path], modes: tuple[str, ...] = MODES, allow_duplicates: bool = False) -> list[TrialRecord]:
    """The trials under ``paths``: one record per plan run, one per MPC task (its repeats combined). The same run
    found twice is refused (:class:`fittsctl.storage.DuplicateRunsError`) unless ``allow_duplicates``."""
    groups: dict[str, list[_Run]] = defaultdict(list)
    for result in find_results(paths, allow_duplicates):
        run = _read_run(result)
        if run.mode in modes:
            groups[run.group].append(run)
    records = []
    for runs in groups.values():
        first = runs[0]
        reached = [run for run in runs if run.success]
        failure = None
        if not reached:
            failure = "solver failure: " + first.status if first.mode == "plan" else f"not reached: {first.status}"
        folder = run_folder_of(first.path, first.mode)
        sweep = sweep_folder_of(folder)
        records.append(
            TrialRecord(
                path=str(folder.relative_to(sweep) if sweep else folder), sweep=str(sweep or ""),
                trial_id=first.name, mode=first.mode, start=first.start, target=first.target, radius=first.radius,
                durations=[run.duration for run in reached], peak_speeds=[run.peak_speed for run in reached],
                peak_times=[run.peak_time for run in reached], repeats=len(runs), failure=failure,
                results=[str(run.path) for run in reached],
            )
        )
    return sorted(records, key=lambda record: (record.mode, record.sweep, record.path))
