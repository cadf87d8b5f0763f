"""Typed configuration: the arm model, the reaching task and the solver settings.

YAML files are validated once, here, into frozen pydantic objects. Every error becomes a
:class:`ConfigError` that names the file, the line, the key and the value, so the CLI can print one
line and exit with code 2. ``--set a.b=value`` overrides are applied before validation and checked
against the schema, so a misspelt key is an error rather than a silent no-op.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fittsctl.errors import ConfigError
from fittsctl.kinematics import N_MUSCLES, UnreachableError, in_joint_range, inverse_kinematics

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[FiniteFloat, FiniteFloat]

MOMENT_ARM_COLUMNS = ["a_shoulder", "b_shoulder", "c_shoulder", "a_elbow", "b_elbow", "c_elbow"]
FIBER_LENGTH_COLUMNS = ["base", "multiplier"]


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    def to_yaml(self) -> str:
        """The resolved settings as YAML: loading them again gives the same object."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


# --- the arm model ---------------------------------------------------------------------------


class Skeleton(_Settings):
    m1: PositiveFloat
    """Upper-arm mass (kg); published, but not in MODEL.md's dynamics (I1 is taken about the shoulder)."""
    m2: PositiveFloat
    """Forearm-and-hand mass (kg)."""
    l1: PositiveFloat
    """Upper-arm length, shoulder to elbow (m)."""
    l2: PositiveFloat
    """Forearm length, elbow to hand (m)."""
    lc1: PositiveFloat
    """Shoulder to the upper arm's centre of mass (m); published, but not in MODEL.md's dynamics."""
    lc2: PositiveFloat
    """Elbow to the forearm's centre of mass (m)."""
    I1: PositiveFloat
    """Upper-arm moment of inertia (kg m^2), as it enters MODEL.md's a1 = I1 + I2 + m2 l1^2."""
    I2: PositiveFloat
    """Forearm moment of inertia (kg m^2), as it enters a2 = m2 l1 lc2 and a3 = I2 (about the elbow)."""
    joint_friction: tuple[tuple[FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat]]
    """Viscous joint friction matrix B (N m s/rad): friction torque = B dq."""


class MomentArmTable(_Settings):
    columns: list[str] = MOMENT_ARM_COLUMNS
    """Column names, fixed: the moment arm is r = a + b cos(c q) per joint."""
    rows: list[tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]]
    """One row per muscle: (a_s, b_s, c_s, a_e, b_e, c_e); a and b in m, c dimensionless, c != 0."""

    @field_validator("columns")
    @classmethod
    def _fixed_columns(cls, columns: list[str]) -> list[str]:
        if columns != MOMENT_ARM_COLUMNS:
            raise ValueError(f"must be {MOMENT_ARM_COLUMNS}")
        return columns

    @field_validator("rows")
    @classmethod
    def _six_rows_nonzero_c(cls, rows: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
        if len(rows) != N_MUSCLES:
            raise ValueError(f"needs one row per muscle ({N_MUSCLES}), got {len(rows)}")
        if any(row[2] == 0 or row[5] == 0 for row in rows):
            raise ValueError("c_shoulder and c_elbow must be non-zero (the fiber length divides by them)")
        return rows


class FiberLengthTable(_Settings):
    columns: list[str] = FIBER_LENGTH_COLUMNS
    """Column names, fixed: normalized fiber length = (moment-arm integral) * multiplier + base."""
    rows: list[tuple[FiniteFloat, FiniteFloat]]
    """One row per muscle: (base length l0, multiplier k), both dimensionless (optimal lengths)."""

    @field_validator("columns")
    @classmethod
    def _fixed_columns(cls, columns: list[str]) -> list[str]:
        if columns != FIBER_LENGTH_COLUMNS:
            raise ValueError(f"must be {FIBER_LENGTH_COLUMNS}")
        return columns

    @field_validator("rows")
    @classmethod
    def _six_rows(cls, rows: list[tuple[float, float]]) -> list[tuple[float, float]]:
        if len(rows) != N_MUSCLES:
            raise ValueError(f"needs one row per muscle ({N_MUSCLES}), got {len(rows)}")
        return rows


class PassiveForceLength(_Settings):
    e0: PositiveFloat
    """Passive strain scale: fpe = ((exp(kpe (l - 1) / e0) - 1) - p1) / p2."""
    kpe: FiniteFloat
    """Passive exponential shape factor."""
    p1: FiniteFloat
    """Offset, exp(kpe (0.2 - 1) / e0) - 1 in the published model."""
    p2: PositiveFloat
    """Normalization, exp(kpe) - 1 in the published model."""


class Muscles(_Settings):
    names: tuple[str, str, str, str, str, str]
    """Muscle names in control order (brachialis, lateral triceps, anterior deltoid, posterior deltoid,
    biceps short head, triceps long head)."""
    max_isometric_force: tuple[PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat]
    """Maximal isometric force Fiso per muscle (N)."""
    max_contraction_velocity: PositiveFloat
    """Maximal contraction velocity (optimal fiber lengths per second)."""
    damping: NonNegativeFloat
    """Parallel damping coefficient (times Fiso and the normalized fiber velocity)."""
    moment_arm: MomentArmTable
    """Moment-arm coefficients per muscle and joint."""
    fiber_length: FiberLengthTable
    """Fiber-length coefficients per muscle."""
    force_length: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]
    """Two Gaussians (b1, b2, b3, b4) of the active force-length curve; the third is fixed by MODEL.md."""
    force_velocity: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]
    """Active force-velocity coefficients (e1, e2, e3, e4)."""
    passive_force_length: PassiveForceLength
    """Passive force-length curve."""


class ArmModelConfig(_Settings):
    description: str = ""
    """Free text: where the parameters come from."""
    skeleton: Skeleton
    """Segment masses, lengths, inertias and joint friction."""
    muscles: Muscles
    """Hill-type muscle parameters."""


# --- the task and the solver -----------------------------------------------------------------


class Start(_Settings):
    hand: Point | None = None
    """Start hand position ``[x, y]`` (m), at rest; the posture is found by inverse kinematics with 0 < q < pi.
    Give exactly one of ``hand`` and ``joints``."""
    joints: Point | None = None
    """Start joint angles ``[q_s, q_e]`` (rad), at rest, instead of ``hand``."""

    @model_validator(mode="after")
    def _exactly_one(self) -> Start:
        if (self.hand is None) == (self.joints is None):
            raise ValueError("give exactly one of 'hand: [x, y]' or 'joints: [q_s, q_e]'")
        return self


class InitialGuess(_Settings):
    state: Literal["interpolate", "hold"] = "interpolate"
    """``interpolate``: a smooth joint-space path (3 s^2 - 2 s^3) from the start posture to the target's;
    ``hold``: the start state at every point (the seed's guess). Both reach the same optimum here;
    ``interpolate`` in fewer iterations."""
    duration_s: PositiveFloat = 0.3
    """Movement duration T of the first guess (s); the seed used 0.8."""
    activation: Annotated[float, Field(ge=0.001, le=1.0)] = 0.01
    """Constant activation of every muscle in the first guess."""


LinearSolver = Literal["mumps", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso", "pardisomkl", "spral", "wsmp"]


class SolverSettings(_Settings):
    max_iter: Annotated[int, Field(gt=0)] = 3000
    """IPOPT iteration limit; reaching it is a recorded failure (exit code 3)."""
    tol: PositiveFloat = 1e-3
    """IPOPT overall convergence tolerance (the paper's)."""
    dual_inf_tol: PositiveFloat = 3e-4
    """IPOPT dual infeasibility tolerance (the paper's)."""
    constr_viol_tol: PositiveFloat = 1e-7
    """IPOPT constraint violation tolerance on the dynamics and covariance defects (the paper's)."""
    print_level: Annotated[int, Field(ge=0, le=12)] = 0
    """IPOPT output verbosity, 0..12 (0 silent, 5 the usual iteration table); printed on stderr."""
    linear_solver: LinearSolver = "mumps"
    """IPOPT's linear solver; CasADi bundles MUMPS, the HSL solvers need a separate licence."""
    hessian: Literal["exact", "limited-memory"] = "exact"
    """Exact Hessian of the Lagrangian (fast here) or IPOPT's L-BFGS approximation."""
    constr_mult_init_max: NonNegativeFloat = 0.0
    """IPOPT's bound on least-squares initial constraint multipliers; 0 starts them at zero, which
    avoids ~50 heavily regularized first iterations on this problem."""
    covariance_scale: tuple[PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat] = (1e-2, 1e-2, 1e-1, 1e-1)
    """Scale D of the covariance variables, P = D S D (rad, rad, rad/s, rad/s). It changes only the NLP's
    conditioning, and so which local optimum IPOPT reaches from a poor guess: with 10 times these and
    the seed's guess it finds much slower, costlier optima (docs/REPRODUCTION.md)."""
    ipopt: dict[str, Union[int, float, str]] = {}
    """Further IPOPT options, passed as they are (e.g. ``mu_strategy: adaptive``)."""


class MpcSettings(_Settings):
    replan_interval: PositiveFloat = 0.1
    """t_iter (s): each plan executes min(ceil(t_iter / dt), N) of its intervals before the next replan."""
    max_replans: Annotated[int, Field(ge=0)] = 50
    """Replans allowed after the first plan; a reach still outside the target then is ``reached = false``."""
    repeats: Annotated[int, Field(ge=1)] = 1
    """Independent noisy executions of the task (3 in the paper and in ``configs/reach.yaml``), one run folder each."""
    first_repeat: Annotated[int, Field(ge=0)] = 0
    """Index of the first repeat: repeat k draws its noise from the seed sequence (seed, k). A repeat's own
    ``config.yaml`` sets it, so that it reproduces that repeat alone."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Seed of the motor noise."""
    integrator: Literal["trapezoid", "rk4"] = "trapezoid"
    """Integration of the executed system over each interval: the implicit trapezoid of the plan, solved by
    Newton's method (the seed's), or explicit RK4 with 10 substeps; the noise is held over the interval."""
    replan_covariance: Literal["initial", "predicted"] = "initial"
    """P_0 of every replan: ``initial``, the task's P_0 (the seed's); ``predicted``, the previous plan's
    covariance at the point where its execution stopped."""


class TaskConfig(_Settings):
    name: str = "reach"
    """Task name, recorded in the run folder (defaults to the task file's name)."""
    model: ArmModelConfig
    """The arm: a path to a model YAML file (relative to the task file) or the parameters inline."""
    start: Start
    """Start posture, at rest."""
    target: Point
    """Target centre ``[x, y]`` (m), in the shoulder frame."""
    radius: PositiveFloat
    """Target radius (m): the end-point position's per-axis 95 % bound, std <= radius / 2."""
    velocity_accuracy: PositiveFloat = 0.2
    """End-point velocity 95 % bound (m/s): per-axis std <= velocity_accuracy / 2."""
    motor_noise_std: NonNegativeFloat = 0.036
    """Continuous-time std sigma_m of the relative motor noise w."""
    initial_covariance: tuple[NonNegativeFloat, NonNegativeFloat, NonNegativeFloat, NonNegativeFloat] = (
        2e-4,
        1e-4,
        1e-7,
        1e-7,
    )
    """Diagonal of the start state covariance P_0 (rad^2, rad^2, (rad/s)^2, (rad/s)^2)."""
    noise_linearization: Literal["zero", "seed"] = "zero"
    """Where the covariance propagation takes df/dx and df/dw: ``zero``, at w = 0 (the paper's equations,
    MODEL.md); ``seed``, at w = sigma_m^2 / dt in every muscle (the seed code's), to measure that choice."""
    nodes: Annotated[int, Field(ge=2, le=1000)] = 40
    """Number N of collocation intervals (a plan has N + 1 points)."""
    k_u: NonNegativeFloat = 1.0
    """Weight of the activation effort term k_u * 1e3 * sum(|u|^2) / 2 * dt."""
    k_t: NonNegativeFloat = 100.0
    """Weight of the duration term k_t * T (1/s)."""
    initial_guess: InitialGuess = InitialGuess()
    """First guess of the plan (later plans warm-start from earlier solutions)."""
    solver: SolverSettings = SolverSettings()
    """IPOPT settings."""
    mpc: MpcSettings = MpcSettings()
    """Online MPC settings, used by ``fittsctl mpc`` and the mpc mode of a sweep."""

    @model_validator(mode="after")
    def _postures_in_range(self) -> TaskConfig:
        lengths = (self.model.skeleton.l1, self.model.skeleton.l2)
        if self.start.joints is not None:
            if not in_joint_range(self.start.joints):
                raise _KeyedError(("start", "joints"), f"{list(self.start.joints)} is outside the joint range (0, pi)")
        else:
            try:
                inverse_kinematics(*lengths, self.start.hand)
            except UnreachableError as error:
                raise _KeyedError(("start", "hand"), str(error)) from None
        try:
            inverse_kinematics(*lengths, self.target)
        except UnreachableError as error:
            raise _KeyedError(("target",), f"out of the arm's reach: {error}") from None
        return self

    @property
    def intervals(self) -> int:
        """N, the number of collocation intervals (the YAML key ``nodes``); a plan has N + 1 points."""
        return self.nodes

    @property
    def start_joints_rad(self) -> tuple[float, float]:
        """Start joint angles (rad), from ``start.joints`` or by inverse kinematics of ``start.hand``."""
        if self.start.joints is not None:
            return self.start.joints
        return inverse_kinematics(self.model.skeleton.l1, self.model.skeleton.l2, self.start.hand)


class SweepConfig(_Settings):
    name: str = "sweep"
    """Sweep name (defaults to the sweep file's name); the default output folder is ``runs/<name>``."""
    model: ArmModelConfig
    """The arm, for every trial: a path relative to the sweep file, or the parameters inline."""
    modes: list[Literal["plan", "mpc"]]
    """Which stages run each grid point: ``plan`` (offline plan) and/or ``mpc`` (online MPC, ``mpc.repeats`` each)."""
    base: dict[str, Any] = {}
    """Task keys shared by every trial (any key of a task file but ``model``, ``mpc`` and ``name``)."""
    mpc: MpcSettings = MpcSettings()
    """MPC settings of the mpc trials; each trial's noise seed is derived from ``mpc.seed`` and its index."""
    grid: dict[str, list[Any]]
    """Task keys (dotted for nested ones, e.g. ``solver.max_iter``) with lists of values; the trials are their
    Cartesian product, for each mode."""

    @field_validator("modes")
    @classmethod
    def _distinct_modes(cls, modes: list[str]) -> list[str]:
        if not modes or len(set(modes)) != len(modes):
            raise ValueError("give each of plan, mpc at most once, and at least one")
        return modes

    @field_validator("base")
    @classmethod
    def _base_keys(cls, base: dict[str, Any]) -> dict[str, Any]:
        for key in base:
            if key in ("model", "mpc", "name"):
                raise _KeyedError(("base", key), f"'{key}' is set at the top level of a sweep, not in base")
        return base

    @field_validator("grid")
    @classmethod
    def _grid_keys(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        if not grid:
            raise ValueError("needs at least one key with a list of values")
        for key, values in grid.items():
            if key in ("model", "mpc", "name"):
                raise _KeyedError(("grid", key), f"'{key}' cannot be varied in a grid")
            try:
                check_key_path(TaskConfig, key.split("."))
            except ConfigError:
                raise _KeyedError(("grid", key), "not a task key") from None
            if not values:
                raise _KeyedError(("grid", key), "empty list of values")
            if len({yaml.safe_dump(value) for value in values}) != len(values):
                raise _KeyedError(("grid", key), "repeats a value")
        return grid


class _KeyedError(ValueError):
    """A semantic check that belongs to one key, raised inside a validator."""

    def __init__(self, key: tuple[str, ...], message: str):
        super().__init__(message)
        self.key = key


# --- loading ---------------------------------------------------------------------------------


class _YamlFile:
    """A YAML mapping with the line of every key, for error messages."""

    def __init__(self, path: Path):
        self.path = path
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ConfigError(path, "file not found") from None
        except OSError as error:
            raise ConfigError(path, f"cannot read: {error.strerror}") from None
        try:
            node = yaml.compose(text, Loader=yaml.SafeLoader)
            self.data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            problem = getattr(error, "problem", None) or str(error)
            raise ConfigError(path, f"malformed YAML: {problem}", line=mark.line + 1 if mark else None) from None
        if not isinstance(self.data, dict):
            raise ConfigError(path, "must be a YAML mapping of keys to values")
        self.lines: dict[tuple, int] = {}
        self._index(node, ())

    def _index(self, node: yaml.Node, prefix: tuple) -> None:
        if isinstance(node, yaml.MappingNode):
            for key_node, value_node in node.value:
                key = prefix + (key_node.value,)
                self.lines[key] = key_node.start_mark.line + 1
                self._index(value_node, key)
        elif isinstance(node, yaml.SequenceNode):
            for index, item in enumerate(node.value):
                self.lines[prefix + (index,)] = item.start_mark.line + 1
                self._index(item, prefix + (index,))

    def line_of(self, key: Sequence) -> int | None:
        for end in range(len(key), 0, -1):
            if tuple(key[:end]) in self.lines:
                return self.lines[tuple(key[:end])]
        return None


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """``"solver.max_iter=500"`` -> ``(("solver", "max_iter"), 500)``; the value is read as YAML."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError("--set", f"{text!r} is not KEY=VALUE")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        raise ConfigError("--set", f"value {value!r} is not valid YAML", key=key) from None
    return tuple(key.strip().split(".")), parsed


def check_key_path(schema: type[BaseModel], key: Sequence[str]) -> None:
    """Raise :class:`ConfigError` unless ``key`` names a field of ``schema`` (descending into sections)."""
    current: Any = schema
    for depth, part in enumerate(key):
        if _is_mapping(current):
            return
        if not (isinstance(current, type) and issubclass(current, BaseModel)) or part not in current.model_fields:
            raise ConfigError("--set", "no such key", key=".".join(key))
        current = _settings_type(current.model_fields[part].annotation)


def _settings_type(annotation: Any) -> Any:
    """The section type inside ``annotation`` (``X | None`` -> ``X``), else the annotation itself."""
    if get_origin(annotation) is Union or type(annotation).__name__ == "UnionType":
        for member in get_args(annotation):
            if isinstance(member, type) and issubclass(member, BaseModel):
                return member
    return annotation


def _is_mapping(annotation: Any) -> bool:
    return annotation is dict or get_origin(annotation) is dict


def apply_overrides(data: dict, overrides: Iterable[tuple[tuple[str, ...], Any]]) -> None:
    """Set each dotted key in the nested mapping ``data``, creating sections as needed."""
    for key, value in overrides:
        section = data
        for part in key[:-1]:
            if not isinstance(section.get(part), dict):
                section[part] = {}
            section = section[part]
        section[key[-1]] = value


def load_task(task_path: str | Path, model_path: str | Path | None = None, overrides: Iterable[str] = ()) -> TaskConfig:
    """Read, override and validate a task file (and the model file it names) into a :class:`TaskConfig`.

    ``model_path`` (relative to the working directory) replaces the task's ``model`` key, whose path is
    relative to the task file. ``overrides`` are ``KEY=VALUE`` strings with dotted keys.
    """
    return _load(TaskConfig, Path(task_path), model_path, overrides)


def load_sweep(sweep_path: str | Path, overrides: Iterable[str] = ()) -> SweepConfig:
    """Read, override and validate a sweep file (and its model file) into a :class:`SweepConfig`.

    The trials' own values are validated by :func:`validate_trial`, before anything runs."""
    return _load(SweepConfig, Path(sweep_path), None, overrides)


def _load(schema: type[BaseModel], path: Path, model_path: str | Path | None, overrides: Iterable[str]):
    config_file = _YamlFile(path)
    data = config_file.data
    parsed_overrides = [parse_override(text) for text in overrides]
    for key, _ in parsed_overrides:
        check_key_path(schema, key)
    data.setdefault("name", path.stem)

    model_file = None
    if model_path is not None:
        model_file = _YamlFile(Path(model_path))
    elif isinstance(data.get("model"), str):
        model_path = path.parent / data["model"]
        if not model_path.is_file():
            raise ConfigError(path, f"{model_path}: file not found", key="model", line=config_file.line_of(["model"]))
        model_file = _YamlFile(model_path)
    elif "model" not in data:
        raise ConfigError(path, "required: a path to a model file, or pass --model", key="model")
    if model_file is not None:
        data["model"] = model_file.data
    apply_overrides(data, parsed_overrides)

    try:
        return schema.model_validate(data)
    except ValidationError as error:
        key, message = _described(error)
        dotted = ".".join(str(part) for part in key) or "(top level)"
        for override, _ in parsed_overrides:
            if key[: len(override)] == override:
                raise ConfigError("--set", message, key=dotted) from None
        if key[:1] == ("model",) and model_file is not None:
            inner = ".".join(map(str, key[1:]))
            raise ConfigError(model_file.path, message, key=inner, line=model_file.line_of(key[1:])) from None
        raise ConfigError(path, message, key=dotted, line=config_file.line_of(key)) from None


def validate_trial(sweep_path: Path, data: dict, trial_id: str, grid_keys: Sequence[str]) -> TaskConfig:
    """One sweep trial's task (``base`` + grid values + model + mpc) as a :class:`TaskConfig`; an error names
    the trial and the line of the grid key or ``base`` key it comes from."""
    try:
        return TaskConfig.model_validate(data)
    except ValidationError as error:
        key, message = _described(error)
        dotted = ".".join(str(part) for part in key) or "(top level)"
        sweep_file = _YamlFile(sweep_path)
        grid_key = next((grid for grid in grid_keys if dotted == grid or dotted.startswith(grid + ".")), None)
        line = sweep_file.line_of(("grid", grid_key)) if grid_key else sweep_file.line_of(("base", *key))
        raise ConfigError(sweep_path, f"trial {trial_id}: {message}", key=dotted, line=line) from None


def _described(error: ValidationError) -> tuple[tuple, str]:
    """The key and a one-line message of the first problem in ``error``."""
    problem = error.errors()[0]
    key = tuple(problem["loc"])
    message = problem["msg"]
    if problem["type"] == "value_error":
        cause = problem.get("ctx", {}).get("error")
        if isinstance(cause, _KeyedError):
            key = cause.key
        message = str(cause) if cause is not None else message.removeprefix("Value error, ")
    elif problem["type"] == "extra_forbidden":
        message = "unknown key"
    elif problem["type"] == "missing":
        message = "required key is missing"
    else:
        message = f"{_shown(problem.get('input'))}: {message}"
    extra = len(error.errors()) - 1
    if extra:
        message += f" (and {extra} more problem{'s' if extra > 1 else ''})"
    return key, message


def _shown(value: Any) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 60 else text[:57] + "..."
