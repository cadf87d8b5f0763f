"""What ``fittsctl model check`` reports of a model: its sizes and names, whether its dynamics are finite and
can hold it at rest, what each muscle does, where its hand is, and what will not work with it."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fittsctl.config import AnyModelConfig, SavedModelConfig
from fittsctl.models.arm import ArmModel, parameter_names
from fittsctl.ocp.transcription import ACTIVATION_MAX, ACTIVATION_MIN

PROBE_COMMAND = 0.05
"""The command (activation or excitation) of every muscle at which f is evaluated for the finiteness check."""


@dataclass(frozen=True)
class ModelInspection:
    layout_text: dict[str, str]
    """Joints, muscles, states and controls, as lines to print."""
    parameters: int
    posture_rad: tuple[float, ...]
    """The posture checked: the middle of every joint's range."""
    finite: bool
    """f at that posture, at rest, with every command at :data:`PROBE_COMMAND`, is finite."""
    rest_solved: bool
    """Commands in [0.001, 1] (and internal states) hold that posture at rest, f = 0, as a plan's start needs."""
    rest_commands: tuple[float, ...]
    acceleration_per_command: np.ndarray
    """(n_muscles, n_joints): d(joint acceleration)/d(command) at rest there (rad/s^2 per unit; through the
    activations for excitation controls): what each muscle does, its inertial coupling included."""
    hand_at_zero_m: tuple[float, float]
    limits: list[str] = field(default_factory=list)
    """What will not work with this model."""

    @property
    def problems(self) -> list[str]:
        return [text for ok, text in ((self.finite, "f is not finite at the posture checked"),
                                      (self.rest_solved, "no commands in [0.001, 1] hold the posture at rest")) if not ok]


def inspect_model(config: AnyModelConfig) -> ModelInspection:
    model = ArmModel.build(config)
    layout = model.layout
    joints, states = layout.n_joints, layout.n_states
    posture = tuple((low + high) / 2 for low, high in zip(layout.joint_lower_rad, layout.joint_upper_rad))
    rest = np.zeros(states)
    rest[:joints] = posture
    zero_noise = np.zeros(layout.n_muscles)
    probe = np.array(model.dynamics(rest, np.full(layout.n_muscles, PROBE_COMMAND), zero_noise)).ravel()

    # at rest: commands (and the internal states) with f = 0, the least effort, as a plan's start-at-rest constraint
    commands, internal = ca.SX.sym("u", layout.n_muscles), ca.SX.sym("z", states - 2 * joints)
    state = ca.vertcat(ca.DM(rest[: 2 * joints]), internal)
    solver = ca.nlpsol("rest", "ipopt", {"x": ca.vertcat(commands, internal), "f": ca.sumsqr(commands),
                                         "g": model.dynamics(state, commands, zero_noise)},
                       {"ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10}, "print_time": False})
    count = layout.n_muscles
    bounds = (np.r_[np.full(count, ACTIVATION_MIN), np.full(states - 2 * joints, -np.inf)],
              np.r_[np.full(count, ACTIVATION_MAX), np.full(states - 2 * joints, np.inf)])
    start = np.r_[np.full(count, PROBE_COMMAND), np.full(states - 2 * joints, PROBE_COMMAND)]
    result = solver(x0=start, lbx=bounds[0], ubx=bounds[1], lbg=0, ubg=0)
    solution = np.array(result["x"]).ravel()
    rest_solved = bool(solver.stats()["success"]) and float(ca.norm_inf(result["g"])) < 1e-8

    # what each muscle does: the joint accelerations per unit command (per unit activation for excitation controls)
    at_rest = np.r_[rest[: 2 * joints], solution[count:]]
    x, u = ca.SX.sym("x", states), ca.SX.sym("u", count)
    acceleration = model.dynamics(x, u, zero_noise)[joints: 2 * joints]
    if layout.control == "excitation" and states - 2 * joints == count:
        effect = ca.Function("effect", [x, u], [ca.jacobian(acceleration, x[2 * joints:])])
    else:
        effect = ca.Function("effect", [x, u], [ca.jacobian(acceleration, u)])
    per_command = np.array(effect(at_rest, solution[:count])).T

    limits = []
    if isinstance(config, SavedModelConfig) and config.functions.segment_points is None:
        limits.append("no segment points (functions.segment_points): fittsctl animate cannot draw the arm")
    return ModelInspection(
        layout_text={
            "joints": ", ".join(f"{name} ({low:.4g} to {high:.4g} rad)" for name, low, high
                                in zip(layout.joint_names, layout.joint_lower_rad, layout.joint_upper_rad)),
            "muscles": ", ".join(layout.muscle_names),
            "states": ", ".join(f"{name} ({unit})" for name, unit in zip(layout.state_names, layout.state_units)),
            "controls": f"{count} {layout.control}s in [{ACTIVATION_MIN:g}, {ACTIVATION_MAX:g}]",
        },
        parameters=len(parameter_names(config)),
        posture_rad=posture,
        finite=bool(np.all(np.isfinite(probe))),
        rest_solved=rest_solved,
        rest_commands=tuple(float(value) for value in solution[:count]),
        acceleration_per_command=per_command,
        hand_at_zero_m=tuple(float(value) for value in np.array(model.hand_position(np.zeros(states))).ravel()),
        limits=limits,
    )
