"""The model interface: a built-in model's CasADi functions at its parameters, whatever its kind.

A model (one module per model in this package, registered in :data:`MODEL_KINDS`) gives its state derivative
``f(x, u, w)`` and the points of its segments, as SX expressions of the model config's numbers; this module
builds from them the functions every stage uses: the dynamics and their Jacobians, the hand position (the
last segment point) and its velocity ``J(q) dq``, the segment points for drawing. The names and sizes come
from the config's :class:`~fittsctl.kinematics.ModelLayout`. The model file's numbers are the functions' last
input, the parameter vector ``p`` (:func:`parameter_values`), so that one NLP and one compiled library serve
every value of them. The functions are built once per process, as SX, for each :func:`model_structure`; calling
one with SX arguments inlines it, so the optimal control problem and the simulator share the same expressions.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import casadi as ca
import numpy as np

from fittsctl.config import AnyModelConfig, SavedModelConfig
from fittsctl.kinematics import N_HAND_AXES, ModelLayout
from fittsctl import model_folder
from fittsctl.models import arm3, arm26, arm26_activation

MODEL_KINDS: dict[str, ModuleType] = {"arm26": arm26, "arm26-activation": arm26_activation, "arm3": arm3}
"""The built-in models by ``kind``: each module has ``state_derivative(values, x, u, w)`` and
``joint_points(skeleton, q)``, ``values`` the model config with SX entries. A ``kind: casadi`` model brings
its functions in its folder (:mod:`fittsctl.model_folder`)."""


def parameter_values(config: AnyModelConfig) -> np.ndarray:
    """Every number of the model config, in the order of :func:`parameter_names`: the arm's parameter vector p."""
    return np.array([value for _, value in _numeric_leaves(config)], dtype=float)


def parameter_names(config: AnyModelConfig) -> tuple[str, ...]:
    """The dotted model keys of p's entries, a list's entries by index (``muscles.max_isometric_force.2``)."""
    return tuple(name for name, _ in _numeric_leaves(config))


def _numeric_leaves(config: AnyModelConfig) -> list[tuple[str, float]]:
    """(dotted key, number) of every number of ``config``, in schema order; of a ``kind: casadi`` model, its
    ``parameters``."""
    if isinstance(config, SavedModelConfig):
        return [(f"parameters.{name}", float(value)) for name, value in config.parameters.items()]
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


def structural_zeros(config: AnyModelConfig) -> tuple[str, ...]:
    """The model keys whose number is 0: structure, not a parameter (a muscle that does not cross a joint, a
    moment arm that does not vary with the angle). They stay 0 in the NLP, so that the terms they cancel cost
    nothing; a model with other zeros is another NLP. A ``kind: casadi`` model's parameters are inputs of its
    functions: none is structural."""
    if isinstance(config, SavedModelConfig):
        return ()
    return tuple(name for name, value in _numeric_leaves(config) if value == 0.0)


def model_structure(config: AnyModelConfig) -> str:
    """What the arm's functions depend on besides the parameter values: its kind, its number of muscles and its
    structural zeros; for a ``kind: casadi`` model, its layout (names, ranges, controls), its parameter names, its
    noise and its function files' contents."""
    if isinstance(config, SavedModelConfig):
        digests = ",".join(f"{role}={digest[:16]}" for role, digest in config.saved_functions().sha256.items())
        return f"casadi:{config.layout!r}:parameters={','.join(config.parameters)}:{config.motor_noise}:{digests}"
    return f"{config.kind}:muscles={len(config.muscles.names)}:zeros={','.join(structural_zeros(config))}"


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

    layout: ModelLayout
    parameter_count: int
    dynamics: ca.Function
    """``(x, u, w, p) -> dx/dt`` (n_states,)."""
    dynamics_jacobians: ca.Function
    """``(x, u, w, p) -> (df/dx (n_states x n_states), df/dw (n_states x n_muscles))``."""
    activation_jacobian: ca.Function
    """``(x, u, w, p) -> df/du`` (n_states x n_muscles)."""
    hand_position: ca.Function
    """``(x, p) -> p_hand`` (2,), m."""
    hand_velocity: ca.Function
    """``(x, p) -> v = J(q) dq`` (2,), m/s."""
    hand_position_jacobian: ca.Function
    """``(x, p) -> dp/dx`` (2 x n_states)."""
    hand_velocity_jacobian: ca.Function
    """``(x, p) -> dv/dx`` (2 x n_states)."""
    joint_points: ca.Function
    """``(x, p) -> points`` (2 x (n_joints + 1)), m: the shoulder, every further joint and the hand."""

    @classmethod
    def build(cls, config: AnyModelConfig) -> ArmFunctions:
        """The functions of an arm with the layout and structural zeros of ``config`` (its other values are not
        used: they are the input p)."""
        layout = config.layout
        joints = layout.n_joints
        x = ca.SX.sym("x", layout.n_states)
        u = ca.SX.sym("u", layout.n_muscles)
        w = ca.SX.sym("w", layout.n_muscles)
        count = len(parameter_names(config))
        p = ca.SX.sym("p", count)
        if isinstance(config, SavedModelConfig):
            functions = config.saved_functions()
            xdot = model_folder.state_derivative(functions, x, u, w, p)
            points = model_folder.joint_points(functions, x[0:joints], p)
        else:
            values = _symbolic(config.model_dump(exclude={"description"}), p, [0])
            equations = MODEL_KINDS[config.kind]
            xdot = equations.state_derivative(values, x, u, w)
            points = equations.joint_points(values["skeleton"], x[0:joints])
        position = points[:, -1]
        velocity = ca.jtimes(position, x[0:joints], x[joints:2 * joints])
        state_inputs, state_names = [x, u, w, p], ["x", "u", "w", "p"]
        return cls(
            layout=layout,
            parameter_count=count,
            dynamics=ca.Function("dynamics", state_inputs, [xdot], state_names, ["xdot"]),
            dynamics_jacobians=ca.Function("dynamics_jacobians", state_inputs, [ca.jacobian(xdot, x), ca.jacobian(xdot, w)],
                                           state_names, ["dfdx", "dfdw"]),
            activation_jacobian=ca.Function("activation_jacobian", state_inputs, [ca.jacobian(xdot, u)], state_names, ["dfdu"]),
            hand_position=ca.Function("hand_position", [x, p], [position], ["x", "p"], ["p_hand"]),
            hand_velocity=ca.Function("hand_velocity", [x, p], [velocity], ["x", "p"], ["v"]),
            hand_position_jacobian=ca.Function("hand_position_jacobian", [x, p], [ca.jacobian(position, x)], ["x", "p"], ["H"]),
            hand_velocity_jacobian=ca.Function("hand_velocity_jacobian", [x, p], [ca.jacobian(velocity, x)], ["x", "p"], ["V"]),
            joint_points=ca.Function("joint_points", [x, p], [points], ["x", "p"], ["points"]),
        )


_functions: dict[str, ArmFunctions] = {}
"""The process's :class:`ArmFunctions`, one per :func:`model_structure`."""


def arm_functions(config: AnyModelConfig) -> ArmFunctions:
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

    config: AnyModelConfig
    functions: ArmFunctions
    parameters: ca.DM | ca.SX
    """p: the values of :func:`parameter_values`, or the NLP's parameter symbol of the same size."""

    @classmethod
    def build(cls, config: AnyModelConfig) -> ArmModel:
        """The arm of ``config``, with its parameter values."""
        return cls(config, arm_functions(config), ca.DM(parameter_values(config)))

    @property
    def layout(self) -> ModelLayout:
        """The model's names and sizes."""
        return self.functions.layout

    def at(self, parameters: ca.SX) -> ArmModel:
        """This arm with its parameters replaced by ``parameters`` (an NLP's parameter symbol)."""
        return ArmModel(self.config, self.functions, parameters)

    def dynamics(self, x, u, w):
        """``f(x, u, w)``: dx/dt (n_states,)."""
        return self.functions.dynamics(x, u, w, self.parameters)

    def dynamics_jacobians(self, x, u, w):
        """``(df/dx, df/dw)``: (n_states x n_states), (n_states x n_muscles)."""
        return self.functions.dynamics_jacobians(x, u, w, self.parameters)

    def activation_jacobian(self, x, u, w):
        """``df/du`` (n_states x n_muscles): how a change of the commands moves the state derivative (the feedback plan's B)."""
        return self.functions.activation_jacobian(x, u, w, self.parameters)

    def hand_position(self, x):
        """``p`` (2,), m."""
        return self.functions.hand_position(x, self.parameters)

    def hand_velocity(self, x):
        """``v = J(q) dq`` (2,), m/s."""
        return self.functions.hand_velocity(x, self.parameters)

    def hand_positions(self, states: np.ndarray) -> np.ndarray:
        """The hand positions (K, 2), m, of the states ``states`` (K, n_states), in one mapped call."""
        return np.array(self.functions.hand_position.map(len(states))(np.asarray(states).T, self.parameters)).T

    def hand_position_jacobian(self, x):
        """``dp/dx`` (2 x n_states): the position Jacobian ``J(q)`` padded with zeros for the other states."""
        return self.functions.hand_position_jacobian(x, self.parameters)

    def hand_velocity_jacobian(self, x):
        """``dv/dx`` (2 x n_states)."""
        return self.functions.hand_velocity_jacobian(x, self.parameters)

    def segment_points(self, states: np.ndarray) -> np.ndarray:
        """The shoulder, every further joint and the hand (K, n_joints + 1, 2), m, of the states (K, n_states)."""
        states = np.asarray(states)
        mapped = np.array(self.functions.joint_points.map(len(states))(states.T, self.parameters))
        return mapped.reshape(N_HAND_AXES, len(states), -1).transpose(1, 2, 0)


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
        """The hand trajectory of ``state`` (K, n_states) and, given state covariances (K, n_states, n_states), its
        position covariance."""
        points = state.shape[0]
        position = model.hand_positions(state)
        velocity = np.array(model.functions.hand_velocity.map(points)(state.T, model.parameters)).T
        position_covariance = None
        if covariance is not None:
            # the mapped (2 x n) Jacobians come side by side: (2, n points) -> (points, 2, n)
            mapped = np.array(model.functions.hand_position_jacobian.map(points)(state.T, model.parameters))
            jacobians = mapped.reshape(N_HAND_AXES, points, model.layout.n_states).transpose(1, 0, 2)
            position_covariance = jacobians @ covariance @ jacobians.transpose(0, 2, 1)
        return cls(position, velocity, position_covariance)
