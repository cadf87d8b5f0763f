"""The ``fit`` stage: Fitts' law and the paper's kinematic metrics over run folders (no solving).

``MD = a + b ID`` by least squares, per mode (``plan``; ``plan-feedback``, a plan of formulation
``feedback``; ``mpc``; ``mpc-ekf``, MPC with ``mpc.estimator: ekf``: the paper's reference numbers exist for
``plan`` and ``mpc`` only), with ``ID``
from a named formula (docs/MODEL.md): ``fitts`` = log2(2A / W), ``shannon`` = log2(A / W + 1), ``paper-code`` = log2(A / (2 r)), where ``A`` is the
distance from the start hand position to the target centre and ``W = 2 r``. MPC repeats of one task
are averaged first: the repeats that reached by the stop test, or with ``FitOptions.mpc_success = "true"`` those
whose true end point is inside the target as well (:data:`MPC_SUCCESS`). Trials are skipped, with the reason
recorded, when the solver failed, the target was not reached, ``ID <= min_id`` or the duration exceeds ``max_duration``.

Beyond the paper (docs/MODEL.md, "Fitts' law and its analysis"), per trial: the end-point bound usage
(whether the accuracy bound is active, and fits of the active and the inactive trials apart), the
effective width and throughput (ISO 9241-411; ``id_formula = "effective"`` fits ``MD = a + b ID_e``),
and per mode Welford's two-part model ``MD = a + b_A log2(A) - b_W log2(W)``.

Planning variability (docs/MODEL.md, "Planning variability"; a plan with ``planning.starts > 1`` keeps every start
under ``/starts``): ``FitOptions.planning`` says which duration is a plan's MD (:data:`PLANNING_DURATIONS`),
and per mode the fraction of starts at the best optimum, the number of distinct optima and the MD spread
over the converged starts are related to ID and to the radius at fixed distance (Al Borno et al. 2020:
smaller targets, larger spread and fewer good solutions).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from fittsctl.config import renamed_choice
from fittsctl.errors import ConfigError, RunFormatError
from fittsctl.kinematics import HAND_AXES
from fittsctl.metrics import (
    ID_FORMULAS,
    effective_index,
    index_of_difficulty,
    spread_of_covariance,
    spread_of_samples,
    summary_statistics,
    velocity_peak,
)
from fittsctl.models.arm import ArmModel
from fittsctl.ocp.multi_start import start_statistics
from fittsctl.runs.storage import RunData, Starts, find_results, read_run, run_folder_of, sweep_folder_of

PAPER_FITS = {"plan": {"a": 0.25, "b": 0.19, "r2": 0.81}, "mpc": {"a": 0.30, "b": 0.13, "r2": 0.72}}
PAPER_T_DELAY = {"plan": 0.18, "mpc": 0.17}
"""The paper's numbers exist for its two modes only: a feedback plan (``plan-feedback``) and MPC with an EKF
(``mpc-ekf``) have no reference."""
HUMAN_A_RANGE_S = (0.0047, 0.5239)
HUMAN_B_RANGE_S_PER_BIT = (0.0393, 0.1987)
HUMAN_T_DELAY = 0.08
PLAN_FEEDBACK = "plan-feedback"
MPC_EKF = "mpc-ekf"
MODES = ("plan", PLAN_FEEDBACK, "mpc", MPC_EKF)
"""The modes of the fit: ``plan`` (the paper's open-loop plan), ``plan-feedback`` (a plan of formulation
``feedback``; its run folder says mode plan), ``mpc`` (the paper's MPC on the true state) and ``mpc-ekf``
(MPC with ``mpc.estimator: ekf``; its run folder says mode mpc)."""
MPC_MODES = ("mpc", MPC_EKF)
"""The modes whose tasks are MPC runs (repeats averaged, end points scored against the target)."""
MPC_SUCCESS = {
    "stop": "the repeats that reached by the stop test (on the estimate with mpc.estimator ekf)",
    "true": "the repeats that reached and whose true end point is inside the target (root attribute true_end_inside)",
}
"""Which MPC repeats ``fit`` uses (``--mpc-success``); a repeat of an older version without ``true_end_inside``
counts as inside when it reached."""
TRULY_OUTSIDE = "reached by the estimate but the true end point is outside the target"
"""Why an MPC task has no usable repeat with ``mpc_success = "true"`` when some reached."""
EFFECTIVE = "effective"
FIT_ID_FORMULAS = {**ID_FORMULAS, EFFECTIVE: "log2(A_e/W_e + 1), W_e = 4.133 SD of the end points on the task axis"}
"""The ID formulas ``fit`` can use: the nominal ones of :data:`ID_FORMULAS` and the effective ID (ISO 9241-411)."""
ACTIVE_USAGE = 0.99
"""A trial's accuracy bound is active when its largest end-point position bound usage is at least this:
a converged plan on an active bound sits at 1 up to IPOPT's tolerance, an inactive one well below."""
MIN_EFFECTIVE_REPEATS = 10
"""Fewer MPC repeats than this give an uncertain SD of the end points: the report warns."""
TWO_PART_MIN_TRIALS = 4
PLANNING_DURATIONS = {
    "selected": "the duration of the plan at the root of result.h5 (the start planning.select chose)",
    "mean": "the mean duration over the converged starts of /starts (the planning-variability prediction)",
    "best": "the duration of the converged start of least cost in /starts",
}
"""The plan durations ``fit`` can use as MD (``--planning``); the same for a plan without ``/starts``."""
PLANNING_METRICS = {
    "starts_at_best_fraction": "fraction of all starts that reached the least-cost optimum (optimum 0)",
    "optima": "number of distinct optima the converged starts reached",
    "duration_std_over_starts_s": "std (ddof 1) of the duration over the converged starts, s; NaN under 2",
    "duration_mean_over_starts_s": "mean duration over the converged starts, s",
}
"""The per-trial planning-variability statistics of a plan with ``/starts`` (CSV columns and JSON keys)."""
RADIUS_GROUP_DIGITS = 6
"""Distances (m) equal to this many decimals (1 um) are one distance of the radius comparison."""


def fit_mode(run_mode: str, formulation: str, estimator: str = "true-state") -> str:
    """The mode of a run in the fit and the datasets: ``plan-feedback`` for a plan of formulation ``feedback``,
    ``mpc-ekf`` for an MPC run with ``mpc.estimator: ekf``, else the run's own mode (``plan`` or ``mpc``)."""
    if run_mode == "plan" and formulation == "feedback":
        return PLAN_FEEDBACK
    if run_mode == "mpc" and estimator == "ekf":
        return MPC_EKF
    return run_mode


TRIAL_KEYS = ("name", "start", "target", "radius", "mpc.seed", "mpc.first_repeat", "mpc.repeats", "planning.seed")
"""Config keys that differ between the trials of one experiment by design (a sweep derives each trial's seeds)."""
MAX_LISTED_SETTINGS = 3


def task_settings(config: dict) -> dict:
    """``config`` (a task's JSON dump) flattened to dotted keys, without :data:`TRIAL_KEYS`."""
    flat: dict = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict):
            for key, item in value.items():
                walk(f"{prefix}.{key}" if prefix else key, item)
        elif prefix not in TRIAL_KEYS:
            flat[prefix] = value

    walk("", config)
    return flat


def pooled_settings_warning(mode: str, records: list[TrialRecord]) -> str | None:
    """A warning when the used trials of ``mode`` differ in a setting other than the task geometry (a sweep
    over ``sensing.delay_s`` or ``motor_noise_std``, say): one fit then pools several conditions."""
    keys = {key for record in records for key in record.settings}
    values = {key: {json.dumps(record.settings.get(key), sort_keys=True) for record in records} for key in keys}
    differing = sorted(key for key, seen in values.items() if len(seen) > 1)
    if not differing:
        return None
    shown = "; ".join(f"{key} = {', '.join(sorted(values[key]))}" for key in differing[:MAX_LISTED_SETTINGS])
    more = f" and {len(differing) - MAX_LISTED_SETTINGS} more" if len(differing) > MAX_LISTED_SETTINGS else ""
    return (f"{mode}: the fit pools trials that differ in {shown}{more}; fit each setting apart "
            "(one run folder or sweep per setting)")


class NotEnoughTrials(ValueError):
    """Too few usable trials (or IDs, distances, widths) for a fit: no line (fewer than two trials of two IDs;
    exit code 3 when it is a mode's Fitts fit) or no two-part model."""


@dataclass
class TrialRecord:
    """One task of one mode, read from its run folder(s); MPC repeats already combined."""

    path: str
    """The run folder: relative to ``sweep`` inside a sweep (as in its ``index.csv``), else as found."""
    mode: str
    """One of :data:`MODES` (:func:`fit_mode`: a feedback plan is ``plan-feedback``)."""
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
    position_usage: list[tuple[float, float]] = field(default_factory=list)
    """End-point position bound usage (x, y) per duration: of the plan, or of the last converged plan of each repeat."""
    velocity_usage: list[tuple[float, float]] = field(default_factory=list)
    """End-point velocity bound usage (x, y), as ``position_usage``."""
    end_points: list[tuple[float, float]] = field(default_factory=list)
    """Final hand position (m) per duration: the plan's mean, or each repeat's executed end point."""
    end_covariance: np.ndarray | None = None
    """A plan's predicted end-point hand covariance ``H P_N H^T`` (2, 2), m^2; None for MPC or without covariance."""
    check_end_points: np.ndarray | None = None
    """A plan's Monte Carlo end points (samples, 2) from ``fittsctl check-noise``, if it ran."""
    starts: Starts | None = None
    """A plan's ``/starts`` of multi-start planning (without the starts' plans); None for MPC or ``starts: 1``."""
    true_end_inside: list[bool] = field(default_factory=list)
    """Per duration of an MPC task, whether the repeat's true end point is inside the target (True for an older
    repeat without the attribute); empty for a plan."""
    end_errors: list[float] = field(default_factory=list)
    """Per duration of an MPC task, the distance of the repeat's true end point to the target centre (m); empty for a plan."""
    settings: dict = field(default_factory=dict)
    """The task's resolved config as dotted keys, without the task geometry, names and per-trial seeds
    (:data:`TRIAL_KEYS`): what a fit should hold fixed across its trials."""

    @property
    def distance(self) -> float:
        return math.dist(self.start, self.target)

    @property
    def duration(self) -> float:
        return float(np.mean(self.durations)) if self.durations else math.nan

    def effective_spread(self) -> tuple[float, float, str]:
        """``(A_e, SD, source)`` (m, m): of the Monte Carlo end points of a checked plan, of a plan's predicted
        covariance, or of the executed end points of the MPC repeats (SD NaN under two repeats)."""
        if self.check_end_points is not None:
            return (*spread_of_samples(self.check_end_points, self.start, self.target), "check-noise samples")
        if self.mode in MPC_MODES:
            if not self.end_points:
                return math.nan, math.nan, "repeats"
            return (*spread_of_samples(np.array(self.end_points), self.start, self.target), "repeats")
        if self.end_covariance is None or not self.end_points:
            return math.nan, math.nan, "covariance"
        return (*spread_of_covariance(self.end_points[0], self.end_covariance, self.start, self.target), "covariance")


def _mean_axes(values: list[tuple[float, float]]) -> np.ndarray:
    """The per-axis mean of (x, y) pairs; NaN without any."""
    return np.mean(np.array(values, float), axis=0) if values else np.full(2, math.nan)


@dataclass
class LineFit:
    a: float
    b: float
    r2: float
    a_stderr: float | None
    b_stderr: float | None
    n_trials: int
    distinct_ids: int
    """Distinct ID values among the trials (to 1e-9 bit): through two the line is fixed by the two means and
    R^2 tests no straight line (two trials give R^2 = 1 whatever the durations); :func:`r2_text`."""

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
    return LineFit(float(coefficients[0]), float(coefficients[1]), r2, a_stderr, b_stderr, n, len(np.unique(np.round(ids, 9))))


def r2_text(r2: float, distinct_ids: int) -> str:
    """R^2 as the fit's tables and figures show it: with three decimals through three or more distinct IDs,
    else what it is (no test of a straight line)."""
    return f"{r2:.3f}" if distinct_ids > 2 else f"- ({distinct_ids} IDs: no test of a line)"


@dataclass
class TwoPartFit:
    """Welford's ``MD = a + b_A log2(A) - b_W log2(W)`` (s; slopes in s/bit) with standard errors, R^2 and n.
    ``slopes_differ``: ``|b_A - b_W|`` exceeds twice the standard error of the difference (Fitts' law,
    ``b_A = b_W``, is then rejected)."""

    a: float
    b_A: float
    b_W: float
    a_stderr: float
    b_A_stderr: float
    b_W_stderr: float
    r2: float
    n: int
    difference_stderr: float
    """Standard error of b_A - b_W, with their covariance (s/bit)."""
    slopes_differ: bool

    def to_json(self) -> dict:
        return asdict(self)


def fit_two_part(distances_m: np.ndarray, widths_m: np.ndarray, durations: np.ndarray) -> TwoPartFit:
    """Least squares ``MD = a + b_A log2(A) - b_W log2(W)``; the coefficient covariance is
    ``s^2 (X^T X)^-1`` with ``s^2 = RSS / (n - 3)``. Fewer than four trials or a design without two
    independent distance and width effects (one distance, one width, W proportional to A) raise
    :class:`NotEnoughTrials`."""
    distances, widths, durations = (np.asarray(values, float) for values in (distances_m, widths_m, durations))
    n = len(durations)
    if n < TWO_PART_MIN_TRIALS:
        raise NotEnoughTrials(f"{n} usable trial(s): the two-part model needs at least {TWO_PART_MIN_TRIALS}")
    design = np.column_stack([np.ones(n), np.log2(distances), -np.log2(widths)])
    if np.linalg.matrix_rank(design) < 3:
        raise NotEnoughTrials(
            f"{len(set(distances.tolist()))} distance(s) and {len(set(widths.tolist()))} width(s) that do not vary "
            "independently: log2(A) and log2(W) cannot be separated"
        )
    coefficients, *_ = np.linalg.lstsq(design, durations, rcond=None)
    residuals = durations - design @ coefficients
    total = float(np.sum((durations - durations.mean()) ** 2))
    r2 = 1.0 - float(residuals @ residuals) / total if total > 0 else 1.0
    covariance = float(residuals @ residuals) / (n - 3) * np.linalg.inv(design.T @ design)
    stderr = np.sqrt(np.diag(covariance))
    difference_stderr = math.sqrt(max(covariance[1, 1] + covariance[2, 2] - 2 * covariance[1, 2], 0.0))
    a, b_a, b_w = (float(value) for value in coefficients)
    return TwoPartFit(
        a, b_a, b_w, float(stderr[0]), float(stderr[1]), float(stderr[2]), r2, n, difference_stderr,
        bool(abs(b_a - b_w) > 2 * difference_stderr),
    )


VERDICTS = {
    "consistent": "b_A and b_W agree within 2 SE, b_W is more than 2 SE from 0, and the accuracy bound is active in "
                  "more than half of the used trials whose bound usage is known",
    "rejected": "b_A and b_W differ by more than 2 SE: distance and width do not act through one ID",
    "inconclusive": "b_A and b_W agree within 2 SE, but b_W is also within 2 SE of 0, or the accuracy bound is active in "
                    "at most half of the used trials",
    "no-verdict": "no two-part fit (too few trials, or distances and widths that do not vary independently)",
}
"""The conclusions of :func:`fitts_verdict` (docs/MODEL.md, "Fitts' law and its analysis")."""


@dataclass
class Verdict:
    """What one mode's trials say about Fitts' law: one of :data:`VERDICTS` and the line ``fit`` prints."""

    conclusion: str
    text: str

    def to_json(self) -> dict:
        return asdict(self)


def fitts_verdict(two_part: TwoPartFit | str, used_trials: int, bound_active: int, bound_unknown: int = 0) -> Verdict:
    """The verdict of Welford's two-part fit: Fitts' law (one ID, ``b_A = b_W``) is consistent with the data when
    the slopes agree within twice the standard error of their difference and the accuracy bound, the term
    through which the width acts, is active in more than half of the ``used_trials``; rejected when the slopes
    differ; inconclusive when they agree but the data cannot tell b_W from 0 either (too few or too similar
    trials) or the bound is rarely active."""
    if isinstance(two_part, str):
        return Verdict("no-verdict", f"no verdict on Fitts' law: {two_part}")
    if not all(math.isfinite(value) for value in (two_part.b_A, two_part.b_W, two_part.difference_stderr, two_part.b_W_stderr)):
        return Verdict("no-verdict", "no verdict on Fitts' law: the two-part slopes or their errors are not finite")
    slopes = (f"b_A = {two_part.b_A:.3f} ± {two_part.b_A_stderr:.3f} s/bit, "
              f"b_W = {two_part.b_W:.3f} ± {two_part.b_W_stderr:.3f} s/bit")
    known = used_trials - bound_unknown
    unknown = f", unknown in {bound_unknown} (no covariance)" if bound_unknown else ""
    active = f"the accuracy bound is active in {bound_active} of {known} trials{unknown}"
    no_width = abs(two_part.b_W) <= 2 * two_part.b_W_stderr
    if two_part.slopes_differ:
        larger = "distance" if two_part.b_A > two_part.b_W else "width"
        width = "; no width effect: b_W within 2 SE of 0" if no_width else ""
        return Verdict("rejected", f"single-slope Fitts' law rejected: {slopes} ({larger} explains most of the fit{width}; {active})")
    if no_width:
        return Verdict("inconclusive", f"inconclusive: {slopes}: b_W is within 2 SE of 0 and of b_A, too uncertain to "
                       f"tell a width effect ({active})")
    if 2 * bound_active > known:
        return Verdict("consistent", f"consistent with Fitts' law: {slopes} agree within 2 SE; {active}")
    return Verdict("inconclusive", f"inconclusive: {slopes} agree within 2 SE, but {active}: the target size does "
                   "not limit most durations")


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


def planning_statistics(starts: Starts | None) -> dict[str, float]:
    """The per-trial statistics of :data:`PLANNING_METRICS` and the counts ``starts`` and ``converged_starts``
    of one plan's ``/starts`` (:func:`fittsctl.ocp.multi_start.start_statistics`); all NaN without ``/starts``."""
    if starts is None:
        return {"starts": math.nan, "converged_starts": math.nan, **{name: math.nan for name in PLANNING_METRICS}}
    statistics = start_statistics(starts.duration, starts.objective, starts.success, starts.optimum)
    return {name: statistics[name] for name in ("starts", "converged_starts", *PLANNING_METRICS)}


def planned_durations(record: TrialRecord, planning: str) -> list[float]:
    """A trial's durations with plan MD ``planning`` (:data:`PLANNING_DURATIONS`): the selected plan's, the
    mean over the converged starts or the least-cost converged start's. MPC and plans without ``/starts``
    keep theirs; so does a failed plan (no converged start: no duration)."""
    if planning == "selected" or record.starts is None or not record.durations:
        return record.durations
    success = np.asarray(record.starts.success, bool)
    durations = np.asarray(record.starts.duration, float)
    if planning == "mean":
        return [float(np.mean(durations[success]))]
    objectives = np.where(success, np.asarray(record.starts.objective, float), np.inf)
    return [float(durations[int(np.argmin(objectives))])]


def successful_repeats(record: TrialRecord, mpc_success: str) -> TrialRecord:
    """A trial with the MPC repeats ``mpc_success`` (:data:`MPC_SUCCESS`) uses: every reached repeat for ``stop``,
    only those whose true end point is inside the target as well for ``true`` (none left: the failure says why).
    A plan is kept as it is."""
    if mpc_success == "stop" or record.mode not in MPC_MODES or all(record.true_end_inside):
        return record
    inside = record.true_end_inside

    def kept(values: list) -> list:
        return [value for value, keep in zip(values, inside) if keep]

    return replace(
        record, durations=kept(record.durations), peak_speeds=kept(record.peak_speeds), peak_times=kept(record.peak_times),
        results=kept(record.results), position_usage=kept(record.position_usage), velocity_usage=kept(record.velocity_usage),
        end_points=kept(record.end_points), true_end_inside=kept(inside), end_errors=kept(record.end_errors),
        failure=record.failure or (None if any(inside) else f"{TRULY_OUTSIDE} ({len(inside)} reached repeat(s))"),
    )


def _slope_and_r(x: np.ndarray, y: np.ndarray) -> tuple[float | None, float | None]:
    """Least-squares slope of ``y`` on ``x`` and Pearson's r; None where undefined (fewer than two points,
    no spread in ``x``; r also without spread in ``y``)."""
    if len(x) < 2 or np.ptp(x) == 0:
        return None, None
    dx, dy = x - x.mean(), y - y.mean()
    slope = float(dx @ dy / (dx @ dx))
    r = float(dx @ dy / math.sqrt((dx @ dx) * (dy @ dy))) if np.ptp(y) > 0 else None
    return slope, r


def planning_trends(rows: list[dict]) -> dict:
    """Per :data:`PLANNING_METRICS` over ``rows`` (the used trials with ``/starts`` of one mode): the mean,
    the slope and r against the fit's ID (per bit) and, per distance with two or more radii, the slope against
    the radius (per m) with the mean of those slopes. Trials where a statistic is NaN leave it out."""
    entry: dict = {"n_trials": len(rows)}
    for name in PLANNING_METRICS:
        valid = [row for row in rows if math.isfinite(row[name])]
        values = np.array([row[name] for row in valid], float)
        slope, r = _slope_and_r(np.array([row["id_bits"] for row in valid], float), values)
        by_distance: dict[float, list[dict]] = defaultdict(list)
        for row in valid:
            by_distance[round(row["distance_m"], RADIUS_GROUP_DIGITS)].append(row)
        radius_slopes = []
        for distance, group in sorted(by_distance.items()):
            radii = np.array([row["radius_m"] for row in group], float)
            if len(set(radii.tolist())) >= 2:
                radius_slope, _ = _slope_and_r(radii, np.array([row[name] for row in group], float))
                radius_slopes.append({"distance_m": distance, "n_trials": len(group), "slope_per_m": radius_slope})
        entry[name] = {
            "mean": float(np.mean(values)) if len(values) else None, "n_trials": len(values),
            "against_id": {"slope_per_bit": slope, "r": r},
            "against_radius": {
                "by_distance": radius_slopes,
                "mean_slope_per_m": float(np.mean([item["slope_per_m"] for item in radius_slopes])) if radius_slopes else None,
            },
        }
    return entry


@dataclass
class FitOptions:
    id_formula: str = "fitts"
    """One of :data:`FIT_ID_FORMULAS` (``effective``: ID_e from the effective width)."""
    min_id: float = 0.0
    """Trials with ID <= min_id are skipped (a distance under the target width is no difficulty)."""
    max_duration: float | None = None
    """Trials with a duration above this (s) are skipped; None keeps all (the paper's MATLAB code used 1 s)."""
    modes: tuple[str, ...] = MODES
    planning: str = "selected"
    """One of :data:`PLANNING_DURATIONS`: which duration of a plan with ``/starts`` is its MD."""
    mpc_success: str = "stop"
    """One of :data:`MPC_SUCCESS`: which repeats of an MPC task are used."""

    def __post_init__(self) -> None:
        """A bound that cannot select anything (NaN, an ID of +inf, a duration of at most 0 s) is bad input,
        named by its CLI option, rather than a fit of no trials."""
        if math.isnan(self.min_id) or self.min_id == math.inf:
            raise ConfigError("--min-id", f"{self.min_id}: give an ID in bits (-inf keeps every trial)")
        if self.max_duration is not None and not (math.isfinite(self.max_duration) and self.max_duration > 0):
            raise ConfigError("--max-duration", f"{self.max_duration}: give a duration in seconds, more than 0")


@dataclass
class FitReport:
    """Everything ``fittsctl fit`` prints and stores."""

    options: FitOptions
    fits: dict[str, LineFit | None] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, dict] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    fits_by_bound: dict[str, dict[str, LineFit | str]] = field(default_factory=dict)
    """Per mode, ``active`` and ``inactive``: the fit of the used trials with that bound state, or why there is none."""
    two_part: dict[str, TwoPartFit | str] = field(default_factory=dict)
    """Per mode, Welford's two-part fit of the used trials, or why there is none."""
    planning: dict[str, dict] = field(default_factory=dict)
    """Per mode whose trials have ``/starts``: :func:`planning_trends` of its used trials with ``/starts``."""
    verdicts: dict[str, Verdict] = field(default_factory=dict)
    """Per mode, :func:`fitts_verdict` of its two-part fit and bound activity."""
    warnings: list[str] = field(default_factory=list)

    @property
    def skipped(self) -> list[dict]:
        return [
            {"trial_id": row["trial_id"], "sweep": row["sweep"], "path": row["path"], "mode": row["mode"], "reason": row["skip_reason"]}
            for row in self.rows if not row["used"]
        ]

    def to_json(self) -> dict:
        fits, by_bound = {}, {}
        for mode, line in self.fits.items():
            mode_rows = [row for row in self.rows if row["mode"] == mode]
            fits[mode] = _fit_entry(mode, line, self.errors.get(mode, ""), mode_rows)
            fits[mode]["n_bound_active"] = sum(1 for row in mode_rows if row["used"] and row["bound_active"])
            fits[mode]["n_bound_active_by_axis"] = {
                axis: sum(1 for row in mode_rows if row["used"] and row["bound_active_axis"] == axis) for axis in HAND_AXES
            }
            if mode in self.planning:
                fits[mode]["planning"] = self.planning[mode]
            by_bound[mode] = {}
            for state, subset in self.fits_by_bound[mode].items():
                rows = [row for row in mode_rows if bound_state(row) == state]
                by_bound[mode][state] = _fit_entry(mode, None, subset, rows) if isinstance(subset, str) else _fit_entry(mode, subset, "", rows)
        throughput = {
            mode: summary_statistics(
                [row["throughput_bits_s"] for row in self.rows if row["mode"] == mode and row["used"] and math.isfinite(row["throughput_bits_s"])]
            )
            for mode in self.fits
        }
        return {
            "id_formula": self.options.id_formula,
            "id_expression": FIT_ID_FORMULAS[self.options.id_formula] + ", A = |target - start hand|, W = 2 radius",
            "planning": self.options.planning,
            "options": {"min_id": self.options.min_id, "max_duration": self.options.max_duration, "mpc_success": self.options.mpc_success},
            "fits": fits,
            "fits_by_bound": by_bound,
            "active_usage": ACTIVE_USAGE,
            "two_part": {mode: ({"error": fit} if isinstance(fit, str) else fit.to_json()) for mode, fit in self.two_part.items()},
            "throughput": throughput,
            "verdict": {mode: verdict.to_json() for mode, verdict in self.verdicts.items()},
            "warnings": self.warnings,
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


def binding_axis(position_usage: np.ndarray) -> str:
    """The hand axis (``x`` or ``y``) whose end-point std is at its bound, the larger usage if both; empty
    when the bound is inactive or the usage unknown. The task axis of a straight-ahead reach is y, so an
    x here means the bound that limits the plan is across the reach, not along it."""
    if not np.all(np.isfinite(position_usage)) or np.max(position_usage) < ACTIVE_USAGE:
        return ""
    return HAND_AXES[int(np.argmax(position_usage))]


def bound_state(row: dict) -> str | None:
    """``"active"`` or ``"inactive"``: the accuracy bound of a trial row; None when its usage is unknown
    (a failed trial, a plan without covariance)."""
    if not (math.isfinite(row["position_bound_usage_x"]) and math.isfinite(row["position_bound_usage_y"])):
        return None
    return "active" if row["bound_active"] else "inactive"


def _fit_entry(mode: str, line: LineFit | None, error: str, rows: list[dict]) -> dict:
    """The JSON of one fit of ``rows`` (the rows of one mode or bound state): the fit, or ``error`` and the count."""
    used = [row for row in rows if row["used"]]
    entry: dict = {"n_skipped": len(rows) - len(used)}
    if line is None:
        entry.update(error=error, n_trials=len(used))
        return entry
    entry.update(line.to_json())
    entry["id_range"] = [min(row["id_bits"] for row in used), max(row["id_bits"] for row in used)]
    entry["paper"] = PAPER_FITS.get(mode)
    entry["in_human_range"] = {
        "a": HUMAN_A_RANGE_S[0] <= line.a <= HUMAN_A_RANGE_S[1],
        "b": HUMAN_B_RANGE_S_PER_BIT[0] <= line.b <= HUMAN_B_RANGE_S_PER_BIT[1],
    }
    return entry


def _fit_or_reason(rows: list[dict]) -> LineFit | str:
    try:
        return fit_line(np.array([row["id_bits"] for row in rows]), np.array([row["duration_s"] for row in rows]))
    except NotEnoughTrials as error:
        return str(error)


def _trial_row(record: TrialRecord, options: FitOptions) -> dict:
    """The CSV row of one trial: geometry, ID, timing, kinematics, bound usage, effective width; ``used`` and the skip reason."""
    position_usage, velocity_usage = _mean_axes(record.position_usage), _mean_axes(record.velocity_usage)
    amplitude, spread, spread_source = record.effective_spread()
    effective_width, effective_id = effective_index(amplitude, spread)
    if options.id_formula == EFFECTIVE:
        identifier = effective_id
    else:
        identifier = index_of_difficulty(options.id_formula, record.distance, record.radius)
    reason = record.failure
    if reason is None and options.id_formula == EFFECTIVE and not math.isfinite(identifier):
        reason = f"no effective width (SD of the end points from {spread_source}: {spread:.3g} m)"
    if reason is None and not identifier > options.min_id:
        reason = f"ID {identifier:.3g} <= {options.min_id:g}"
    if reason is None and options.max_duration is not None and record.duration > options.max_duration:
        reason = f"duration {record.duration:.3g} s > {options.max_duration:g} s"
    return {
        "trial_id": record.trial_id, "mode": record.mode, "sweep": record.sweep, "path": record.path,
        "start_x_m": record.start[0], "start_y_m": record.start[1],
        "target_x_m": record.target[0], "target_y_m": record.target[1], "radius_m": record.radius,
        "distance_m": record.distance, "width_m": 2 * record.radius, "id_bits": identifier,
        "duration_s": record.duration,
        "duration_std_s": float(np.std(record.durations, ddof=1)) if len(record.durations) > 1 else 0.0,
        "repeats": record.repeats, "repeats_used": len(record.durations),
        "peak_speed_m_s": float(np.mean(record.peak_speeds)) if record.peak_speeds else math.nan,
        "peak_time_normalized": float(np.mean(record.peak_times)) if record.peak_times else math.nan,
        "position_bound_usage_x": float(position_usage[0]), "position_bound_usage_y": float(position_usage[1]),
        "velocity_bound_usage_x": float(velocity_usage[0]), "velocity_bound_usage_y": float(velocity_usage[1]),
        "bound_active": binding_axis(position_usage) != "",
        "bound_active_axis": binding_axis(position_usage),
        "effective_amplitude_m": amplitude, "effective_sd_m": spread, "effective_width_m": effective_width,
        "effective_width_source": spread_source, "id_effective_bits": effective_id,
        "throughput_bits_s": effective_id / record.duration if record.durations else math.nan,
        **planning_statistics(record.starts),
        "repeats_true_inside": sum(record.true_end_inside) if record.mode in MPC_MODES else math.nan,
        "end_error_m": float(np.mean(record.end_errors)) if record.mode in MPC_MODES and record.end_errors else math.nan,
        "used": reason is None, "skip_reason": reason or "",
    }


def fit_runs(paths: list[Path], options: FitOptions | None = None, allow_duplicates: bool = False) -> FitReport:
    """``fittsctl fit`` over ``paths`` (sweep folders, run folders, result files): read, then fit."""
    options = options or FitOptions()
    return fit_records(read_records([Path(path) for path in paths], options.modes, allow_duplicates), options)


def fit_records(records: list[TrialRecord], options: FitOptions) -> FitReport:
    """Fits and metrics of every mode in ``options.modes`` present in ``records``."""
    options = replace(options, id_formula=renamed_choice("id_formula", options.id_formula))
    if options.id_formula not in FIT_ID_FORMULAS:
        raise ValueError(f"unknown ID formula {options.id_formula!r}; choose from {', '.join(FIT_ID_FORMULAS)}")
    if options.planning not in PLANNING_DURATIONS:
        raise ValueError(f"unknown planning duration {options.planning!r}; choose from {', '.join(PLANNING_DURATIONS)}")
    if options.mpc_success not in MPC_SUCCESS:
        raise ValueError(f"unknown MPC success {options.mpc_success!r}; choose from {', '.join(MPC_SUCCESS)}")
    records = [successful_repeats(record, options.mpc_success) for record in records]
    records = [replace(record, durations=planned_durations(record, options.planning)) for record in records]
    report = FitReport(options)
    report.rows = [_trial_row(record, options) for record in records]
    for mode in options.modes:
        mode_rows = [row for row in report.rows if row["mode"] == mode]
        if not mode_rows:
            continue
        used = [row for row in mode_rows if row["used"]]
        line = _fit_or_reason(used)
        report.fits[mode] = None if isinstance(line, str) else line
        if isinstance(line, str):
            report.errors[mode] = line
        report.fits_by_bound[mode] = {
            state: _fit_or_reason([row for row in used if bound_state(row) == state]) for state in ("active", "inactive")
        }
        try:
            report.two_part[mode] = fit_two_part(
                np.array([row["distance_m"] for row in used]), np.array([row["width_m"] for row in used]),
                np.array([row["duration_s"] for row in used]),
            )
        except NotEnoughTrials as error:
            report.two_part[mode] = str(error)
        report.verdicts[mode] = fitts_verdict(report.two_part[mode], len(used), sum(1 for row in used if row["bound_active"]),
                                              sum(1 for row in used if bound_state(row) is None))
        few = [row["repeats_used"] for row in used if row["effective_width_source"] == "repeats" and row["repeats_used"] < MIN_EFFECTIVE_REPEATS]
        if few:
            report.warnings.append(
                f"{mode}: the effective width of {len(few)} task(s) comes from fewer than {MIN_EFFECTIVE_REPEATS} repeats "
                f"(as few as {min(few)}): its SD, ID_e and throughput are uncertain"
            )
        if any(record.starts is not None for record in records if record.mode == mode):
            report.planning[mode] = planning_trends(
                [row for record, row in zip(records, report.rows) if row["mode"] == mode and row["used"] and record.starts is not None]
            )
        used_records = [record for record, row in zip(records, report.rows) if row["mode"] == mode and row["used"]]
        if (pooled := pooled_settings_warning(mode, used_records)) is not None:
            report.warnings.append(pooled)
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
        if mode in MPC_MODES:
            report.metrics[mode].update(
                true_inside_fraction=sum(row["repeats_true_inside"] for row in mode_rows) / sum(row["repeats"] for row in mode_rows),
                end_error_m=summary_statistics([error for record in used_records for error in record.end_errors]),
            )
    return report


# --- reading run folders ---------------------------------------------------------------------


@dataclass
class _Run:
    path: Path
    run_mode: str
    """The run folder's own mode (``plan`` or ``mpc``)."""
    mode: str
    """The fit's mode (:func:`fit_mode`)."""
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
    end_point: tuple[float, float]
    position_usage: tuple[float, float]
    velocity_usage: tuple[float, float]
    end_covariance: np.ndarray | None
    check_end_points: np.ndarray | None
    starts: Starts | None
    true_end_inside: bool
    """An MPC repeat's root attribute ``true_end_inside`` (True without it, an older version, and for a plan)."""
    settings: dict
    """:func:`task_settings` of its config."""
    end_error: float
    """Distance of the executed end point to the target centre (m): the root attribute ``end_error`` if present."""


class ModelCache:
    """One :class:`ArmModel` per distinct model config (a sweep usually has one): the bound usage needs its Jacobians."""

    def __init__(self) -> None:
        self._built: dict[str, ArmModel] = {}

    def of(self, run: RunData) -> ArmModel:
        key = run.config.model.model_dump_json()
        if key not in self._built:
            self._built[key] = ArmModel.build(run.config.model)
        return self._built[key]


def bound_usage(
    model: ArmModel, final_state: np.ndarray, final_covariance: np.ndarray, radius_m: float, velocity_accuracy_m_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """How much of a plan's end-point bounds (docs/MODEL.md, "Offline plan") its covariance uses, per hand axis:
    ``sqrt([H P_N H^T]_kk) / (r/2)`` and ``sqrt([V P_N V^T]_kk) / (v_acc/2)``, with ``H = dp/dx`` and
    ``V = dv/dx`` the model's hand Jacobians at the final state ``x_N`` (4,) and ``P_N`` (4, 4) its state
    covariance: the plan's own constraint functions. 1 is an active bound; a converged plan stays <= 1.
    Returns (position usage (2,), velocity usage (2,)), dimensionless."""
    position_jacobian = np.array(model.hand_position_jacobian(final_state))
    velocity_jacobian = np.array(model.hand_velocity_jacobian(final_state))
    position_variance = np.diag(position_jacobian @ final_covariance @ position_jacobian.T)
    velocity_variance = np.diag(velocity_jacobian @ final_covariance @ velocity_jacobian.T)
    # the solver's tolerance can leave a variance of a noise-free plan slightly negative: it is 0
    position_std, velocity_std = np.sqrt(np.clip(position_variance, 0.0, None)), np.sqrt(np.clip(velocity_variance, 0.0, None))
    return position_std / (radius_m / 2), velocity_std / (velocity_accuracy_m_s / 2)


def end_point_bounds(run: RunData, models: ModelCache) -> tuple[tuple, tuple, np.ndarray | None]:
    """The end-point position and velocity bound usage (x, y) of a plan, or of the last converged plan of an
    MPC repeat (a failed replan is not executed), NaN without a covariance; and a plan's end-point hand
    covariance ``H P_N H^T`` (None for MPC). Shared by the fit and the datasets."""
    if run.mode == "plan":
        final = run.trajectory
    else:
        final = next((plan for plan in reversed(run.plans) if bool(plan.attrs.get("success", False))), None)
    if final is None or final.covariance is None:
        return (math.nan, math.nan), (math.nan, math.nan), None
    model = models.of(run)
    position, velocity = bound_usage(model, final.state[-1], final.covariance[-1], run.config.radius, run.config.velocity_accuracy)
    stored = final.hand_position_covariance  # H P H^T, written beside P by every plan
    covariance = stored[-1] if run.mode == "plan" and stored is not None else None
    return tuple(float(v) for v in position), tuple(float(v) for v in velocity), covariance


def _read_run(path: Path, models: ModelCache) -> _Run:
    run = read_run(path, with_plans=True)
    peak_speed, peak_time = velocity_peak(run.trajectory.time, run.trajectory.hand_velocity)
    position_usage, velocity_usage, end_covariance = end_point_bounds(run, models)
    check_end_points = None
    if run.mode == "plan" and run.check_noise is not None and "end_points" in run.check_noise:
        check_end_points = np.asarray(run.check_noise["end_points"], float)
    try:
        success = bool(run.attrs["reached"]) if run.mode == "mpc" else bool(run.attrs["success"])
        status, duration = str(run.attrs["status"]), float(run.attrs["duration"])
        true_end_inside = bool(run.attrs.get("true_end_inside", True))
        end_point = tuple(float(v) for v in run.trajectory.hand_position[-1])
        end_error = run.end_error_m
    except KeyError as error:
        raise RunFormatError(f"{path}: incomplete fittsctl result (no attribute {error})") from None
    except (ValueError, TypeError) as error:
        raise RunFormatError(f"{path}: not a valid fittsctl result ({type(error).__name__}: {error})") from None
    return _Run(
        path=path, run_mode=run.mode, mode=fit_mode(run.mode, run.config.formulation, run.config.mpc.estimator),
        name=run.config.name, success=success, status=status,
        group=_task_identity(run.config.model_dump(mode="json"), run.mode, path),
        start=tuple(float(v) for v in run.trajectory.hand_position[0]),
        target=tuple(float(v) for v in run.config.target), radius=run.config.radius,
        duration=duration, peak_speed=peak_speed, peak_time=peak_time,
        end_point=end_point, position_usage=position_usage, velocity_usage=velocity_usage, end_covariance=end_covariance,
        check_end_points=check_end_points, starts=run.starts if run.mode == "plan" else None,
        true_end_inside=true_end_inside, end_error=end_error, settings=task_settings(run.config.model_dump(mode="json")),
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
    found twice is refused (:class:`fittsctl.runs.storage.DuplicateRunsError`) unless ``allow_duplicates``."""
    groups: dict[str, list[_Run]] = defaultdict(list)
    models = ModelCache()
    for result in find_results(paths, allow_duplicates):
        run = _read_run(result, models)
        if run.mode in modes:
            groups[run.group].append(run)
    records = []
    for runs in groups.values():
        first = runs[0]
        reached = [run for run in runs if run.success]
        failure = None
        if not reached:
            failure = f"not reached: {first.status}" if first.mode in MPC_MODES else "solver failure: " + first.status
        folder = run_folder_of(first.path, first.run_mode)
        sweep = sweep_folder_of(folder)
        records.append(
            TrialRecord(
                path=str(folder.relative_to(sweep) if sweep else folder), sweep=str(sweep or ""),
                trial_id=first.name, mode=first.mode, start=first.start, target=first.target, radius=first.radius,
                durations=[run.duration for run in reached], peak_speeds=[run.peak_speed for run in reached],
                peak_times=[run.peak_time for run in reached], repeats=len(runs), failure=failure,
                results=[str(run.path) for run in reached],
                position_usage=[run.position_usage for run in reached], velocity_usage=[run.velocity_usage for run in reached],
                end_points=[run.end_point for run in reached],
                end_covariance=first.end_covariance if first.mode not in MPC_MODES else None,
                check_end_points=first.check_end_points if first.mode not in MPC_MODES else None,
                starts=first.starts, settings=first.settings,
                true_end_inside=[run.true_end_inside for run in reached] if first.mode in MPC_MODES else [],
                end_errors=[run.end_error for run in reached] if first.mode in MPC_MODES else [],
            )
        )
    return sorted(records, key=lambda record: (record.mode, record.sweep, record.path))
