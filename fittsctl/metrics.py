"""The index of difficulty, kinematic metrics of one movement and summary statistics: shared by MPC's
summaries, the sweep's index, the datasets and the fit stage."""

from __future__ import annotations

import math

import numpy as np

PAPER_CODE = "paper-code"
ID_FORMULAS = {
    "fitts": "log2(2A/W)",
    "shannon": "log2(A/W + 1)",
    PAPER_CODE: "log2(A/(2r))",
}
"""The nominal ID formulas (docs/MODEL.md, "Fitts' law and its analysis"): the paper's ``fitts``, Shannon's, and
``paper-code``, the formula of the paper's MATLAB code (1 bit less than ``fitts`` for the same task)."""


def id_column(formula: str) -> str:
    """The column or variable name of an ID formula's values (``id_paper_code`` for ``paper-code``)."""
    return "id_" + formula.replace("-", "_")


def index_of_difficulty(formula: str, distance_m: float, radius_m: float) -> float:
    """ID in bits of a task at ``distance_m`` from the start with a target of radius ``radius_m``."""
    width = 2 * radius_m
    if formula == "fitts":
        return math.log2(2 * distance_m / width) if distance_m > 0 else -math.inf
    if formula == "shannon":
        return math.log2(distance_m / width + 1)
    if formula == PAPER_CODE:
        return math.log2(distance_m / (2 * radius_m)) if distance_m > 0 else -math.inf
    raise ValueError(f"unknown ID formula {formula!r}; choose from {', '.join(ID_FORMULAS)}")


def velocity_peak(time_s: np.ndarray, hand_velocity: np.ndarray) -> tuple[float, float]:
    """Peak hand speed (m/s) of a movement and its time normalized by the duration (time of the last point).

    The peak is located between samples (collocation nodes or executed steps), not at the largest sample:
    the vertex of the parabola through the largest sample and its two neighbours, on their own (possibly
    non-uniform) times. A sampled parabola gives its exact vertex; a smooth peak gives an error of third
    order in the node spacing instead of up to half a spacing. A largest sample at the first or last point
    (or a flat top, or repeated times) is taken as it is."""
    speed = np.linalg.norm(hand_velocity, axis=1)
    peak = int(np.argmax(speed))
    peak_speed, peak_time = float(speed[peak]), float(time_s[peak])
    if 0 < peak < len(speed) - 1:
        before, after = time_s[peak - 1] - time_s[peak], time_s[peak + 1] - time_s[peak]
        rise, fall = speed[peak - 1] - speed[peak], speed[peak + 1] - speed[peak]
        determinant = before * after * (after - before)
        if before < 0 < after and determinant != 0:
            # s(tau) = s_peak + slope tau + curvature tau^2 through the three samples, tau = t - t_peak
            slope = (rise * after**2 - fall * before**2) / determinant
            curvature = (before * fall - after * rise) / determinant
            if curvature < 0:
                peak_time = float(time_s[peak] - slope / (2 * curvature))
                peak_speed = float(speed[peak] - slope**2 / (4 * curvature))
    duration = time_s[-1] - time_s[0]
    return peak_speed, float((peak_time - time_s[0]) / duration) if duration > 0 else math.nan


def summary_statistics(values: list[float]) -> dict | None:
    """``{"mean", "std" (ddof = 1; 0 for one value), "n"}``, or None without values."""
    if not values:
        return None
    return {"mean": float(np.mean(values)), "std": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0, "n": len(values)}


EFFECTIVE_WIDTH_PER_SD = 4.133
"""``W_e = 4.133 SD`` (ISO 9241-411; Soukoreff & MacKenzie 2004): the width holding 96 % of normal end points."""


def task_axis(start_m, target_m) -> np.ndarray:
    """The unit vector (2,) from the start hand position to the target centre: the task axis."""
    direction = np.asarray(target_m, float) - np.asarray(start_m, float)
    return direction / np.linalg.norm(direction)


def spread_of_samples(end_points_m: np.ndarray, start_m, target_m) -> tuple[float, float]:
    """End points (n, 2) of executions of one task projected on its task axis ``u``: the mean amplitude
    ``A_e = mean((e - start) . u)`` (m) and their standard deviation ``SD`` (m, ddof = 1; NaN under 2 points)."""
    projected = (np.asarray(end_points_m, float) - np.asarray(start_m, float)) @ task_axis(start_m, target_m)
    return float(np.mean(projected)), float(np.std(projected, ddof=1)) if len(projected) > 1 else math.nan


def spread_of_covariance(mean_end_m, hand_covariance_m2: np.ndarray, start_m, target_m) -> tuple[float, float]:
    """A plan's predicted end point: ``A_e = (p_N - start) . u`` (m) from its mean end point and
    ``SD = sqrt(u^T [H P_N H^T] u)`` (m) from its end-point hand covariance (2, 2)."""
    axis = task_axis(start_m, target_m)
    amplitude = float((np.asarray(mean_end_m, float) - np.asarray(start_m, float)) @ axis)
    return amplitude, float(np.sqrt(max(float(axis @ np.asarray(hand_covariance_m2, float) @ axis), 0.0)))


def effective_index(amplitude_m: float, sd_m: float) -> tuple[float, float]:
    """``(W_e, ID_e)``: the effective width ``W_e = 4.133 SD`` (m) and ``ID_e = log2(A_e / W_e + 1)`` (bits);
    ID_e is NaN when the spread is zero or unknown (no effective width)."""
    width = EFFECTIVE_WIDTH_PER_SD * sd_m
    if not width > 0:
        return width, math.nan
    return width, math.log2(amplitude_m / width + 1)
