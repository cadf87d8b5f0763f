"""The 2-joint, 6-muscle planar arm of docs/MODEL.md as CasADi functions.

State ``x = [q_s, q_e, dq_s, dq_e]`` (rad, rad/s), activations ``u`` (6, dimensionless, in the muscle
order of docs/MODEL.md) and relative motor noise ``w`` (6): the muscles receive ``u + u * w``.
Every function is built once, as SX, when an :class:`ArmModel` is made; calling one with SX arguments
inlines it, so the optimal control problem and the simulator share the same expressions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fittsctl.config import ArmModelConfig
from fittsctl.kinematics import N_HAND_AXES, N_JOINTS, N_MUSCLES, N_STATES

# docs/MODEL.md: the third Gaussian of the active force-length curve is fixed, not a published parameter.
THIRD_FORCE_LENGTH_GAUSSIAN = (0.1, 1.0, 0.5 * math.sqrt(0.5), 0.0)


@dataclass(frozen=True)
class ArmModel:
    """CasADi functions of one arm: dynamics, its Jacobians and the hand kinematics."""

    config: ArmModelConfig
    dynamics: ca.Function
    """``(x, u, w) -> dx/dt`` (4,)."""
    dynamics_jacobians: ca.Function
    """``(x, u, w) -> (df/dx (4x4), df/dw (4x6))``."""
    activation_jacobian: ca.Function
    """``(x, u, w) -> df/du`` (4x6): how a change of the commands moves the state derivative (the feedback plan's B)."""
    hand_position: ca.Function
    """``x -> p`` (2,), m."""
    hand_velocity: ca.Function
    """``x -> v = J(q) dq`` (2,), m/s."""
    hand_position_jacobian: ca.Function
    """``x -> dp/dx`` (2x4): the position Jacobian ``J(q)`` padded with zeros for the velocities."""
    hand_velocity_jacobian: ca.Function
    """``x -> dv/dx`` (2x4)."""

    @classmethod
    def build(cls, config: ArmModelConfig) -> ArmModel:
        x = ca.SX.sym("x", N_STATES)
        u = ca.SX.sym("u", N_MUSCLES)
        w = ca.SX.sym("w", N_MUSCLES)
        xdot = _state_derivative(config, x, u, w)
        position = _hand_position(config, x[0:N_JOINTS])
        velocity = ca.jtimes(position, x[0:N_JOINTS], x[N_JOINTS:N_STATES])
        return cls(
            config=config,
            dynamics=ca.Function("dynamics", [x, u, w], [xdot], ["x", "u", "w"], ["xdot"]),
            dynamics_jacobians=ca.Function(
                "dynamics_jacobians",
                [x, u, w],
                [ca.jacobian(xdot, x), ca.jacobian(xdot, w)],
                ["x", "u", "w"],
                ["dfdx", "dfdw"],
            ),
            activation_jacobian=ca.Function(
                "activation_jacobian", [x, u, w], [ca.jacobian(xdot, u)], ["x", "u", "w"], ["dfdu"]
            ),
            hand_position=ca.Function("hand_position", [x], [position], ["x"], ["p"]),
            hand_velocity=ca.Function("hand_velocity", [x], [velocity], ["x"], ["v"]),
            hand_position_jacobian=ca.Function(
                "hand_position_jacobian", [x], [ca.jacobian(position, x)], ["x"], ["H"]
            ),
            hand_velocity_jacobian=ca.Function(
                "hand_velocity_jacobian", [x], [ca.jacobian(velocity, x)], ["x"], ["V"]
            ),
        )


@dataclass(frozen=True)
class HandTrajectory:
    """Hand quantities along a state trajectory of K points."""

    position: np.ndarray
    """(K, 2), m."""
    velocity: np.ndarray
    """(K, 2), m/s."""
    position_covariance: np.ndarray | None
    """(K, 2, 2), m^2: ``H P H^T`` with ``H = dp/dx``; ``None`` without state covariances."""

    @classmethod
    def of(cls, model: ArmModel, state: np.ndarray, covariance: np.ndarray | None = None) -> HandTrajectory:
        """The hand trajectory of ``state`` (K, 4) and, given state covariances (K, 4, 4), its position covariance."""
        points = state.shape[0]
        position = np.array(model.hand_position.map(points)(state.T)).T
        velocity = np.array(model.hand_velocity.map(points)(state.T)).T
        position_covariance = None
        if covariance is not None:
            # the mapped (2 x 4) Jacobians come side by side: (2, 4 points) -> (points, 2, 4)
            mapped = np.array(model.hand_position_jacobian.map(points)(state.T))
            jacobians = mapped.reshape(N_HAND_AXES, points, N_STATES).transpose(1, 0, 2)
            position_covariance = jacobians @ covariance @ jacobians.transpose(0, 2, 1)
        return cls(position, velocity, position_covariance)


def _hand_position(config: ArmModelConfig, q: ca.SX) -> ca.SX:
    l1, l2 = config.skeleton.l1, config.skeleton.l2
    return ca.vertcat(
        l1 * ca.cos(q[0]) + l2 * ca.cos(q[0] + q[1]),
        l1 * ca.sin(q[0]) + l2 * ca.sin(q[0] + q[1]),
    )


def _state_derivative(config: ArmModelConfig, x: ca.SX, u: ca.SX, w: ca.SX) -> ca.SX:
    """``f(x, u, w)`` of docs/MODEL.md: skeleton dynamics driven by Hill-type muscle forces."""
    skeleton, muscles = config.skeleton, config.muscles
    q_s, q_e, dq_s, dq_e = x[0], x[1], x[2], x[3]
    excitation = u + u * w

    arms = ca.DM(muscles.moment_arm.rows)
    a_s, b_s, c_s, a_e, b_e, c_e = (arms[:, k] for k in range(6))
    fiber = ca.DM(muscles.fiber_length.rows)
    base_length, length_gain = fiber[:, 0], fiber[:, 1]
    max_force = ca.DM(muscles.max_isometric_force)

    shoulder_arm = a_s + b_s * ca.cos(c_s * q_s)
    elbow_arm = a_e + b_e * ca.cos(c_e * q_e)
    length = (
        a_s * q_s + b_s * ca.sin(c_s * q_s) / c_s + a_e * q_e + b_e * ca.sin(c_e * q_e) / c_e
    ) * length_gain + base_length
    velocity = length_gain * (
        a_s * dq_s + b_s * ca.cos(c_s * q_s) * dq_s + a_e * dq_e + b_e * ca.cos(c_e * q_e) * dq_e
    )
    velocity_normalized = velocity / muscles.max_contraction_velocity

    gaussians = (muscles.force_length[0:4], muscles.force_length[4:8], THIRD_FORCE_LENGTH_GAUSSIAN)
    force_length = sum(
        b1 * ca.exp(-0.5 * (length - b2) ** 2 / (b3 + b4 * length) ** 2) for b1, b2, b3, b4 in gaussians
    )
    e1, e2, e3, e4 = muscles.force_velocity
    shifted = e2 * velocity_normalized + e3
    force_velocity = e1 * ca.log(shifted + ca.sqrt(shifted**2 + 1)) + e4
    passive = muscles.passive_force_length
    force_passive = (ca.exp(passive.kpe * (length - 1) / passive.e0) - 1 - passive.p1) / passive.p2

    force = excitation * max_force * force_length * force_velocity + max_force * (
        force_passive + muscles.damping * velocity_normalized
    )
    torque = ca.vertcat(ca.dot(shoulder_arm, force), ca.dot(elbow_arm, force))

    a1 = skeleton.I1 + skeleton.I2 + skeleton.m2 * skeleton.l1**2
    a2 = skeleton.m2 * skeleton.l1 * skeleton.lc2
    a3 = skeleton.I2
    mass_shoulder = a1 + 2 * a2 * ca.cos(q_e)
    mass_coupling = a3 + a2 * ca.cos(q_e)
    mass_determinant = mass_shoulder * a3 - mass_coupling**2
    coriolis = a2 * ca.sin(q_e) * ca.vertcat(-dq_e * (2 * dq_s + dq_e), dq_s**2)
    friction = ca.DM(skeleton.joint_friction) @ ca.vertcat(dq_s, dq_e)
    net_torque = torque - coriolis - friction
    acceleration = ca.vertcat(
        a3 * net_torque[0] - mass_coupling * net_torque[1],
        -mass_coupling * net_torque[0] + mass_shoulder * net_torque[1],
    ) / mass_determinant
    return ca.vertcat(dq_s, dq_e, acceleration)
