"""``casadi``: a model given as a folder of saved CasADi functions (docs/MODELS.md, "A model folder").

The folder holds the dynamics ``f(x, u, p) -> dx/dt`` (or ``f(x, u, w, p)`` with the motor noise inside), the
hand position ``h(q, p)`` (2,) and optionally the segment points ``s(q, p)`` (2 x (n_joints + 1)), each
written by ``casadi.Function.save``, beside a ``model.yaml`` that names the joints, muscles and states and
gives the parameter values (:class:`fittsctl.config.SavedModelConfig`). The parameters ``p`` are scalar
inputs named as in the YAML (``f(x, u, m1, m2, ...)``; each function takes those it uses, in any order), so
that no order of numbers can be mistaken. Any source can write one: biorbd
(``fittsctl model import-biomod``), a CasADi script, an OpenSim export. The functions are loaded once per
file content, expanded to SX (an MX function's derivatives are 35-60 times slower) and checked: no free
symbols, the sizes the YAML declares.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

ROLES = ("dynamics", "hand_position", "segment_points")
"""The functions of a model folder; ``segment_points`` is optional (without it no arm is drawn)."""


class ModelFolderError(ValueError):
    """A model folder's function that cannot be used: ``role`` names it, the message says why (and the file)."""

    def __init__(self, role: str, message: str):
        super().__init__(message)
        self.role = role


@dataclass(frozen=True)
class SavedFunctions:
    """A model folder's functions, expanded to SX, with the parameter names of the model YAML."""

    dynamics: ca.Function
    """``(x, u, *parameters) -> dx/dt``, or ``(x, u, w, *parameters)`` when the model puts the motor noise in itself."""
    hand_position: ca.Function
    """``(q, *parameters) -> (2,)``, m."""
    segment_points: ca.Function | None
    """``(q, *parameters) -> 2 x (n_joints + 1)``, m: the shoulder, every further joint and the hand; None if not given."""
    parameter_names: tuple[str, ...]
    """The model YAML's parameters, in the order of fittsctl's parameter vector p."""
    sha256: dict[str, str]
    """Each given file's content hash, by role."""
    noise_inside: bool
    """Whether ``f`` takes the motor noise ``w`` itself instead of fittsctl's ``u (1 + w)``."""

    def call(self, function: ca.Function, leading: list, p) -> ca.SX:
        """``function`` at its leading inputs and, for each parameter input, the entry of ``p`` of that name."""
        named = [p[self.parameter_names.index(name)] for name in function.name_in()[len(leading):]]
        return function(*leading, *named)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


_loaded: dict[tuple[str, str], ca.Function] = {}
"""Expanded functions by (path, content hash): a model folder is read once per process."""


def load_function(path: Path, role: str) -> tuple[ca.Function, str]:
    """The function saved at ``path``, expanded to SX, and the file's hash; :class:`ModelFolderError` if it
    is missing, unreadable by this CasADi or has free symbols."""
    if not path.is_file():
        raise ModelFolderError(role, f"{path}: file not found")
    digest = file_sha256(path)
    key = (str(path.resolve()), digest)
    if key not in _loaded:
        try:
            function = ca.Function.load(str(path))
        except RuntimeError as error:
            reason = str(error).strip().splitlines()[-1] if str(error).strip() else "unreadable"
            raise ModelFolderError(role, f"{path}: not a function saved by casadi.Function.save that CasADi "
                                         f"{ca.__version__} reads ({reason})") from None
        try:
            function = function.expand() if not function.is_a("SXFunction") else function
        except RuntimeError as error:
            raise ModelFolderError(role, f"{path}: cannot be expanded to SX ({str(error).strip().splitlines()[-1]}); "
                                         "save a function of SX expressions or of MX that expands") from None
        if function.has_free():
            free = ", ".join(str(symbol) for symbol in function.free_sx())
            raise ModelFolderError(role, f"{path}: has free symbols ({free}); make them inputs (the parameters p)")
        _loaded[key] = function
    return _loaded[key], digest


def _check_inputs(function: ca.Function, path: Path, role: str, leading: list[tuple[str, tuple[int, int]]],
                  parameters: tuple[str, ...], output: tuple[int, int]) -> None:
    """Raise :class:`ModelFolderError` unless ``function`` takes the ``leading`` inputs (what, rows x columns),
    then only scalar inputs named as parameters of the model YAML, and returns ``output`` first."""
    sizes = [tuple(function.size_in(index)) for index in range(function.n_in())]
    names = function.name_in()
    if len(sizes) < len(leading) or any(size != shape for size, (_, shape) in zip(sizes, leading)):
        needed = ", ".join(f"{what} ({rows} x {columns})" for what, (rows, columns) in leading)
        got = ", ".join(f"{name} ({rows} x {columns})" for name, (rows, columns) in zip(names, sizes))
        raise ModelFolderError(role, f"{path}: takes {got}; this model needs {needed}, then its parameters")
    for name, size in zip(names[len(leading):], sizes[len(leading):]):
        if name not in parameters:
            raise ModelFolderError(role, f"{path}: input {name!r} is no parameter of model.yaml (parameters: "
                                         f"{', '.join(parameters) or 'none'}); each parameter is a scalar input named as there")
        if size != (1, 1):
            raise ModelFolderError(role, f"{path}: parameter input {name!r} is {size[0]} x {size[1]}; a parameter is a scalar")
    if function.n_out() < 1 or tuple(function.size_out(0)) != output:
        got = "no output" if not function.n_out() else "{} x {}".format(*function.size_out(0))
        raise ModelFolderError(role, f"{path}: returns {got}; this model needs {output[0]} x {output[1]}")


def load_folder(folder: Path, files: dict[str, str | None], states: int, joints: int, muscles: int,
                parameters: tuple[str, ...], noise_inside: bool) -> SavedFunctions:
    """The functions of the model folder ``folder`` (``files``: file name by role), checked against the sizes
    and parameter names the model YAML declares."""
    loaded, digests = {}, {}
    for role in ROLES:
        name = files.get(role)
        if name is None:
            loaded[role] = None
            continue
        path = folder / name
        loaded[role], digests[role] = load_function(path, role)
        if role == "dynamics":
            leading = [("x", (states, 1)), ("u", (muscles, 1))] + ([("w", (muscles, 1))] if noise_inside else [])
            _check_inputs(loaded[role], path, role, leading, parameters, (states, 1))
        else:
            columns = 1 if role == "hand_position" else joints + 1
            _check_inputs(loaded[role], path, role, [("q", (joints, 1))], parameters, (2, columns))
    return SavedFunctions(loaded["dynamics"], loaded["hand_position"], loaded["segment_points"], parameters, digests, noise_inside)


def state_derivative(functions: SavedFunctions, x: ca.SX, u: ca.SX, w: ca.SX, p: ca.SX) -> ca.SX:
    """``f(x, u, w)`` of the folder's dynamics: the noisy commands ``u + u w`` into ``f(x, u, p)``, or ``w`` into
    a dynamics that takes it."""
    if functions.noise_inside:
        return functions.call(functions.dynamics, [x, u, w], p)
    return functions.call(functions.dynamics, [x, u + u * w], p)


def joint_points(functions: SavedFunctions, q: ca.SX, p: ca.SX) -> ca.SX:
    """The segment points (2 x (n_joints + 1)), or where the folder has none, the shoulder and the hand
    (2 x 2): the hand is always the last point."""
    if functions.segment_points is not None:
        return functions.call(functions.segment_points, [q], p)
    return ca.horzcat(ca.DM.zeros(2), functions.call(functions.hand_position, [q], p))


IK_MARGIN_RAD = 1e-6
"""A posture found for a hand position lies this far inside the joint range (which is open)."""
_posture_solvers: dict[tuple, ca.Function] = {}
"""By the hand function (kept alive by the loading cache) and the parameter order."""


def posture_for(functions: SavedFunctions, parameters, hand_position_m, lower_rad, upper_rad) -> tuple[float, ...] | None:
    """The joint angles (rad) that put the hand at ``hand_position_m`` closest to the middle of the joint range
    (least squares, inside the range), or None if no posture inside the range reaches it. For a redundant
    arm this is the rule that picks one posture of many (docs/MODELS.md)."""
    joints = len(lower_rad)
    key = (id(functions.hand_position), functions.parameter_names)
    if key not in _posture_solvers:
        q, p = ca.SX.sym("q", joints), ca.SX.sym("p", len(functions.parameter_names))
        target, middle = ca.SX.sym("target", 2), ca.SX.sym("middle", joints)
        problem = {"x": q, "p": ca.vertcat(p, target, middle), "f": ca.sumsqr(q - middle),
                   "g": functions.call(functions.hand_position, [q], p) - target}
        _posture_solvers[key] = ca.nlpsol("posture", "ipopt", problem, {"ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 200},
                                                                       "print_time": False})
    solver = _posture_solvers[key]
    lower = [low + IK_MARGIN_RAD for low in lower_rad]
    upper = [high - IK_MARGIN_RAD for high in upper_rad]
    middle = [(low + high) / 2 for low, high in zip(lower_rad, upper_rad)]
    starts = [middle] + [[low + fraction * (high - low) for low, high in zip(lower_rad, upper_rad)] for fraction in (0.25, 0.75)]
    for start in starts:
        result = solver(x0=start, p=ca.vertcat(ca.DM(parameters), ca.DM(hand_position_m), ca.DM(middle)), lbx=lower, ubx=upper, lbg=0, ubg=0)
        if solver.stats()["success"] and float(ca.norm_inf(result["g"])) < 1e-9:
            return tuple(float(angle) for angle in ca.vec(result["x"]).full().ravel())
    return None
