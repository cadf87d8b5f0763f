"""The index of difficulty, kinematic metrics of one movement and summary statistics: shared by MPC's
summaries, the sweep's index, the datasets and the fit stage."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fittsctl.model import ArmModel


ID_FORMULAS = {
    "fitts": "log2(2A/W)",
    "shannon": "log2(A/W + 1)",
    "seed": "log2(A/(2r))",
}


def index_of_difficulty(formula: str, distance_m: float, radius_m: float) -> float:
    """ID in bits of a task at ``distance_m`` from the start with a target of radius ``radius_m``."""
    width = 2 * radius_m
    if formula == "fitts":
        return math.log2(2 * distance_m / width) if distance_m > 0 else -math.inf
    if formula == "shannon":
        return math.log2(distance_m / width + 1)
    if formula == "seed":
        return math.log2(distance_m / (2 * radius_m)) if distance_m > 0 else -math.inf
    raise ValueError(f"unknown ID formula {formula!r}; choose from {', '.join(ID_FORMULAS)}")


def velocity_peak(time_s: np.ndarray, hand_velocity: np.ndarray) -> tuple[float, float]:
    """Peak hand speed (m/s) of a movement and its time normalized by the duration (time of the last point)."""
    speed = np.linalg.norm(hand_velocity, axis=1)
    peak = int(np.argmax(speed))
    duration = time_s[-1] - time_s[0]
    return float(speed[peak]), float((time_s[peak] - time_s[0]) / duration) if duration > 0 else math.nan


def summary_statistics(values: list[float]) -> dict | None:
    """``{"mean", "std" (ddof = 1; 0 for one value), "n"}``, or None without values."""
    if not values:
        return None
    return {"mean": float(np.mean(values)), "std": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0, "n": len(values)}


def bound_usage(
    model: ArmModel, final_state: np.ndarray, final_covariance: np.ndarray, radius_m: float, velocity_accuracy_m_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """How much of a plan's end-point bounds (MODEL.md, "Offline plan") its covariance uses, per hand axis:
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
