"""Kinematic metrics of one movement and summary statistics: shared by MPC's summaries and the fit stage."""

from __future__ import annotations

import math

import numpy as np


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
