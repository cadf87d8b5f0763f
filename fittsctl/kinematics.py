"""The arm's sizes, state layout, joint range and inverse kinematics: plain Python, no CasADi.

Everything that needs the number of states or muscles, the joint range or a posture for a hand
position (the config validation, the model, the transcription, storage) imports it from here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

STATE_NAMES = ("shoulder_angle", "elbow_angle", "shoulder_velocity", "elbow_velocity")
STATE_UNITS = ("rad", "rad", "rad/s", "rad/s")
N_STATES = len(STATE_NAMES)
N_JOINTS = 2
N_MUSCLES = 6
HAND_AXES = ("x", "y")
N_HAND_AXES = len(HAND_AXES)
JOINT_LOWER_RAD = 0.0
JOINT_UPPER_RAD = math.pi


class UnreachableError(ValueError):
    """A hand position that no posture with 0 < q < pi reaches."""


def inverse_kinematics(l1: float, l2: float, hand_position_m: Sequence[float]) -> tuple[float, float]:
    """Joint angles (rad) that put the hand of an arm with segments ``l1``, ``l2`` (m) at ``hand_position_m``.

    Of the two postures that reach a point, only the one with a positive elbow angle can lie in the
    joint range (0, pi); raises :class:`UnreachableError` when it does not.
    """
    px, py = hand_position_m
    cos_elbow = (px**2 + py**2 - l1**2 - l2**2) / (2 * l1 * l2)
    if not -1.0 < cos_elbow < 1.0:
        raise UnreachableError(
            f"({px:g}, {py:g}) m is {math.hypot(px, py):.4g} m from the shoulder; "
            f"the arm reaches {abs(l1 - l2):.4g} to {l1 + l2:.4g} m"
        )
    elbow = math.acos(cos_elbow)
    shoulder = math.atan2(py, px) - math.atan2(l2 * math.sin(elbow), l1 + l2 * math.cos(elbow))
    if not JOINT_LOWER_RAD < shoulder < JOINT_UPPER_RAD:
        raise UnreachableError(
            f"({px:g}, {py:g}) m needs a shoulder angle of {shoulder:.4g} rad, outside the joint range (0, pi)"
        )
    return shoulder, elbow


def forward_kinematics(l1: float, l2: float, joints_rad: Sequence[float]) -> tuple[float, float]:
    """The hand position (m) of an arm with segments ``l1``, ``l2`` (m) at joint angles ``joints_rad``
    (shoulder from the x axis, elbow relative to the upper arm)."""
    shoulder, elbow = joints_rad[0], joints_rad[1]
    return (
        l1 * math.cos(shoulder) + l2 * math.cos(shoulder + elbow),
        l1 * math.sin(shoulder) + l2 * math.sin(shoulder + elbow),
    )


def in_joint_range(joints_rad: Sequence[float]) -> bool:
    """Whether every joint angle lies strictly inside (0, pi)."""
    return all(JOINT_LOWER_RAD < q < JOINT_UPPER_RAD for q in joints_rad)
