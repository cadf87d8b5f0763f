"""The 2-joint, 6-muscle planar arm of docs/MODEL.md as CasADi functions.

State ``x = [q_s, q_e, dq_s, dq_e]`` (rad, rad/s), activations ``u`` (6, dimensionless, in the muscle
order of docs/MODEL.md) and relative motor noise ``w`` (6): the muscles receive ``u + u * w``. The model
file's numbers are the functions' last input, the parameter vector ``p`` (:func:`parameter_values`), so that
one NLP and one compiled library serve every value of them. The functions are built once per process, as SX,
for each :func:`model_structure`; calling one with SX arguments inlines it, so the optimal control problem and
the simulator share the same expressions.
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


MODEL_KIND = "arm26"
"""The built-in arm's name: what a compiled library and a built NLP are for (never the parameter values)."""


def parameter_values(config: ArmModelConfig) -> np.ndarray:
    """Every number of the model config, in the order of :func:`parameter_names`: the arm's parameter vector p."""
    return np.array([value for _, value in _numeric_leaves(config)], dtype=float)


def parameter_names(config: ArmModelConfig) -> tuple[str, ...]:
    """The dotted model keys of p's entries, a list's entries by index (``muscles.max_isometric_force.2``)."""
    return tuple(name for name, _ in _numeric_leaves(config))


def _numeric_leaves(config: ArmModelConfig) -> list[tuple[str, float]]:
    """(dotted key, number) of every number of ``config``, in schema order."""
    leaves: list[tuple[str, float]] = []

    def walk(data, prefix: str) -> None:
        if isinstance(data, dict):
            for key, value in data.items():
                walk(value, f"{prefix}{key}.")
        elif isinstance(data, (list, tuple)):
            for index, value in enumerate(data):
                walk(value, f"{prefix}{index}.")
        elif isinstance(data, (int, float)) and not isinstance(data, bool):
            leaves.append((prefix[:-1], float(data)))

    walk(config.model_dump(exclude={"description"}), "")
    return leaves


def structural_zeros(config: ArmModelConfig) -> tuple[str, ...]:
    """The model keys whose number is 0: structure, not a parameter (a muscle that does not cross a joint, a
    moment arm that does not vary with the angle). They stay 0 in the NLP, so that the terms they cancel cost
    nothing; a model with other zeros is another NLP."""
    return tuple(name for name, value in _numeric_leaves(config) if value == 0.0)


def model_structure(config: ArmModelConfig) -> str:
    """What the arm's functions depend on besides the parameter values: its kind and its structural zeros."""
    return f"{MODEL_KIND}:zeros={','.join(structural_zeros(config))}"


def _symbolic(data, symbols: ca.SX, offset: list[int]):
    """``data`` (the dumped config) with every number replaced by the next entry of ``symbols``, but a zero,
    which stays 0 (:func:`structural_zeros`)."""
    if isinstance(data, dict):
        return {key: _symbolic(value, symbols, offset) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [_symbolic(value, symbols, offset) for value in data]
    if isinstance(data, (int, float)) and not isinstance(data, bool):
        offset[0] += 1
        return 0.0 if data == 0 else symbols[offset[0] - 1]
    return data


@dataclass(frozen=True)
class ArmFunctions:
    """The arm's CasADi functions with its parameter vector p as their last input, built once per process and
    model structure: one NLP and one compiled library serve every value of p."""

    parameter_count: int
    dynamics: ca.Function
    """``(x, u, w, p) -> dx/dt`` (4,)."""
    dynamics_jacobians: ca.Function
    """``(x, u, w, p) -> (df/dx (4x4), df/dw (4x6))``."""
    activation_jacobian: ca.Function
    """``(x, u, w, p) -> df/du`` (4x6)."""
    hand_position: ca.Function
    """``(x, p) -> p_hand`` (2,), m."""
    hand_velocity: ca.Function
    """``(x, p) -> v = J(q) dq`` (2,), m/s."""
    hand_position_jacobian: ca.Function
    """``(x, p) -> dp/dx`` (2x4)."""
    hand_velocity_jacobian: ca.Function
    """``(x, p) -> dv/dx`` (2x4)."""

    @classmethod
    def build(cls, config: ArmModelConfig) -> ArmFunctions:
        """The functions of an arm with the layout and structural zeros of ``config`` (its other values are not
        used: they are the input p)."""
        x = ca.SX.sym("x", N_STATES)
        u = ca.SX.sym("u", N_MUSCLES)
        w = ca.SX.sym("w", N_MUSCLES)
        count = len(parameter_names(config))
        p = ca.SX.sym("p", count)
        values = _symbolic(config.model_dump(exclude={"description"}), p, [0])
        xdot = _state_derivative(values["skeleton"], values["muscles"], x, u, w)
        position = _hand_position(values["skeleton"], x[0:N_JOINTS])
        velocity = ca.jtimes(position, x[0:N_JOINTS], x[N_JOINTS:N_STATES])
        state_inputs, state_names = [x, u, w, p], ["x", "u", "w", "p"]
        return cls(
            parameter_count=count,
            dynamics=ca.Function("dynamics", state_inputs, [xdot], state_names, ["xdot"]),
            dynamics_jacobians=ca.Function("dynamics_jacobians", state_inputs, [ca.jacobian(xdot, x), ca.jacobian(xdot, w)],
                                           state_names, ["dfdx", "dfdw"]),
            activation_jacobian=ca.Function("activation_jacobian", state_inputs, [ca.jacobian(xdot, u)], state_names, ["dfdu"]),
            hand_position=ca.Function("hand_position", [x, p], [position], ["x", "p"], ["p_hand"]),
            hand_velocity=ca.Function("hand_velocity", [x, p], [velocity], ["x", "p"], ["v"]),
            hand_position_jacobian=ca.Function("hand_position_jacobian", [x, p], [ca.jacobian(position, x)], ["x", "p"], ["H"]),
            hand_velocity_jacobian=ca.Function("hand_velocity_jacobian", [x, p], [ca.jacobian(velocity, x)], ["x", "p"], ["V"]),
        )


_functions: dict[str, ArmFunctions] = {}
"""The process's :class:`ArmFunctions`, one per :func:`model_structure`."""


def arm_functions(config: ArmModelConfig) -> ArmFunctions:
    """The functions of ``config``'s arm, built once per model structure in this process."""
    structure = model_structure(config)
    if structure not in _functions:
        _functions[structure] = ArmFunctions.build(config)
    return _functions[structure]


@dataclass(frozen=True)
class ArmModel:
    """One arm: its functions at its parameters, numeric values (:meth:`build`) or the symbol of an NLP's
    parameter (:meth:`at`). Calling a function with SX arguments inlines it, so the optimal control problem
    and the simulator share the same expressions."""

    config: ArmModelConfig
    functions: ArmFunctions
    parameters: ca.DM | ca.SX
    """p: the values of :func:`parameter_values`, or the NLP's parameter symbol of the same size."""

    @classmethod
    def build(cls, config: ArmModelConfig) -> ArmModel:
        """The arm of ``config``, with its parameter values."""
        return cls(config, arm_functions(config), ca.DM(parameter_values(config)))

    def at(self, parameters: ca.SX) -> ArmModel:
        """This arm with its parameters replaced by ``parameters`` (an NLP's parameter symbol)."""
        return ArmModel(self.config, self.functions, parameters)

    def dynamics(self, x, u, w):
        """``f(x, u, w)``: dx/dt (4,)."""
        return self.functions.dynamics(x, u, w, self.parameters)

    def dynamics_jacobians(self, x, u, w):
        """``(df/dx (4x4), df/dw (4x6))``."""
        return self.functions.dynamics_jacobians(x, u, w, self.parameters)

    def activation_jacobian(self, x, u, w):
        """``df/du`` (4x6): how a change of the commands moves the state derivative (the feedback plan's B)."""
        return self.functions.activation_jacobian(x, u, w, self.parameters)

    def hand_position(self, x):
        """``p`` (2,), m."""
        return self.functions.hand_position(x, self.parameters)

    def hand_velocity(self, x):
        """``v = J(q) dq`` (2,), m/s."""
        return self.functions.hand_velocity(x, self.parameters)

    def hand_positions(self, states: np.ndarray) -> np.ndarray:
        """The hand positions (K, 2), m, of the states ``states`` (K, 4), in one mapped call."""
        return np.array(self.functions.hand_position.map(len(states))(np.asarray(states).T, self.parameters)).T

    def hand_position_jacobian(self, x):
        """``dp/dx`` (2x4): the position Jacobian ``J(q)`` padded with zeros for the velocities."""
        return self.functions.hand_position_jacobian(x, self.parameters)

    def hand_velocity_jacobian(self, x):
        """``dv/dx`` (2x4)."""
        return self.functions.hand_velocity_jacobian(x, self.parameters)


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
        position = model.hand_positions(state)
        velocity = np.array(model.functions.hand_velocity.map(points)(state.T, model.parameters)).T
        position_covariance = None
        if covariance is not None:
            # the mapped (2 x 4) Jacobians come side by side: (2, 4 points) -> (points, 2, 4)
            mapped = np.array(model.functions.hand_position_jacobian.map(points)(state.T, model.parameters))
            jacobians = mapped.reshape(N_HAND_AXES, points, N_STATES).transpose(1, 0, 2)
            position_covariance = jacobians @ covariance @ jacobians.transpose(0, 2, 1)
        return cls(position, velocity, position_covariance)


def _hand_position(skeleton: dict, q: ca.SX) -> ca.SX:
    l1, l2 = skeleton["l1"], skeleton["l2"]
    return ca.vertcat(
        l1 * ca.cos(q[0]) + l2 * ca.cos(q[0] + q[1]),
        l1 * ca.sin(q[0]) + l2 * ca.sin(q[0] + q[1]),
    )


def _column(values: list) -> ca.SX:
    return ca.vertcat(*values)


def _state_derivative(skeleton: dict, muscles: dict, x: ca.SX, u: ca.SX, w: ca.SX) -> ca.SX:
    """``f(x, u, w)`` of docs/MODEL.md: skeleton dynamics driven by Hill-type muscle forces; ``skeleton`` and
    ``muscles`` are the model config's sections with SX entries (the parameters)."""
    q_s, q_e, dq_s, dq_e = x[0], x[1], x[2], x[3]
    excitation = u + u * w

    arms = muscles["moment_arm"]["rows"]
    a_s, b_s, c_s, a_e, b_e, c_e = (_column([row[k] for row in arms]) for k in range(6))
    fiber = muscles["fiber_length"]["rows"]
    base_length, length_gain = _column([row[0] for row in fiber]), _column([row[1] for row in fiber])
    max_force = _column(muscles["max_isometric_force"])

    shoulder_arm = a_s + b_s * ca.cos(c_s * q_s)
    elbow_arm = a_e + b_e * ca.cos(c_e * q_e)
    length = (
        a_s * q_s + b_s * ca.sin(c_s * q_s) / c_s + a_e * q_e + b_e * ca.sin(c_e * q_e) / c_e
    ) * length_gain + base_length
    velocity = length_gain * (
        a_s * dq_s + b_s * ca.cos(c_s * q_s) * dq_s + a_e * dq_e + b_e * ca.cos(c_e * q_e) * dq_e
    )
    velocity_normalized = velocity / muscles["max_contraction_velocity"]

    force_length_coefficients = muscles["force_length"]
    gaussians = (force_length_coefficients[0:4], force_length_coefficients[4:8], THIRD_FORCE_LENGTH_GAUSSIAN)
    force_length = sum(
        b1 * ca.exp(-0.5 * (length - b2) ** 2 / (b3 + b4 * length) ** 2) for b1, b2, b3, b4 in gaussians
    )
    e1, e2, e3, e4 = muscles["force_velocity"]
    shifted = e2 * velocity_normalized + e3
    force_velocity = e1 * ca.log(shifted + ca.sqrt(shifted**2 + 1)) + e4
    passive = muscles["passive_force_length"]
    force_passive = (ca.exp(passive["kpe"] * (length - 1) / passive["e0"]) - 1 - passive["p1"]) / passive["p2"]

    force = excitation * max_force * force_length * force_velocity + max_force * (
        force_passive + muscles["damping"] * velocity_normalized
    )
    torque = ca.vertcat(ca.dot(shoulder_arm, force), ca.dot(elbow_arm, force))

    m2, l1, lc2, inertia_1, inertia_2 = skeleton["m2"], skeleton["l1"], skeleton["lc2"], skeleton["I1"], skeleton["I2"]
    a1 = inertia_1 + inertia_2 + m2 * l1**2
    a2 = m2 * l1 * lc2
    a3 = inertia_2
    mass_shoulder = a1 + 2 * a2 * ca.cos(q_e)
    mass_coupling = a3 + a2 * ca.cos(q_e)
    mass_determinant = mass_shoulder * a3 - mass_coupling**2
    coriolis = a2 * ca.sin(q_e) * ca.vertcat(-dq_e * (2 * dq_s + dq_e), dq_s**2)
    friction_matrix = ca.vertcat(*[ca.horzcat(*row) for row in skeleton["joint_friction"]])
    friction = friction_matrix @ ca.vertcat(dq_s, dq_e)
    net_torque = torque - coriolis - friction
    acceleration = ca.vertcat(
        a3 * net_torque[0] - mass_coupling * net_torque[1],
        -mass_coupling * net_torque[0] + mass_shoulder * net_torque[1],
    ) / mass_determinant
    return ca.vertcat(dq_s, dq_e, acceleration)
