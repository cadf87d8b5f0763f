"""A biorbd model (``.bioMod``) as a model folder (``fittsctl model import-biomod``; docs/MODELS.md).

The dynamics are biorbd's own: the muscles' joint torques (``muscularJointTorque``, from the activations, or
from the activation states whose rates are biorbd's ``activationDot`` when the controls are excitations),
then the forward dynamics (``ForwardDynamics``); nothing is added but what an option asks for (viscous joint
damping, a parameter of the folder). The hand is a marker of the file; the segment points are the origins of
the segments that carry the joints, then the hand. Everything is expanded to SX. biorbd-casadi (the
``biorbd`` extra) is imported only here.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from fittsctl.errors import ConfigError

INSTALL_HINT = 'pip install "fittsctl[biorbd]" (biorbd-casadi; it brings casadi 3.8.1, which fittsctl supports)'
PLANAR_TOLERANCE = 1e-9
"""How far out of the x-y plane (m) the hand and the joints may move over the random postures checked."""


@dataclass(frozen=True)
class ImportedModel:
    """The functions of a model folder and its ``model.yaml`` (a mapping), ready to be written."""

    functions: dict[str, ca.Function]
    """By file name."""
    model: dict


def _biorbd(source: str):
    try:
        import biorbd_casadi
    except ImportError:
        raise ConfigError(source, f"importing a .bioMod needs biorbd-casadi: {INSTALL_HINT}") from None
    return biorbd_casadi


def _names(strings) -> list[str]:
    return [entry.to_string() for entry in strings]


def import_biomod(path: Path, hand_marker: str, control: str = "activation", joint_damping: float | None = None) -> ImportedModel:
    """The model folder of the ``.bioMod`` at ``path`` with the hand at marker ``hand_marker``; ``control``
    ``activation`` or ``excitation``; ``joint_damping`` (N m s/rad) adds ``-d dq`` to the joint torques."""
    biorbd = _biorbd(str(path))
    source = str(path)
    if not path.is_file():
        raise ConfigError(source, "file not found")
    try:
        model = biorbd.Model(str(path))
    except RuntimeError as error:
        raise ConfigError(source, f"biorbd cannot read it ({str(error).strip().splitlines()[-1]})") from None
    joints, muscles = model.nbQ(), model.nbMuscles()
    markers = _names(model.markerNames())
    if hand_marker not in markers:
        raise ConfigError("--hand-marker", f"{hand_marker!r} is no marker of {source} (markers: {', '.join(markers) or 'none'})")
    if muscles == 0:
        raise ConfigError(source, "has no muscles; fittsctl's controls are muscle commands")
    if model.nbQ() != model.nbQdot():
        raise ConfigError(source, "has quaternion joints (nbQ != nbQdot); a planar arm has rotations about z only")

    q, qdot = ca.MX.sym("q", joints), ca.MX.sym("qdot", joints)
    commands = ca.MX.sym("u", muscles)
    activations = ca.MX.sym("a", muscles) if control == "excitation" else commands
    states = model.stateSet()
    for index in range(muscles):
        states[index].setActivation(activations[index])
        if control == "excitation":
            states[index].setExcitation(commands[index])
    torque = model.muscularJointTorque(states, q, qdot).to_mx()
    inputs, names = [ca.vertcat(q, qdot, activations) if control == "excitation" else ca.vertcat(q, qdot), commands], ["x", "u"]
    parameters = {}
    if joint_damping is not None:
        damping = ca.MX.sym("joint_damping")
        torque = torque - damping * qdot
        inputs.append(damping)
        names.append("joint_damping")
        parameters["joint_damping"] = float(joint_damping)
    acceleration = model.ForwardDynamics(q, qdot, torque).to_mx()
    rates = [qdot, acceleration]
    if control == "excitation":
        rates.append(model.activationDot(states).to_mx())
    # the state x is one input: rebuild the expressions on it
    x = ca.MX.sym("x", 2 * joints + (muscles if control == "excitation" else 0))
    leading = [x[0:joints], x[joints:2 * joints]] + ([x[2 * joints:]] if control == "excitation" else [])
    originals = [q, qdot] + ([activations] if control == "excitation" else [])
    xdot = ca.substitute([ca.vertcat(*rates)], originals, leading)[0]
    dynamics = ca.Function("dynamics", [x, commands, *inputs[2:]], [xdot], names, ["xdot"]).expand()

    hand_index = markers.index(hand_marker)
    hand_3d = model.marker(q, hand_index).to_mx()
    origins = [model.globalJCS(q, segment).trans().to_mx() for segment in _joint_segments(model)]
    points_3d = ca.horzcat(*origins[:1], *origins[1:], hand_3d)
    planar = ca.Function("planar", [q], [ca.vertcat(hand_3d[2], ca.vec(points_3d[2, :]))]).expand()
    low, high = _ranges(model)
    rng = np.random.default_rng(0)
    for _ in range(8):
        posture = rng.uniform(low, high)
        out_of_plane = np.array(planar(posture)).ravel()
        if np.ptp(out_of_plane) > PLANAR_TOLERANCE:
            raise ConfigError(source, "is not a planar arm: its hand or joints move out of the x-y plane "
                                      f"({np.ptp(out_of_plane):.3g} m over random postures); fittsctl's arms move in the plane")
    hand = ca.Function("hand_position", [q], [hand_3d[0:2]], ["q"], ["hand"]).expand()
    points = ca.Function("segment_points", [q], [points_3d[0:2, :]], ["q"], ["points"]).expand()

    muscle_names = _names(model.muscleNames())
    joint_names = _joint_names(model)
    yaml_model = {
        "kind": "casadi",
        "description": f"Imported from {path.name} by fittsctl model import-biomod (hand: marker {hand_marker}; "
                       f"controls: {control}s{'; joint damping added' if joint_damping is not None else ''}).",
        "functions": {"dynamics": "dynamics.casadi", "hand_position": "hand_position.casadi", "segment_points": "segment_points.casadi"},
        "joints": {"names": joint_names, "lower_rad": [float(value) for value in low], "upper_rad": [float(value) for value in high]},
        "muscles": {"names": muscle_names},
        "control": control,
        "parameters": parameters,
        "casadi_version": ca.__version__,
        "source": {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "tool": f"biorbd-casadi {_version(biorbd)}"},
    }
    if control == "excitation":
        yaml_model["internal_states"] = {"names": [f"{name}_activation" for name in muscle_names], "units": ["1"] * muscles}
    functions = {"dynamics.casadi": dynamics, "hand_position.casadi": hand, "segment_points.casadi": points}
    return ImportedModel(functions, yaml_model)


def _version(biorbd) -> str:
    return getattr(biorbd, "__version__", "unknown")


def _joint_segments(model) -> list[int]:
    """The indices of the segments that carry degrees of freedom, in the order of q."""
    return [index for index in range(model.nbSegment()) if model.segment(index).nbDof() > 0]


def _joint_names(model) -> list[str]:
    names = []
    for segment in _joint_segments(model):
        name = model.segment(segment).name().to_string()
        dofs = model.segment(segment).nbDof()
        names += [name] if dofs == 1 else [f"{name}_{index}" for index in range(dofs)]
    return names


def _ranges(model) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's range (rad) from the file's ``rangesQ``."""
    low, high = [], []
    for segment in _joint_segments(model):
        for bounds in model.segment(segment).QRanges():
            low.append(bounds.min())
            high.append(bounds.max())
    return np.array(low, dtype=float), np.array(high, dtype=float)
