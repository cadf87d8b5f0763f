"""Typed configuration: the arm model, the reaching task and the solver settings.

YAML files are validated once, here, into frozen pydantic objects. Every error becomes a
:class:`ConfigError` that names the file, the line, the key and the value, so the CLI can print one
line and exit with code 2. ``--set a.b=value`` overrides are applied before validation and checked
against the schema, so a misspelt key is an error rather than a silent no-op. An unknown key is reported
before anything else (the missing key it stands for, say), with the closest valid key.
"""

from __future__ import annotations

import codecs
import difflib
import logging
import math
import os
import re
import shlex
from collections.abc import Hashable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union, get_args, get_origin

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from fittsctl.errors import ConfigError
from fittsctl.kinematics import ModelLayout, UnreachableError, forward_kinematics, two_link_inverse_kinematics

WITHIN_SWEEP, STORED = "within_sweep", "stored"
"""Validation contexts (``TaskConfig.model_validate(data, context={WITHIN_SWEEP: True})``): a sweep's trial, a
config read back from a run folder."""


def starts_inside_target(task: TaskConfig) -> str | None:
    """Why ``task`` has no reach (the target within the radius of the start: ID <= 0), or None."""
    if task.distance_m > task.radius:
        return None
    return (f"{list(task.target)} is {task.distance_m * 1e3:.3g} mm from the start hand position, within the radius "
            f"({task.radius * 1e3:.3g} mm): the hand starts inside the target, so there is no reach (ID <= 0); "
            "the distance must exceed the radius")


def check_a_reach(task: TaskConfig) -> None:
    """Raise :class:`ConfigError` (naming the task and ``target``) for a task without a reach
    (:func:`starts_inside_target`): what a stage does before it solves, a sweep's trial included."""
    problem = starts_inside_target(task)
    if problem is not None:
        raise ConfigError(f"task {task.name}", problem, key="target")


def _not_boolean(value: Any) -> Any:
    """YAML reads ``true``, ``yes`` and ``on`` as booleans, which pydantic would take as the numbers 1 and 0
    (``--set radius=true`` would mean r = 1 m): a number field refuses them."""
    if isinstance(value, bool):
        raise ValueError(f"{str(value).lower()} is a boolean (YAML reads true, yes and on as one, false, no and off too); give a number")
    return value


NOT_BOOLEAN = BeforeValidator(_not_boolean)
PositiveFloat = Annotated[float, NOT_BOOLEAN, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, NOT_BOOLEAN, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, NOT_BOOLEAN, Field(allow_inf_nan=False)]
Point = tuple[FiniteFloat, FiniteFloat]

MAX_HDF5_INT = 2**63 - 1
"""Largest integer an HDF5 int64 attribute holds: every integer MPC setting and seed is stored as one."""
IPOPT_OPTION_NAME = re.compile(r"[a-z][a-z0-9]*(_[a-z0-9]+)*")
"""The form of IPOPT's option names (``mu_strategy``, ``bound_push``)."""
IPOPT_FILE_OPTIONS = {"output_file", "option_file_name"}
"""IPOPT options that make IPOPT read or write a file of its own choosing."""
MAX_IPOPT_INT = 2**31 - 1
"""Largest integer IPOPT takes (a C int): a larger ``max_iter`` is refused by IPOPT or wraps around."""
MAX_TASK_NAME_CHARS = 200
"""Longest task name; a sweep names its trials' tasks by their trial ids (up to 160 characters)."""
MAX_SWEEP_NAME_CHARS = 100
"""Longest sweep name (it is the default output folder ``runs/<name>``)."""
TASK_NAME = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._+-]{{0,{MAX_TASK_NAME_CHARS - 1}}}")
SWEEP_NAME = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._-]{{0,{MAX_SWEEP_NAME_CHARS - 1}}}")

FIBER_LENGTH_COLUMNS = ["base", "multiplier"]


def moment_arm_columns(joint_names: Sequence[str]) -> list[str]:
    """The moment-arm table's columns of a model with these joints: ``a_<joint>, b_<joint>, c_<joint>`` per joint."""
    return [f"{term}_{joint}" for joint in joint_names for term in ("a", "b", "c")]


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    def to_yaml(self) -> str:
        """The resolved settings as YAML: loading them again gives the same object."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


# --- the arm model ---------------------------------------------------------------------------


ARM26_JOINTS = ("shoulder", "elbow")
ARM3_JOINTS = ("shoulder", "elbow", "wrist")
ELBOW_RANGE_RAD = (0.0, math.pi)
"""Shoulder and elbow range (rad) of the built-in arms: the shoulder from the x axis, the elbow relative to the upper arm."""
WRIST_RANGE_RAD = (-1.047, 0.942)
"""arm3's wrist range (rad), extension (negative) to flexion (positive): the 60 degrees of extension and 54 of flexion
that activities of daily living need (Ryu et al. 1991, J Hand Surg Am 16:409; docs/MODEL.md, "arm3")."""
ARM3_START_WRIST_RAD = 0.0
"""arm3's wrist angle (rad) of a start or target posture found from a hand position: straight (docs/MODEL.md)."""


class Skeleton(_Settings):
    m1: PositiveFloat
    """Upper-arm mass (kg); published, but not in docs/MODEL.md's dynamics (I1 is taken about the shoulder)."""
    m2: PositiveFloat
    """Forearm-and-hand mass (kg)."""
    l1: PositiveFloat
    """Upper-arm length, shoulder to elbow (m)."""
    l2: PositiveFloat
    """Forearm length, elbow to hand (m)."""
    lc1: PositiveFloat
    """Shoulder to the upper arm's centre of mass (m); published, but not in docs/MODEL.md's dynamics."""
    lc2: PositiveFloat
    """Elbow to the forearm's centre of mass (m)."""
    I1: PositiveFloat
    """Upper-arm moment of inertia (kg m^2), as it enters docs/MODEL.md's a1 = I1 + I2 + m2 l1^2."""
    I2: PositiveFloat
    """Forearm moment of inertia (kg m^2), as it enters a2 = m2 l1 lc2 and a3 = I2 (about the elbow)."""
    joint_friction: tuple[tuple[FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat]]
    """Viscous joint friction matrix B (N m s/rad): friction torque = B dq."""


class ThreeSegmentSkeleton(_Settings):
    m1: PositiveFloat
    """Upper-arm mass (kg)."""
    m2: PositiveFloat
    """Forearm mass (kg)."""
    m3: PositiveFloat
    """Hand mass (kg)."""
    l1: PositiveFloat
    """Upper-arm length, shoulder to elbow (m)."""
    l2: PositiveFloat
    """Forearm length, elbow to wrist (m)."""
    l3: PositiveFloat
    """Hand length, wrist to the hand point (m)."""
    lc1: PositiveFloat
    """Shoulder to the upper arm's centre of mass (m)."""
    lc2: PositiveFloat
    """Elbow to the forearm's centre of mass (m)."""
    lc3: PositiveFloat
    """Wrist to the hand's centre of mass (m)."""
    I1: PositiveFloat
    """Upper-arm moment of inertia about its centre of mass (kg m^2)."""
    I2: PositiveFloat
    """Forearm moment of inertia about its centre of mass (kg m^2)."""
    I3: PositiveFloat
    """Hand moment of inertia about its centre of mass (kg m^2)."""
    joint_friction: tuple[tuple[FiniteFloat, FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat, FiniteFloat],
                          tuple[FiniteFloat, FiniteFloat, FiniteFloat]]
    """Viscous joint friction matrix B (N m s/rad): friction torque = B dq (shoulder, elbow, wrist)."""


class MomentArmTable(_Settings):
    columns: list[str] = moment_arm_columns(ARM26_JOINTS)
    """Column names, fixed by the model's joints: the moment arm is r = a + b cos(c q) per joint (a_shoulder,
    b_shoulder, c_shoulder, a_elbow, ...)."""
    rows: list[tuple[FiniteFloat, ...]]
    """One row per muscle: (a, b, c) per joint; a and b in m, c dimensionless, c != 0."""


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


class PassiveForceLength(_Settings):
    e0: PositiveFloat
    """Passive strain scale: fpe = ((exp(kpe (l - 1) / e0) - 1) - p1) / p2."""
    kpe: FiniteFloat
    """Passive exponential shape factor."""
    p1: FiniteFloat
    """Offset, exp(kpe (0.2 - 1) / e0) - 1 in the published model."""
    p2: PositiveFloat
    """Normalization, exp(kpe) - 1 in the published model."""


MUSCLE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")


class Muscles(_Settings):
    names: tuple[str, ...]
    """Muscle names in control order (arm26: brachialis, lateral triceps, anterior deltoid, posterior deltoid,
    biceps short head, triceps long head); each list below has one entry per name, in this order."""
    max_isometric_force: tuple[PositiveFloat, ...]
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
    """Two Gaussians (b1, b2, b3, b4) of the active force-length curve; the third is fixed by docs/MODEL.md."""
    force_velocity: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]
    """Active force-velocity coefficients (e1, e2, e3, e4)."""
    passive_force_length: PassiveForceLength
    """Passive force-length curve."""

    @field_validator("names")
    @classmethod
    def _plain_distinct_names(cls, names: tuple[str, ...]) -> tuple[str, ...]:
        if not names:
            raise ValueError("needs at least one muscle")
        for name in names:
            if not MUSCLE_NAME.fullmatch(name):
                raise ValueError(f"{_shown(name)} is not a plain name (a letter, then letters, digits or '_'; at most 64)")
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise ValueError(f"{', '.join(repeated)} named more than once")
        return names

    def check_against(self, joint_names: Sequence[str]) -> None:
        """Raise a :class:`_KeyedError` (at ``model.muscles...``) unless every list has one entry per muscle and
        the moment-arm table one (a, b, c) per joint of ``joint_names``."""
        count = len(self.names)
        for key, entries in (("max_isometric_force", self.max_isometric_force), ("moment_arm", self.moment_arm.rows),
                             ("fiber_length", self.fiber_length.rows)):
            if len(entries) != count:
                suffix = ("rows",) if key != "max_isometric_force" else ()
                raise _KeyedError(("model", "muscles", key, *suffix),
                                  f"{len(entries)} entries for the {count} muscles of muscles.names; give one per muscle, in that order")
        columns = moment_arm_columns(joint_names)
        if self.moment_arm.columns != columns:
            raise _KeyedError(("model", "muscles", "moment_arm", "columns"),
                              f"{self.moment_arm.columns} must be {columns} (a, b, c per joint of this model)")
        for index, row in enumerate(self.moment_arm.rows):
            if len(row) != len(columns):
                raise _KeyedError(("model", "muscles", "moment_arm", "rows", str(index)),
                                  f"{len(row)} numbers; a row has {len(columns)}: {', '.join(columns)}")
            if any(row[3 * joint + 2] == 0 for joint in range(len(joint_names))):
                raise _KeyedError(("model", "muscles", "moment_arm", "rows", str(index)),
                                  "a c column is 0; every c must be non-zero (the fiber length divides by it)")


class ArmModelConfig(_Settings):
    """The paper's arm (``kind: arm26``): two joints, six Hill-type muscles whose activations are the controls."""

    kind: Literal["arm26"] = "arm26"
    """The built-in model (``fittsctl models`` lists them): ``arm26`` the paper's 2-joint, 6-muscle arm,
    ``arm26-activation`` the same with first-order activation dynamics, ``arm3`` a shoulder-elbow-wrist arm."""
    description: str = ""
    """Free text: where the parameters come from."""
    skeleton: Skeleton
    """Segment masses, lengths, inertias and joint friction."""
    muscles: Muscles
    """Hill-type muscle parameters."""

    joint_names: ClassVar[tuple[str, ...]] = ARM26_JOINTS

    @model_validator(mode="after")
    def _muscle_lists_agree(self) -> ArmModelConfig:
        self.muscles.check_against(self.joint_names)
        return self

    @property
    def layout(self) -> ModelLayout:
        """The names, sizes and joint range of this model."""
        return ModelLayout(self.kind, self.joint_names, self.muscles.names, (ELBOW_RANGE_RAD[0],) * 2, (ELBOW_RANGE_RAD[1],) * 2)

    @property
    def segment_lengths_m(self) -> tuple[float, ...]:
        """The segments' lengths, shoulder to hand (m)."""
        return self.skeleton.l1, self.skeleton.l2

    def posture_for(self, hand_position_m: Sequence[float]) -> tuple[float, ...]:
        """The joint angles (rad) that put the hand at ``hand_position_m`` (m), at rest: the elbow-flexed solution
        of the two-segment inverse kinematics; :class:`UnreachableError` if none is inside the joint range."""
        layout = self.layout
        return two_link_inverse_kinematics(*self.segment_lengths_m, hand_position_m, layout.joint_lower_rad, layout.joint_upper_rad)

    def hand_position_of(self, joints_rad: Sequence[float]) -> tuple[float, float]:
        """The hand position (m) at joint angles ``joints_rad``."""
        return forward_kinematics(self.segment_lengths_m, joints_rad)


class ActivationDynamics(_Settings):
    activation_time_constant_s: PositiveFloat = 0.015
    """tau_a (s): how fast activation rises (De Groote et al. 2016: 15 ms)."""
    deactivation_time_constant_s: PositiveFloat = 0.06
    """tau_d (s): how fast it falls (De Groote et al. 2016: 60 ms)."""
    smoothing: PositiveFloat = 0.1
    """b of the smooth switch f = (1 + tanh(b (e - a))) / 2 between the two, as De Groote et al. (2016) published it:
    with 0.1, f stays within 0.45-0.55, and activation and deactivation are about equally fast. OpenSim now
    recommends 10, which switches between them; from the default first guess IPOPT then stalls (docs/MODEL.md,
    "arm26-activation")."""


class ActivationArmModelConfig(ArmModelConfig):
    """The paper's arm with first-order activation dynamics (``kind: arm26-activation``): the controls are the
    muscles' excitations, and the activations are states."""

    kind: Literal["arm26-activation"] = "arm26-activation"
    """``arm26-activation``."""
    activation: ActivationDynamics = ActivationDynamics()
    """Excitation-to-activation dynamics (docs/MODEL.md, "arm26-activation")."""

    @property
    def layout(self) -> ModelLayout:
        names = self.muscles.names
        return ModelLayout(self.kind, self.joint_names, names, (ELBOW_RANGE_RAD[0],) * 2, (ELBOW_RANGE_RAD[1],) * 2,
                           tuple(f"{name}_activation" for name in names), ("1",) * len(names), "excitation")


class Arm3ModelConfig(ArmModelConfig):
    """A planar shoulder-elbow-wrist arm (``kind: arm3``): three segments, the hand point at the end of the third."""

    kind: Literal["arm3"] = "arm3"
    """``arm3``."""
    skeleton: ThreeSegmentSkeleton
    """Segment masses, lengths, centres of mass, inertias (about the centres of mass) and joint friction."""

    joint_names: ClassVar[tuple[str, ...]] = ARM3_JOINTS

    @property
    def layout(self) -> ModelLayout:
        return ModelLayout(self.kind, self.joint_names, self.muscles.names, (ELBOW_RANGE_RAD[0],) * 2 + (WRIST_RANGE_RAD[0],),
                           (ELBOW_RANGE_RAD[1],) * 2 + (WRIST_RANGE_RAD[1],))

    @property
    def segment_lengths_m(self) -> tuple[float, ...]:
        return self.skeleton.l1, self.skeleton.l2, self.skeleton.l3

    def posture_for(self, hand_position_m: Sequence[float]) -> tuple[float, ...]:
        """The joint angles (rad) that put the hand at ``hand_position_m`` with the wrist straight
        (:data:`ARM3_START_WRIST_RAD`): the two-segment solution with the forearm and hand as one segment."""
        layout = self.layout
        skeleton = self.skeleton
        shoulder, elbow = two_link_inverse_kinematics(skeleton.l1, skeleton.l2 + skeleton.l3, hand_position_m,
                                                      layout.joint_lower_rad, layout.joint_upper_rad)
        return shoulder, elbow, ARM3_START_WRIST_RAD


class SavedFunctionFiles(_Settings):
    dynamics: str = "dynamics.casadi"
    """``f(x, u, p) -> dx/dt`` (or ``f(x, u, w, p)`` with ``motor_noise: in-dynamics``), saved by
    ``casadi.Function.save``; a file name in the model's folder."""
    hand_position: str = "hand_position.casadi"
    """``h(q, p)`` (2,): the hand position (m) in the shoulder frame."""
    segment_points: str | None = None
    """``s(q, p)`` (2 x (n_joints + 1)): the shoulder, every further joint and the hand (m), for drawing the
    arm; without it no arm is drawn (animations are refused)."""


class SavedJoints(_Settings):
    names: tuple[str, ...]
    """Joint names, in the order of q."""
    lower_rad: tuple[FiniteFloat, ...]
    """Lower end of each joint's range (rad)."""
    upper_rad: tuple[FiniteFloat, ...]
    """Upper end of each joint's range (rad)."""

    @model_validator(mode="after")
    def _one_range_per_joint(self) -> SavedJoints:
        _plain_names(self.names, "joint")
        for key, values in (("lower_rad", self.lower_rad), ("upper_rad", self.upper_rad)):
            if len(values) != len(self.names):
                raise _KeyedError(("model", "joints", key), f"{len(values)} values for the {len(self.names)} joints of joints.names")
        for name, low, high in zip(self.names, self.lower_rad, self.upper_rad):
            if not low < high:
                raise _KeyedError(("model", "joints", "lower_rad"), f"joint {name}: the range ({low:g}, {high:g}) is empty")
        return self


class SavedMuscles(_Settings):
    names: tuple[str, ...]
    """Muscle names, in the order of the controls u."""


class SavedInternalStates(_Settings):
    names: tuple[str, ...] = ()
    """Names of the states after q and dq, in the order of x."""
    units: tuple[str, ...] = ()
    """Their units, one per name (``1`` for a dimensionless one)."""


class SavedModelSource(_Settings):
    file: str = ""
    """The file the functions were made from (e.g. ``arm2d.bioMod``)."""
    sha256: str = ""
    """Its content hash."""
    tool: str = ""
    """What made them (e.g. ``biorbd-casadi 1.12.4``)."""


class SavedModelConfig(_Settings):
    """A model given as a folder of saved CasADi functions (``kind: casadi``, docs/MODELS.md): the dynamics, the
    hand position and optionally the segment points, with the names, ranges and parameters in this YAML."""

    kind: Literal["casadi"] = "casadi"
    """``casadi``."""
    description: str = ""
    """Free text: where the model comes from."""
    folder: str = "."
    """The folder of the function files, relative to this YAML (a run stores it resolved)."""
    functions: SavedFunctionFiles = SavedFunctionFiles()
    """The function files, by role."""
    function_sha256: dict[str, str] = {}
    """The files' content hashes by role, where the writer of the folder recorded them: a changed file is refused."""
    joints: SavedJoints
    """The joints: names and ranges."""
    muscles: SavedMuscles
    """The muscles, in the order of the controls."""
    internal_states: SavedInternalStates = SavedInternalStates()
    """The states after q and dq (names and units): activations, when the controls are excitations; the plan
    bounds them to [0.001, 1] as it bounds the activations (docs/MODELS.md, "Limits")."""
    control: Literal["activation", "excitation"] = "activation"
    """What the controls are: the muscles' activations, or the excitations of activation dynamics inside f."""
    motor_noise: Literal["on-controls", "in-dynamics"] = "on-controls"
    """Where the signal-dependent motor noise w enters: ``on-controls``, fittsctl evaluates f(x, u + u w, p);
    ``in-dynamics``, f takes w itself as its third input, f(x, u, w, p)."""
    parameters: dict[str, FiniteFloat] = {}
    """The numbers of the functions, by name: each function takes the scalar inputs of these names it uses.
    They are NLP parameters, so that changing or sweeping one (``model.parameters.NAME``) reuses the built and
    compiled NLP."""
    casadi_version: str = ""
    """The CasADi version that saved the functions (a newer one than fittsctl runs may not load)."""
    source: SavedModelSource = SavedModelSource()
    """Where the functions come from."""

    @model_validator(mode="after")
    def _functions_fit_the_names(self, info: ValidationInfo) -> SavedModelConfig:
        _plain_names(self.muscles.names, "muscle")
        if len(self.internal_states.units) != len(self.internal_states.names):
            raise _KeyedError(("model", "internal_states", "units"),
                              f"{len(self.internal_states.units)} units for the {len(self.internal_states.names)} internal states")
        for name in self.parameters:
            if not PARAMETER_NAME.fullmatch(name):
                raise _KeyedError(("model", "parameters", name), "not a plain name (a letter, then letters, digits or '_')")
        unknown = sorted(set(self.function_sha256) - set(SavedFunctionFiles.model_fields))
        if unknown:
            raise _KeyedError(("model", "function_sha256", unknown[0]), f"no function of that name; the functions are {', '.join(SavedFunctionFiles.model_fields)}")
        if not (info.context or {}).get(STORED):  # a stored run stays readable without its model folder
            self._load_functions()
        return self

    def saved_functions(self):
        """The loaded and checked functions (:func:`fittsctl.model_folder.load_folder`); a :class:`ConfigError`
        naming the file and key if one cannot be used (a stored run's folder may have moved since)."""
        try:
            return self._load_functions()
        except _KeyedError as error:
            raise ConfigError("model", str(error), key=_dotted(error.key[1:])) from None

    def _load_functions(self):
        from fittsctl import model_folder  # CasADi, loaded only for a model of this kind

        folder = Path(self.folder)
        for role, digest in self.function_sha256.items():
            name = getattr(self.functions, role, None)
            if name is not None and (folder / name).is_file() and model_folder.file_sha256(folder / name) != digest:
                raise _KeyedError(("model", "function_sha256", role),
                                  f"{folder / name} has changed since the model was written (its sha256 differs)")
        layout = self.layout
        try:
            return model_folder.load_folder(folder, self.functions.model_dump(), layout.n_states, layout.n_joints,
                                            layout.n_muscles, tuple(self.parameters), self.motor_noise == "in-dynamics")
        except model_folder.ModelFolderError as error:
            raise _KeyedError(("model", "functions", error.role), str(error)) from None

    @property
    def layout(self) -> ModelLayout:
        return ModelLayout(self.kind, self.joints.names, self.muscles.names, self.joints.lower_rad, self.joints.upper_rad,
                           self.internal_states.names, self.internal_states.units, self.control)

    def posture_for(self, hand_position_m: Sequence[float]) -> tuple[float, ...]:
        """The joint angles (rad) that put the hand at ``hand_position_m``, closest to the middle of the joint
        range; :class:`UnreachableError` if no posture inside the range reaches it."""
        from fittsctl import model_folder

        posture = model_folder.posture_for(self.saved_functions(), list(self.parameters.values()), hand_position_m,
                                           self.joints.lower_rad, self.joints.upper_rad)
        if posture is None:
            x, y = hand_position_m
            raise UnreachableError(f"({x:g}, {y:g}) m: no posture inside the joint range ({self.layout.joint_range_text()}) reaches it")
        return posture

    def hand_position_of(self, joints_rad: Sequence[float]) -> tuple[float, float]:
        """The hand position (m) at joint angles ``joints_rad``, by the folder's hand function."""
        import casadi as ca

        functions = self.saved_functions()
        position = functions.call(functions.hand_position, [ca.DM(joints_rad)], ca.DM(list(self.parameters.values())))
        return tuple(float(value) for value in ca.vec(position).full().ravel())


PARAMETER_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")


def _plain_names(names: Sequence[str], what: str) -> None:
    """Raise a :class:`_KeyedError` at ``model.<what>s.names`` unless ``names`` are distinct plain names (at least one)."""
    key = ("model", f"{what}s", "names")
    if not names:
        raise _KeyedError(key, f"needs at least one {what}")
    for name in names:
        if not MUSCLE_NAME.fullmatch(name):
            raise _KeyedError(key, f"{_shown(name)} is not a plain name (a letter, then letters, digits or '_'; at most 64)")
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise _KeyedError(key, f"{', '.join(repeated)} named more than once")


AnyModelConfig = Union[ArmModelConfig, SavedModelConfig]
"""A model config of any kind: a Hill-type arm of the built-in models, or a folder of saved functions."""

MODEL_CONFIGS: dict[str, type[AnyModelConfig]] = {
    "arm26": ArmModelConfig, "arm26-activation": ActivationArmModelConfig, "arm3": Arm3ModelConfig, "casadi": SavedModelConfig,
}
"""Every model kind's config class, by ``kind``: the built-in arms, and ``casadi``, a model folder."""


def model_config_type(data: Any) -> type[ArmModelConfig]:
    """The config class of a model mapping by its ``kind`` (``arm26`` when it has none); a :class:`_KeyedError`
    at ``model.kind`` for an unknown one."""
    kind = _kind_of(data)
    if kind not in MODEL_CONFIGS:
        closest = difflib.get_close_matches(str(kind), MODEL_CONFIGS, n=1, cutoff=0.5)
        hint = f" (did you mean {closest[0]}?)" if closest else ""
        raise _KeyedError(("model", "kind"), f"{_shown(kind)} is no built-in model{hint}; choose from "
                                             f"{', '.join(MODEL_CONFIGS)} (fittsctl models lists them)")
    return MODEL_CONFIGS[kind]


def _kind_of(data: Any) -> Any:
    """The ``kind`` of a model mapping or config, ``arm26`` when it has none."""
    return data.get("kind", "arm26") if isinstance(data, dict) else getattr(data, "kind", "arm26")


def _model_tag(data: Any) -> str | None:
    kind = _kind_of(data)
    return kind if kind in MODEL_CONFIGS else None


def _known_model_kind(data: Any) -> Any:
    """A model mapping of a built-in kind (:func:`model_config_type` names an unknown one)."""
    model_config_type(data)
    return data


def model_defaults(layout: ModelLayout) -> dict[str, tuple[float, ...]]:
    """The per-state defaults of a model of ``layout``: the start covariance's diagonal ``initial_covariance``
    (shoulder 2e-4, every further joint 1e-4 rad^2, velocities 1e-7 (rad/s)^2, internal states 1e-6) and the
    covariance scale ``solver.covariance_scale`` (1e-2 rad, 1e-1 rad/s, 1e-2 for an internal state)."""
    joints, internal = layout.n_joints, layout.n_states - layout.n_mechanical
    return {
        "initial_covariance": (2e-4,) + (1e-4,) * (joints - 1) + (1e-7,) * joints + (1e-6,) * internal,
        "covariance_scale": (1e-2,) * joints + (1e-1,) * joints + (1e-2,) * internal,
    }


ModelConfig = Annotated[
    Union[Annotated[ArmModelConfig, Tag("arm26")], Annotated[ActivationArmModelConfig, Tag("arm26-activation")],
          Annotated[Arm3ModelConfig, Tag("arm3")], Annotated[SavedModelConfig, Tag("casadi")]],
    Discriminator(_model_tag),
]
"""A model config of any kind, chosen by its ``kind`` key."""


# --- the task and the solver -----------------------------------------------------------------


class Start(_Settings):
    hand: Point | None = None
    """Start hand position ``[x, y]`` (m), at rest; the posture is the model's for that hand position (arm26:
    the inverse kinematics with the joints in (0, pi); arm3: the same with the wrist straight, docs/MODEL.md).
    Give exactly one of ``hand`` and ``joints``."""
    joints: tuple[FiniteFloat, ...] | None = None
    """Start joint angles (rad), one per joint of the model (arm26: ``[q_s, q_e]``), at rest, instead of ``hand``."""

    @model_validator(mode="after")
    def _exactly_one(self) -> Start:
        if (self.hand is None) == (self.joints is None):
            raise ValueError("give exactly one of 'hand: [x, y]' or 'joints: [q_s, q_e, ...]' (one angle per joint)")
        return self


class InitialGuess(_Settings):
    state: Literal["interpolate", "hold"] = "interpolate"
    """``interpolate``: a smooth joint-space path (3 s^2 - 2 s^3) from the start posture to the target's;
    ``hold``: the start state at every point (the guess of the paper's MATLAB code). Both reach the same optimum here;
    ``interpolate`` in fewer iterations."""
    duration_s: PositiveFloat = 0.3
    """Movement duration T of the first guess (s); the paper's MATLAB code used 0.8."""
    activation: Annotated[float, NOT_BOOLEAN, Field(ge=0.001, le=1.0)] = 0.01
    """Constant activation of every muscle in the first guess."""


LinearSolver = Literal["mumps", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso", "pardisomkl", "spral", "wsmp"]


class SolverSettings(_Settings):
    max_iter: Annotated[int, NOT_BOOLEAN, Field(gt=0, le=MAX_IPOPT_INT)] = 3000
    """IPOPT iteration limit; reaching it is a recorded failure (exit code 3)."""
    tol: PositiveFloat = 1e-3
    """IPOPT overall convergence tolerance (the paper's)."""
    dual_inf_tol: PositiveFloat = 3e-4
    """IPOPT dual infeasibility tolerance (the paper's)."""
    constr_viol_tol: PositiveFloat = 1e-7
    """IPOPT constraint violation tolerance on the dynamics and covariance defects (the paper's)."""
    print_level: Annotated[int, NOT_BOOLEAN, Field(ge=0, le=12)] = 0
    """IPOPT output verbosity, 0..12 (0 silent, 5 the usual iteration table); printed on stderr."""
    linear_solver: LinearSolver = "mumps"
    """IPOPT's linear solver; CasADi bundles MUMPS, the HSL solvers need a separate licence."""
    hessian: Literal["exact", "limited-memory"] = "exact"
    """Exact Hessian of the Lagrangian (fast here) or IPOPT's L-BFGS approximation."""
    constr_mult_init_max: NonNegativeFloat | None = None
    """IPOPT's bound on least-squares initial constraint multipliers; 0 starts them at zero. Unset: the
    formulation's choice, 0 for the open-loop plan (avoids ~50 heavily regularized first iterations) and
    1000 for the feedback plan (least-squares multipliers, for a start from the open-loop optimum)."""
    covariance_scale: tuple[PositiveFloat, ...] = (1e-2, 1e-2, 1e-1, 1e-1)
    """Scale D of the covariance variables, P = D S D (rad, rad, rad/s, rad/s), one per state; a model's default
    (arm26: the one shown; 1e-2 rad per joint, 1e-1 rad/s per velocity, 1e-2 per internal state). It changes only the NLP's
    conditioning, and so which local optimum IPOPT reaches from a poor guess: with 10 times these and
    the guess of the paper's MATLAB code it finds much slower, costlier optima (docs/REPRODUCTION.md)."""
    ipopt: dict[str, Union[int, float, str]] = {}
    """Further IPOPT options, passed as they are (e.g. ``mu_strategy: adaptive``); a name IPOPT does not know is
    refused before anything runs, and a yes/no option takes the string ``"yes"`` or ``"no"``."""
    compile: Literal["auto", "always", "never"] = "auto"
    """Evaluate the NLP's Jacobian and Hessian by per-interval functions compiled to C (cached on disk, see
    ``fittsctl cache info``): ``auto`` loads a cached library, else compiles first when the run's expected
    solves repay the compile (sweeps, MPC with many repeats, many random starts), and otherwise solves on
    CasADi's virtual machine while the library compiles in the background for later runs (without a C
    compiler: the virtual machine, said once); ``always`` compiles first (no compiler is an error);
    ``never`` (the virtual machine). The optimum is the same. With fewer than 3 intervals nothing repeats,
    and the virtual machine runs."""

    @field_validator("ipopt", mode="before")
    @classmethod
    def _ipopt_names_and_values(cls, options: Any) -> Any:
        """An option name IPOPT could have (lowercase words and digits joined by ``_``; CasADi ignores some
        other names without a word, ``../x`` among them) with a number or a string, never a boolean (IPOPT's
        yes/no options take the strings ``"yes"`` and ``"no"``)."""
        for name, value in options.items() if isinstance(options, dict) else ():
            if not isinstance(name, str) or not IPOPT_OPTION_NAME.fullmatch(name):
                raise _KeyedError(("solver", "ipopt", str(name)), f"{_shown(name)} is not an IPOPT option name (lowercase words joined by _)")
            if isinstance(value, bool):
                raise _KeyedError(("solver", "ipopt", name), f"{str(value).lower()} is a boolean; IPOPT takes a number or a string "
                                                             "(yes/no options: write \"yes\" or \"no\" in quotes)")
        return options

    @field_validator("ipopt")
    @classmethod
    def _integers_fit_ipopt(cls, options: dict[str, Union[int, float, str]]) -> dict[str, Union[int, float, str]]:
        for name in IPOPT_FILE_OPTIONS & set(options):
            raise _KeyedError(
                ("solver", "ipopt", name),
                "IPOPT may not read or write files of its own (fittsctl writes only inside the output folder); "
                "its log goes to stderr with solver.print_level",
            )
        for name, value in options.items():
            if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_IPOPT_INT:
                raise _KeyedError(("solver", "ipopt", name), f"{value} does not fit IPOPT's integers (at most {MAX_IPOPT_INT})")
        return options


class SensingSettings(_Settings):
    position_std: NonNegativeFloat = 3.0e-4
    """Continuous-time std sigma_p of the sensed hand position (m, a density like sigma_m: the noise of one
    interval has variance sigma_p^2 / dt); Van Wouwe et al. (2022)."""
    velocity_std: NonNegativeFloat = 2.4e-3
    """Continuous-time std sigma_v of the sensed hand velocity (m/s, variance sigma_v^2 / dt per interval)."""
    delay_s: NonNegativeFloat = 0.0
    """Sensory delay (s): what is sensed at t is the hand at t - delay_s. The feedback plan needs 0; MPC with
    ``mpc.estimator: ekf`` takes at most ``mpc.replan_interval``."""


class FeedbackSettings(_Settings):
    excitation_margin: NonNegativeFloat = 2.0
    """c: each muscle's command stays c feedback stds inside [0.001, 1] (2: about 95 %), so that feedback
    has room to act both ways; this is what makes co-contraction emerge (docs/MODEL.md, "Feedback stochastic plan")."""
    gains: Literal["free", "zero"] = "free"
    """``free``: the gains K are planned with the movement; ``zero``: K = 0, which is the open-loop plan
    solved through the feedback formulation (for comparison and as a test)."""


class PlanningSettings(_Settings):
    starts: Annotated[int, NOT_BOOLEAN, Field(ge=1, le=10000)] = 1
    """S, the number of first guesses the plan is solved from. 1: the task's ``initial_guess`` (no
    randomness); S > 1: S random first guesses, each solved on the same NLP and recorded under ``/starts``
    (docs/MODEL.md, "Planning variability")."""
    seed: Annotated[int, NOT_BOOLEAN, Field(ge=0, le=MAX_HDF5_INT)] = 0
    """Seed of the first guesses: start k draws from ``numpy.random.default_rng([seed, k])``. In a sweep
    each trial's seed is derived from this one and its index, as the MPC noise seed is."""
    duration_range_s: tuple[PositiveFloat, PositiveFloat] = (0.1, 1.5)
    """[T_lo, T_hi] (s): a random first guess's duration is uniform on this range."""
    activation_max: Annotated[float, NOT_BOOLEAN, Field(ge=0.001, le=1.0)] = 0.3
    """u_hi: a random first guess's activation, per point and muscle, is uniform on [0.001, u_hi]."""
    path_perturbation_rad: NonNegativeFloat = 0.2
    """a (rad): a random first guess's joint path is the smooth start-to-target path plus, per joint,
    sum_{k=1..3} (c_k / k) sin(pi s) sin(k pi s) with c_k uniform on [-a, a] (s the normalized time; the
    path still starts and ends at rest)."""
    max_iter: Annotated[int, NOT_BOOLEAN, Field(gt=0, le=MAX_IPOPT_INT)] = 150
    """IPOPT iteration limit of a solve from a random first guess (the planner's budget); a start that
    reaches it is a failed start. Of the 2560 random starts of configs/fitts-planning.yaml 90.8 % converge
    within 150 iterations (median 27); on 740 of them a budget of 300 let 97 % converge, at 1.2 times the
    time (the starts that wander spend a third of a sweep's time at 300). ``solver.max_iter`` still limits
    the other solves."""
    mu_strategy: Literal["adaptive", "monotone"] = "adaptive"
    """IPOPT's barrier update for a solve from a random first guess. ``adaptive``: on 20 random starts of
    the example reach 19 converged (median 29 iterations); ``monotone`` (the default guess's): 16 (median
    75), the others wandering at T > 1.8 s."""
    select: Literal["best", "first", "sample"] = "best"
    """The start reported as the plan: ``best``, the converged start of least cost; ``first``, the first
    converged start in draw order; ``sample``, a converged start drawn at random (the planner that stops at
    whatever optimum it found, Al Borno et al. 2020), from ``default_rng(SeedSequence(seed, spawn_key=(r,)))``
    for plan (r = 0) or MPC repeat r."""

    @model_validator(mode="after")
    def _duration_range_ordered(self) -> PlanningSettings:
        low, high = self.duration_range_s
        if low > high:
            raise _KeyedError(("planning", "duration_range_s"), f"[{low:g}, {high:g}]: T_lo is more than T_hi")
        return self


class MpcSettings(_Settings):
    replan_interval: PositiveFloat = 0.1
    """t_iter (s): each plan executes min(ceil(t_iter / dt), N) of its intervals before the next replan."""
    max_replans: Annotated[int, NOT_BOOLEAN, Field(ge=0, le=MAX_HDF5_INT)] = 50
    """Replans allowed after the first plan; a reach still outside the target then is ``reached = false``."""
    repeats: Annotated[int, NOT_BOOLEAN, Field(ge=1, le=MAX_HDF5_INT)] = 1
    """Independent noisy executions of the task (3 in the paper and in ``configs/reach.yaml``), one run folder each."""
    first_repeat: Annotated[int, NOT_BOOLEAN, Field(ge=0, le=MAX_HDF5_INT)] = 0
    """Index of the first repeat: repeat k draws its noise from ``numpy.random.default_rng([mpc.seed, k])``. A repeat's own
    ``config.yaml`` sets it, so that it reproduces that repeat alone."""
    seed: Annotated[int, NOT_BOOLEAN, Field(ge=0, le=MAX_HDF5_INT)] = 0
    """Seed of the motor noise, and with ``estimator: ekf`` of the sensory noise (a stream of its own, so that
    sensing leaves the motor noise samples unchanged)."""
    integrator: Literal["trapezoid", "rk4"] = "trapezoid"
    """Integration of the executed system over each interval: the implicit trapezoid of the plan, solved by
    Newton's method (as the paper's MATLAB code), or explicit RK4 with 10 substeps; the noise is held over the interval."""
    replan_covariance: Literal["initial", "predicted", "estimate"] = "initial"
    """P_0 of every replan: ``initial``, the task's P_0 (the paper's MATLAB code's); ``predicted``, the previous plan's
    covariance at the point where its execution stopped; ``estimate``, the state estimator's covariance at
    the replan (``estimator: ekf`` only)."""
    estimator: Literal["true-state", "ekf"] = "true-state"
    """What each replan starts from and the stop test reads: ``true-state``, the executed state itself (the
    paper's MPC); ``ekf``, an extended Kalman filter's estimate from the hand sensed with the task's
    ``sensing`` noise and delay (docs/MODEL.md, "MPC with sensory noise, delay and state estimation"). The filter's
    model is the plan's: the implicit trapezoid, also when ``integrator: rk4`` executes the arm."""

    @model_validator(mode="after")
    def _estimate_needs_estimator(self) -> MpcSettings:
        if self.replan_covariance == "estimate" and self.estimator != "ekf":
            raise _KeyedError(
                ("mpc", "replan_covariance"), f"estimate: the replans' P_0 from the estimator needs mpc.estimator ekf, not {self.estimator}"
            )
        return self

    @model_validator(mode="after")
    def _last_repeat_fits(self) -> MpcSettings:
        """Each repeat's index is stored as an HDF5 int64 attribute, like ``mpc.seed``."""
        if self.first_repeat + self.repeats - 1 > MAX_HDF5_INT:
            raise ValueError(f"the last repeat, first_repeat + repeats - 1, is more than {MAX_HDF5_INT}")
        return self


def _plain_name(name: str, pattern: re.Pattern, allowed: str, max_chars: int, use: str) -> str:
    """``name`` if ``pattern`` matches all of it, else a ValueError that says what a name may hold."""
    if not pattern.fullmatch(name):
        raise ValueError(
            f"{_shown(name)} is not a plain name ({use}): at most {max_chars} letters, digits or {allowed}, "
            "starting with a letter or digit"
        )
    return name


DEPRECATED_NAMES = {"seed": "paper-code"}
"""Old names of a choice, still accepted with a notice: the ID formula (``fit --id-formula``) and the noise
linearization of the paper's MATLAB code were once called ``seed``."""
_noted_renames: set[tuple[str, str]] = set()


def renamed_choice(key: str, value: Any) -> Any:
    """``value`` of the choice ``key`` under its current name (:data:`DEPRECATED_NAMES`); an old
    name is accepted with a one-time notice on the ``fittsctl`` logger."""
    if not isinstance(value, str) or value not in DEPRECATED_NAMES:
        return value
    if (key, value) not in _noted_renames:
        _noted_renames.add((key, value))
        logging.getLogger("fittsctl").warning(f"note: {key}: {value} is deprecated; use {DEPRECATED_NAMES[value]}")
    return DEPRECATED_NAMES[value]


class TaskConfig(_Settings):
    name: str = "reach"
    """Task name, recorded in the run folder (defaults to the task file's name)."""
    model: Annotated[ModelConfig, BeforeValidator(_known_model_kind)]
    """The arm: a path to a model YAML file (relative to the task file) or the parameters inline."""
    start: Start
    """Start posture, at rest."""
    target: Point
    """Target centre ``[x, y]`` (m), in the shoulder frame."""
    radius: PositiveFloat
    """Target radius (m): the end-point position's per-axis 95 % bound, std <= radius / 2. Less than the distance
    from the start hand position to the target (a hand that starts inside the target has no reach): a task is
    refused otherwise, and a sweep's trial with such a pair of values is recorded as the trial's error."""
    velocity_accuracy: PositiveFloat = 0.2
    """End-point velocity 95 % bound (m/s): per-axis std <= velocity_accuracy / 2."""
    motor_noise_std: NonNegativeFloat = 0.036
    """Continuous-time std sigma_m of the relative motor noise w."""
    initial_covariance: tuple[NonNegativeFloat, ...] = (2e-4, 1e-4, 1e-7, 1e-7)
    """Diagonal of the start state covariance P_0 (rad^2, rad^2, (rad/s)^2, (rad/s)^2), one per state; a model's
    default (arm26: the one shown; :func:`model_defaults`)."""
    formulation: Literal["open-loop", "feedback"] = "open-loop"
    """How the plan treats the noise: ``open-loop``, the paper's plan, activations without feedback and the
    covariance propagated open loop (docs/MODEL.md, "Offline plan"); ``feedback``, the mean movement planned
    with time-varying feedback gains on the sensed hand position and velocity, and the closed-loop
    covariance (docs/MODEL.md, "Feedback stochastic plan"); it is solved from the open-loop optimum."""
    sensing: SensingSettings = SensingSettings()
    """Sensory noise and delay of the sensed hand position and velocity: the feedback plan's, and MPC's with
    ``mpc.estimator: ekf``."""
    feedback: FeedbackSettings = FeedbackSettings()
    """Settings of the feedback plan."""
    noise_linearization: Literal["zero", "paper-code"] = "zero"
    """Where the covariance propagation takes df/dx and df/dw: ``zero``, at w = 0 (the paper's equations,
    docs/MODEL.md); ``paper-code``, at w = sigma_m^2 / dt in every muscle (the paper's MATLAB code's), to
    measure that choice (``seed``, its old name, is still read)."""
    nodes: Annotated[int, NOT_BOOLEAN, Field(ge=2, le=1000)] = 40
    """Number N of collocation intervals (a plan has N + 1 points)."""
    k_u: NonNegativeFloat = 1.0
    """Weight of the activation effort term k_u * 1e3 * sum(|u|^2) / 2 * dt."""
    k_t: NonNegativeFloat = 100.0
    """Weight of the duration term k_t * T (1/s)."""
    initial_guess: InitialGuess = InitialGuess()
    """First guess of the plan (later plans warm-start from earlier solutions)."""
    planning: PlanningSettings = PlanningSettings()
    """Multi-start planning: how many first guesses, how they are drawn and which optimum is reported."""
    solver: SolverSettings = SolverSettings()
    """IPOPT settings."""
    mpc: MpcSettings = MpcSettings()
    """Online MPC settings, used by ``fittsctl mpc`` and the mpc mode of a sweep."""

    @model_validator(mode="before")
    @classmethod
    def _model_defaults(cls, data: Any) -> Any:
        """The per-state keys a task leaves out take its model's defaults (:func:`model_defaults`)."""
        if not isinstance(data, dict) or not isinstance(data.get("model"), (dict, ArmModelConfig, SavedModelConfig)):
            return data
        try:
            model = data["model"] if not isinstance(data["model"], dict) else model_config_type(data["model"]).model_validate(data["model"])
        except (ValueError, ValidationError):
            return data  # the field's own validation reports it
        defaults = model_defaults(model.layout)
        data = dict(data)
        data.setdefault("initial_covariance", defaults["initial_covariance"])
        solver = data.get("solver")
        if isinstance(solver, dict) and "covariance_scale" not in solver:
            data["solver"] = {**solver, "covariance_scale": defaults["covariance_scale"]}
        elif solver is None:
            data["solver"] = {"covariance_scale": defaults["covariance_scale"]}
        return data

    @model_validator(mode="after")
    def _one_value_per_state(self) -> TaskConfig:
        layout = self.model.layout
        for key, values in ((("initial_covariance",), self.initial_covariance), (("solver", "covariance_scale"), self.solver.covariance_scale)):
            if len(values) != layout.n_states:
                raise _KeyedError(key, f"{len(values)} values for the {layout.n_states} states of model {layout.kind} "
                                       f"({', '.join(layout.state_names)}); give one per state")
        if self.start.joints is not None and len(self.start.joints) != layout.n_joints:
            raise _KeyedError(("start", "joints"), f"{len(self.start.joints)} angles for the {layout.n_joints} joints of model "
                                                   f"{layout.kind} ({', '.join(layout.joint_names)})")
        return self

    @field_validator("name")
    @classmethod
    def _plain_task_name(cls, name: str) -> str:
        return _plain_name(name, TASK_NAME, "'.', '_', '+', '-'", MAX_TASK_NAME_CHARS, "it is recorded in the run folder")

    @field_validator("formulation", mode="before")
    @classmethod
    def _formulation_of_older_files(cls, formulation: Any) -> Any:
        """Run folders of fittsctl 0.2.0.dev0 and earlier store ``open_loop``."""
        return "open-loop" if formulation == "open_loop" else formulation

    @field_validator("noise_linearization", mode="before")
    @classmethod
    def _renamed_linearization(cls, linearization: Any) -> Any:
        """``seed``, the old name of ``paper-code``, is read with a notice."""
        return renamed_choice("noise_linearization", linearization)

    @model_validator(mode="after")
    def _feedback_plan_supported(self) -> TaskConfig:
        if self.formulation == "feedback":
            if self.sensing.delay_s != 0:
                raise _KeyedError(
                    ("sensing", "delay_s"),
                    f"{self.sensing.delay_s:g}: a sensory delay in the feedback plan is not supported yet (docs/MODEL.md: it needs "
                    "the state augmented with the delayed states); use 0",
                )
            if self.noise_linearization != "zero":
                raise _KeyedError(
                    ("noise_linearization",), f"{self.noise_linearization}: the feedback plan linearizes at w = 0; use zero"
                )
        return self

    @model_validator(mode="after")
    def _delay_within_replan_interval(self) -> TaskConfig:
        """A delay longer than the replan interval would start a replan before any measurement of the previous
        plan's execution arrived, which this model of the loop does not cover (docs/MODEL.md's delay of 0.05-0.12 s
        fits the paper's 0.1 s)."""
        if self.mpc.estimator == "ekf" and self.sensing.delay_s > self.mpc.replan_interval + 1e-12:
            raise _KeyedError(
                ("sensing", "delay_s"),
                f"{self.sensing.delay_s:g}: the sensory delay is longer than the replan interval "
                f"(mpc.replan_interval = {self.mpc.replan_interval:g} s); use at most that",
            )
        return self

    @model_validator(mode="after")
    def _postures_in_range(self, info: ValidationInfo) -> TaskConfig:
        if (info.context or {}).get(STORED) and isinstance(self.model, SavedModelConfig):
            return self  # a stored run stays readable without its model folder; its stages check it
        if self.start.joints is not None:
            layout = self.model.layout
            if len(self.start.joints) == layout.n_joints and not layout.in_joint_range(self.start.joints):
                raise _KeyedError(("start", "joints"), f"{list(self.start.joints)} is outside the joint range: {layout.joint_range_text()}")
        else:
            self._check_reach(("start", "hand"), self.start.hand, "")
        self._check_reach(("target",), self.target, "out of the arm's reach: ")
        return self

    @model_validator(mode="after")
    def _a_reach(self, info: ValidationInfo) -> TaskConfig:
        """A task file or ``--set`` whose target is within the radius of the start is refused. A sweep's trial
        (:data:`WITHIN_SWEEP`: a grid crossing distances and radii may hold such a pair) and a stored config
        (:data:`STORED`: a result must stay readable) are validated without it; their stage refuses the
        task instead (:func:`starts_inside_target`), which a sweep records as the trial's error."""
        if not (info.context or {}).get(WITHIN_SWEEP) and not (info.context or {}).get(STORED):
            problem = starts_inside_target(self)
            if problem is not None:
                raise _KeyedError(("target",), problem)
        return self

    def _check_reach(self, key: tuple[str, ...], hand_position_m: Point, prefix: str) -> None:
        """Raise a :class:`_KeyedError` at ``key`` unless a posture in the joint range puts the hand there."""
        try:
            self.model.posture_for(hand_position_m)
        except UnreachableError as error:
            raise _KeyedError(key, f"{prefix}{error}") from None
        except ArithmeticError:  # squares of huge, or products of tiny, lengths and coordinates
            lengths = " and ".join(f"{length:g}" for length in self.model.segment_lengths_m)
            raise _KeyedError(
                key, f"{prefix}{list(hand_position_m)} m for segments of {lengths} m is beyond floating point"
            ) from None

    def with_changes(self, **changes: Any) -> TaskConfig:
        """A copy of this task with ``changes``, validated as a task file with ``--set`` is.

        Keys are task keys, dotted for nested ones (model keys included):
        ``task.with_changes(radius=0.02, target=[0.1, 0.5], **{"solver.max_iter": 500, "model.skeleton.m2": 1.1})``.
        Values are what the YAML would hold; numpy arrays and numbers are taken as lists and numbers. A
        mapping changes only the keys it names (``mpc={"repeats": 2}`` keeps the other MPC settings), as
        the dotted keys do; ``start``, one choice of ``hand`` or ``joints``, is replaced. An unknown key or a bad value raises :class:`ConfigError` with the key and the
        message ``--set`` gives.
        """
        overrides = _flattened((tuple(key.split(".")), _yaml_like(value)) for key, value in changes.items())
        return _overridden(TaskConfig, self.model_dump(mode="json"), overrides, WITH_CHANGES_SOURCE)

    @property
    def intervals(self) -> int:
        """N, the number of collocation intervals (the YAML key ``nodes``); a plan has N + 1 points."""
        return self.nodes

    @property
    def start_joints_rad(self) -> tuple[float, ...]:
        """Start joint angles (rad), from ``start.joints`` or the model's posture for ``start.hand``."""
        if self.start.joints is not None:
            return self.start.joints
        return self.model.posture_for(self.start.hand)

    @property
    def start_hand_m(self) -> tuple[float, float]:
        """Start hand position (m)."""
        return self.model.hand_position_of(self.start_joints_rad)

    @property
    def distance_m(self) -> float:
        """A: the distance from the start hand position to the target centre (m)."""
        return math.dist(self.start_hand_m, self.target)


class SweepConfig(_Settings):
    name: str = "sweep"
    """Sweep name (defaults to the sweep file's name); the default output folder is ``runs/<name>``."""
    model: Annotated[ModelConfig, BeforeValidator(_known_model_kind)]
    """The arm, for every trial: a path relative to the sweep file, or the parameters inline."""
    modes: list[Literal["plan", "mpc"]]
    """Which stages run each grid point: ``plan`` (offline plan) and/or ``mpc`` (online MPC, ``mpc.repeats`` each)."""
    base: dict[str, Any] = {}
    """Task keys shared by every trial (any key of a task file but ``model``, ``mpc`` and ``name``)."""
    mpc: MpcSettings = MpcSettings()
    """MPC settings of the mpc trials; each trial's noise seed is derived from ``mpc.seed`` and its index."""
    grid: dict[str, list[Any]]
    """Task keys (dotted for nested ones, e.g. ``solver.max_iter``; a model key under ``model.``) with lists of
    values; the trials are their Cartesian product, for each mode. Each value once: two that are one
    value once read (``1``, ``1.0`` and ``"1"``; numbers equal to 12 significant digits) are refused. The model's
    numbers are NLP parameters: varying them builds and compiles nothing more."""

    @field_validator("name")
    @classmethod
    def _plain_sweep_name(cls, name: str) -> str:
        return _plain_name(name, SWEEP_NAME, "'.', '_', '-'", MAX_SWEEP_NAME_CHARS, "the default output folder is runs/<name>")

    @field_validator("modes")
    @classmethod
    def _distinct_modes(cls, modes: list[str]) -> list[str]:
        if not modes or len(set(modes)) != len(modes):
            raise ValueError("give each of plan, mpc at most once, and at least one")
        return modes

    @model_validator(mode="after")
    def _mpc_plans_open_loop(self) -> SweepConfig:
        formulations = self.grid.get("formulation", [self.base.get("formulation", "open-loop")])
        if "mpc" in self.modes and any(value not in ("open-loop", "open_loop") for value in formulations):
            key = ("grid", "formulation") if "formulation" in self.grid else ("base", "formulation")
            raise _KeyedError(key, "MPC replans open-loop plans: a sweep with mode mpc takes formulation open-loop only "
                                   "(run the feedback plans in a sweep of mode plan)")
        return self

    @field_validator("base")
    @classmethod
    def _base_keys(cls, base: dict[str, Any]) -> dict[str, Any]:
        for key in base:
            if key in ("model", "mpc", "name"):
                raise _KeyedError(("base", key), f"'{key}' is set at the top level of a sweep, not in base")
        unknown = _first_unknown_key(TaskConfig, _key_paths(base))
        if unknown is not None:
            raise _KeyedError(("base", *unknown), unknown_key(TaskConfig, unknown, prefix=("base",)))
        return base

    @field_validator("grid")
    @classmethod
    def _grid_keys(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        if not grid:
            raise ValueError("needs at least one key with a list of values")
        for key, values in grid.items():
            if key in ("model", "mpc", "name"):
                raise _KeyedError(("grid", key), f"'{key}' cannot be varied in a grid")
            problem = unknown_key(TaskConfig, key.split("."))
            if problem is not None:
                raise _KeyedError(("grid", key), problem)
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


MAX_CONFIG_BYTES = 1024 * 1024
"""Largest config file read (bytes, 1 MiB); a task, sweep or model file is a few kB."""
MAX_NESTING_DEPTH = 32
"""Deepest nesting of mappings and lists in a YAML document; a config needs five levels."""
MAX_CONFIG_ENTRIES = 100_000
"""Most keys and list items in a YAML document, an alias counted at every use (bounds what aliases expand to)."""
YAML_MERGE_TAG = "tag:yaml.org,2002:merge"
YAML_LINE_BREAK = re.compile("\r\n|[\r\n\x85\u2028\u2029]")


class _RefusedYaml(yaml.MarkedYAMLError):
    """Well-formed YAML that a config may not be: a duplicate key, too deep, too many entries."""

    def __init__(self, problem: str, mark: yaml.Mark):
        super().__init__(problem=problem, problem_mark=mark)


class _ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader, but a key given twice in a mapping is an error (not: the last one wins),
    the nesting is bounded (the composer recurses), a scalar its constructor fails on is a YAML error, and a
    number in exponent form without a decimal point (``1e-4``) is a float, as in YAML 1.2 (YAML 1.1 wants
    ``1.0e-4`` and reads ``1e-4`` as a string, which an untyped value such as an IPOPT option keeps)."""

    def __init__(self, text: str):
        super().__init__(text)
        self._depth = 0
        self._checked: set[yaml.MappingNode] = set()

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        """One node of the tree, refused past :data:`MAX_NESTING_DEPTH` levels (before Python's recursion limit)."""
        if self._depth == MAX_NESTING_DEPTH:
            raise _RefusedYaml(f"nested more than {MAX_NESTING_DEPTH} levels deep", self.peek_event().start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        """The value of ``node``; a scalar that PyYAML's constructor fails on with a plain Python error
        (``!!int abc``, ``2001-02-30``, an integer of more than 4300 digits) is a YAML error at its line."""
        if not isinstance(node, yaml.ScalarNode):
            return super().construct_object(node, deep)
        try:
            return super().construct_object(node, deep)
        except yaml.YAMLError:
            raise
        except Exception as error:  # noqa: BLE001 - ValueError, KeyError, IndexError, AttributeError, by tag
            tag = node.tag.replace("tag:yaml.org,2002:", "!!")
            raise yaml.constructor.ConstructorError(
                None, None, f"{_shown(node.value)} is not a valid {tag} ({type(error).__name__}: {error})", node.start_mark
            ) from None

    def flatten_mapping(self, node: yaml.MappingNode) -> None:
        """Refuse a duplicate key in ``node`` before merge keys (``<<``) are expanded into it, once per node:
        a key that overrides a merged one is no duplicate."""
        if node not in self._checked:
            self._checked.add(node)
            first_lines: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == YAML_MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, Hashable):
                    continue  # the mapping's construction refuses it ("found unhashable key")
                if key in first_lines:
                    raise _RefusedYaml(f"duplicate key {_shown(key)} (first at line {first_lines[key]})", key_node.start_mark)
                first_lines[key] = key_node.start_mark.line + 1
        super().flatten_mapping(node)


_ConfigLoader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9]+[eE][-+]?[0-9]+$"), list("-+0123456789"))


def _parse_yaml(text: str) -> tuple[Any, dict[tuple, int]]:
    """The data of the YAML document ``text``, composed once and constructed from that node tree, and the
    line (1-based) of every key and list item by its path. Any problem is a :class:`yaml.YAMLError`."""
    loader = _ConfigLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    finally:
        loader.dispose()
    return data, _line_index(node)


def _line_index(root: yaml.Node | None) -> dict[tuple, int]:
    """The line of every key and list item under ``root`` by its path, through aliases: a document that
    expands past :data:`MAX_NESTING_DEPTH` or :data:`MAX_CONFIG_ENTRIES` (an alias of itself, nested
    aliases) is refused here, before anything walks its data."""
    lines: dict[tuple, int] = {}
    entries = 0

    def visit(node: yaml.Node, path: tuple) -> None:
        nonlocal entries
        if len(path) > MAX_NESTING_DEPTH:
            raise _RefusedYaml(f"nested more than {MAX_NESTING_DEPTH} levels deep (through aliases)", node.start_mark)
        if isinstance(node, yaml.MappingNode):  # keys are scalars: the construction refused any other
            children = [(path + (key.value,), key, value) for key, value in node.value]
        elif isinstance(node, yaml.SequenceNode):
            children = [(path + (index,), item, item) for index, item in enumerate(node.value)]
        else:
            return
        for child_path, marked, child in children:
            entries += 1
            if entries > MAX_CONFIG_ENTRIES:
                raise _RefusedYaml(f"more than {MAX_CONFIG_ENTRIES} keys and list items (aliases counted at every use)",
                                   marked.start_mark)
            lines[child_path] = marked.start_mark.line + 1
            visit(child, child_path)

    if root is not None:
        visit(root, ())
    return lines


def _yaml_problem(error: yaml.YAMLError, text: str) -> tuple[str, int | None]:
    """``error`` as one line of text, and the line (1-based) of ``text`` it points at."""
    if isinstance(error, yaml.reader.ReaderError):
        line = len(YAML_LINE_BREAK.findall(text, 0, error.position)) + 1
        return f"malformed YAML: unacceptable character #x{error.character:04x} ({error.reason})", line
    if not isinstance(error, yaml.MarkedYAMLError):
        return f"malformed YAML: {' '.join(str(error).split())}", None
    mark = error.problem_mark or error.context_mark
    line = mark.line + 1 if mark else None
    message = error.problem or ""
    if error.context:
        context_line = error.context_mark.line + 1 if error.context_mark else line
        where = f" (line {context_line})" if context_line != line else ""
        message = f"{error.context}{where}: {message}" if message else error.context
    message = " ".join(message.split())
    return (message if isinstance(error, _RefusedYaml) else f"malformed YAML: {message}"), line


def _read_text(path: Path, kind: str) -> str:
    """The text of the config file ``path``: at most :data:`MAX_CONFIG_BYTES` of UTF-8, a byte-order mark allowed."""
    source = _shown_path(path)
    try:
        if path.exists() and not path.is_file() and not path.is_dir():  # a FIFO or a device would block or never end
            raise ConfigError(source, f"is not a regular file, so not a {kind}")
        with path.open("rb") as stream:
            raw = stream.read(MAX_CONFIG_BYTES + 1)
            size = os.fstat(stream.fileno()).st_size
    except FileNotFoundError:
        raise ConfigError(source, "file not found") from None
    except IsADirectoryError:
        raise ConfigError(source, f"is a folder, not a {kind}") from None
    except OSError as error:
        raise ConfigError(source, f"cannot read: {error.strerror or type(error).__name__}") from None
    except ValueError:
        raise ConfigError(source, "cannot read: the file name holds a NUL character") from None
    if len(raw) > MAX_CONFIG_BYTES:
        measured = f"is {size} bytes, more than" if size > MAX_CONFIG_BYTES else "is longer than"
        raise ConfigError(source, f"file {measured} the limit of {MAX_CONFIG_BYTES} bytes")
    bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    try:
        return raw[bom:].decode("utf-8")
    except UnicodeDecodeError as error:
        offset = bom + error.start
        raise ConfigError(source, f"not UTF-8 text (byte {offset})", line=raw.count(b"\n", 0, offset) + 1) from None


class _YamlFile:
    """One config file, read and parsed once: its data (a mapping) and the line of every key."""

    def __init__(self, path: Path, kind: str = "config file"):
        self.source = _shown_path(path)  # as error messages show it
        text = _read_text(path, kind)
        try:
            self.data, self.lines = _parse_yaml(text)
        except yaml.YAMLError as error:
            message, line = _yaml_problem(error, text)
            raise ConfigError(self.source, message, line=line) from None
        if not isinstance(self.data, dict):
            raise ConfigError(self.source, "must be a YAML mapping of keys to values")

    def line_of(self, key: Sequence) -> int | None:
        """The line of ``key``, or of its closest enclosing key that has one."""
        for end in range(len(key), 0, -1):
            if tuple(key[:end]) in self.lines:
                return self.lines[tuple(key[:end])]
        return None

    def check_kind(self, schema: type[BaseModel]) -> None:
        """Refuse a file of another kind than ``schema``'s (by its top-level keys), saying what to do with it."""
        expected = next(kind for kind, kind_schema in FILE_KINDS.items() if kind_schema is schema)
        found = file_kind(self.data)
        if found not in (None, expected):
            use = _USE_OF_KIND[found].format(file=shlex.quote(self.source))
            raise ConfigError(self.source, f"is a {found}, not a {expected}; {use}")

    def check_keys(self, schema: type[BaseModel]) -> None:
        """Raise :class:`ConfigError` at the first key of the file that is no key of ``schema`` (before any other
        check, so that a misspelt key is not reported as the missing key it was meant to be)."""
        key = _first_unknown_key(schema, self.lines)
        if key is not None:
            raise ConfigError(self.source, unknown_key(schema, key), key=_dotted(key), line=self.lines[key])


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """``"solver.max_iter=500"`` -> ``(("solver", "max_iter"), 500)``; the value is read as YAML."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError("--set", f"{text!r} is not KEY=VALUE")
    parts = tuple(key.strip().split("."))
    if not all(part.strip() for part in parts):
        raise ConfigError("--set", f"{key.strip()!r}: a key has an empty part (two dots, or a dot at an end); to give a "
                                   "key with dots in it, set the mapping above it, e.g. --set 'solver.ipopt={\"name\": 1}'")
    try:
        parsed, _ = _parse_yaml(value)
    except yaml.YAMLError as error:
        message, _ = _yaml_problem(error, value)
        raise ConfigError("--set", f"value {_shown(value)}: {message}", key=_dotted(parts)) from None
    return parts, parsed


def check_key_path(schema: type[BaseModel], key: Sequence[str]) -> None:
    """Raise :class:`ConfigError` from ``--set`` unless ``key`` names a field of ``schema`` (:func:`unknown_key`)."""
    problem = unknown_key(schema, key)
    if problem is not None:
        raise ConfigError("--set", problem, key=_dotted(key))


def unknown_key(schema: type[BaseModel], key: Sequence, prefix: Sequence = ()) -> str | None:
    """None if ``key`` names a field of ``schema``, descending into sections (any key inside a mapping such as
    ``solver.ipopt`` is taken); else the problem as a message says it: ``unknown key``, with the closest valid
    key as the whole key to write instead (:func:`_closest_key`): ``unknown key (did you mean
    solver.max_iter?)``. Every unknown key of a file, of ``--set``, of a sweep's grid and base, and of
    :meth:`TaskConfig.with_changes` is reported by this. ``prefix``: where ``schema`` sits in the file (a
    sweep's ``base``), which the suggestion repeats."""
    if _where_unknown(schema, key) is None:
        return None
    closest = _closest_key(schema, key)
    return "unknown key" + (f" (did you mean {_dotted((*prefix, *closest))}?)" if closest else "")


def _where_unknown(schema: type[BaseModel], key: Sequence) -> tuple[int, list[str]] | None:
    """The index of the first part of ``key`` that is no field of its section, and that section's fields (none
    where the part is under a value, such as a number or a list); None if every part is a field or the key
    reaches into a mapping."""
    sections: list[Any] = [schema]
    for index, part in enumerate(key):
        if any(_is_mapping(section) for section in sections):
            return None
        fields: dict[str, Any] = {}
        for section in sections:
            if isinstance(section, type) and issubclass(section, BaseModel):
                for name, field in section.model_fields.items():
                    fields.setdefault(name, []).append(field)
        if part not in fields:
            names = _Fields(fields)
            first = sections[0]
            names.primary = len(first.model_fields) if isinstance(first, type) and issubclass(first, BaseModel) else len(names)
            return index, names
        sections = [member for field in fields[part] for member in _settings_types(field.annotation)]
    return None


def _closest_key(schema: type[BaseModel], key: Sequence) -> tuple | None:
    """``key`` with each part that is no field replaced by the closest field of its section by
    ``difflib.get_close_matches``, cut before a part that has none close; None if the first wrong part has none."""
    replaced = False
    while (found := _where_unknown(schema, key)) is not None:
        index, fields = found
        names = _closest_names(str(key[index]), fields)
        if not names:
            return tuple(key[:index]) if replaced else None
        key, replaced = (*key[:index], names[0], *key[index + 1:]), True
    return tuple(key)


def _closest_names(name: str, fields: list[str]) -> list[str]:
    """``difflib.get_close_matches(name, fields, n=1, cutoff=0.5)``, first among the fields of the first section
    (:class:`_Fields`: arm26's, of the model's kinds), then among all."""
    primary = fields[:fields.primary] if isinstance(fields, _Fields) else fields
    return difflib.get_close_matches(name, primary, n=1, cutoff=0.5) or difflib.get_close_matches(name, fields, n=1, cutoff=0.5)


class _Fields(list):
    """A section's field names, those of its first kind (``primary`` of them) before those only other kinds have."""

    primary: int


def _first_unknown_key(schema: type[BaseModel], keys: Iterable[tuple]) -> tuple | None:
    """The first of ``keys`` (key paths, in file order) that is no field of the section it is in; a key
    under a value that is no section (a number given as a mapping) is left to the validation to describe."""
    for key in keys:
        if all(isinstance(part, str) for part in key):
            found = _where_unknown(schema, key)
            if found is not None and found[0] == len(key) - 1 and found[1]:
                return key
    return None


def _key_paths(data: dict, prefix: tuple = ()) -> Iterator[tuple]:
    """Every key path of the nested mapping ``data``, a section before its keys."""
    for name, value in data.items():
        yield (*prefix, name)
        if isinstance(value, dict):
            yield from _key_paths(value, (*prefix, name))


def _settings_types(annotation: Any) -> list[Any]:
    """The section types inside ``annotation`` (``X | None`` -> ``[X]``; the model's union of kinds -> one per
    kind: a key is known if a model of some kind has it, and the validation of the kind given refuses the
    others), else ``[annotation]``."""
    if get_origin(annotation) is Annotated:
        return _settings_types(get_args(annotation)[0])
    if get_origin(annotation) is Union or type(annotation).__name__ == "UnionType":
        members = [member for argument in get_args(annotation) for member in _settings_types(argument)]
        sections = [member for member in members if isinstance(member, type) and issubclass(member, BaseModel)]
        return sections or [annotation]
    return [annotation]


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


def load_sweep_config(sweep_path: str | Path, overrides: Iterable[str] = ()) -> SweepConfig:
    """Read, override and validate a sweep file (and its model file) into a :class:`SweepConfig`.

    The trials' own values are validated by :func:`validate_trial`, before anything runs."""
    return _load(SweepConfig, Path(sweep_path), None, overrides)


def load_config(
    path: str | Path, model_path: str | Path | None = None, overrides: Iterable[str] = ()
) -> TaskConfig | SweepConfig:
    """A task file or a sweep file, whichever ``path`` is by its top-level keys (:func:`file_kind`), read once
    and validated as :func:`load_task` or :func:`load_sweep_config` does."""
    return _load(None, Path(path), model_path, overrides)


def load_model(path: str | Path) -> AnyModelConfig:
    """A model file on its own (``fittsctl model check``), validated as a task's ``model:`` is; a
    :class:`ConfigError` naming the file, key and line otherwise. A folder means its ``model.yaml``."""
    path = Path(path)
    if path.is_dir():
        path = path / "model.yaml"
    if not path.exists():
        raise ConfigError(_shown_path(path), "file not found")
    model_file = _YamlFile(path, "model file")
    schema = _model_file_schema(model_file)
    try:
        return schema.model_validate(_with_resolved_folder(model_file.data, path.parent))
    except ValidationError as error:
        key, message = _described(error, schema)
        key = key[1:] if key[:1] == ("model",) else key
        raise ConfigError(model_file.source, message, key=_dotted(key), line=model_file.line_of(key)) from None


FILE_KINDS: dict[str, type[BaseModel]] = {"task file": TaskConfig, "sweep file": SweepConfig, "model file": ArmModelConfig}
"""The kinds of config file, by the schema each is validated against."""
_USE_OF_KIND = {
    "task file": "run it with fittsctl plan {file} or fittsctl mpc {file}",
    "sweep file": "run it with fittsctl sweep {file}",
    "model file": "a task or sweep file names it in its model key, or pass it as --model {file}",
}


def file_kind(data: dict) -> str | None:
    """The kind of config file (a key of :data:`FILE_KINDS`) whose own top-level keys, which no other kind
    has, ``data`` holds: a sweep's ``modes``, ``base``, ``grid``; a task's ``start``, ``target``, ``radius``...;
    a model's ``skeleton``, ``muscles``. None if it holds none, or those of more than one kind."""
    kinds = [kind for kind in FILE_KINDS if set(data) & _own_keys(kind)]
    return kinds[0] if len(kinds) == 1 else None


def _own_keys(kind: str) -> set[str]:
    """The top-level keys of the config file kind ``kind`` that no other kind has."""
    others = [schema for other, schema in FILE_KINDS.items() if other != kind]
    return {key for key in FILE_KINDS[kind].model_fields if all(key not in schema.model_fields for schema in others)}


def _load(schema: type[BaseModel] | None, path: Path, model_path: str | Path | None, overrides: Iterable[str]):
    """``path`` validated against ``schema`` (None: the task or sweep schema, whichever the file is)."""
    config_file = _YamlFile(path)
    data = config_file.data
    if schema is None:
        schema = SweepConfig if file_kind(data) == "sweep file" else TaskConfig
    config_file.check_kind(schema)
    config_file.check_keys(schema)
    parsed_overrides = [parse_override(text) for text in overrides]
    for key, _ in parsed_overrides:
        check_key_path(schema, key)
    named_by_file = "name" not in data
    data.setdefault("name", path.stem)

    model_file = None
    if model_path is not None:
        model_file = _YamlFile(Path(model_path), "model file")
    elif isinstance(data.get("model"), str):
        model_path = path.parent / data["model"]
        line = config_file.line_of(["model"])
        shown = _shown_path(model_path)
        if model_path.is_dir():
            raise ConfigError(config_file.source, f"{shown} is a folder, not a model file", key="model", line=line)
        if not model_path.exists():
            raise ConfigError(config_file.source, f"{shown}: file not found", key="model", line=line)
        model_file = _YamlFile(model_path, "model file")
    elif "model" not in data:
        raise ConfigError(config_file.source, "required: a path to a model file, or pass --model", key="model")
    if model_file is not None:
        _model_file_schema(model_file)
        data["model"] = _with_resolved_folder(model_file.data, Path(model_path).parent)
    elif isinstance(data.get("model"), dict):
        data["model"] = _with_resolved_folder(data["model"], path.parent)
    apply_overrides(data, parsed_overrides)
    unstorable = _unstorable_text(data)
    if unstorable is not None:
        key, problem = unstorable
        override = next((override for override, _ in parsed_overrides if key[: len(override)] == override), None)
        if override is not None:
            raise ConfigError("--set", problem, key=_dotted(key))
        if key[:1] == ("model",) and model_file is not None:
            raise ConfigError(model_file.source, problem, key=_dotted(key[1:]), line=model_file.line_of(key[1:]))
        raise ConfigError(config_file.source, problem, key=_dotted(key), line=config_file.line_of(key))

    try:
        return schema.model_validate(data)
    except ValidationError as error:
        key, message = _described(error, schema)
        for override, _ in parsed_overrides:
            if key[: len(override)] == override:
                raise ConfigError("--set", message, key=_dotted(key)) from None
        if key[:1] == ("model",) and model_file is not None:
            raise ConfigError(model_file.source, message, key=_dotted(key[1:]), line=model_file.line_of(key[1:])) from None
        if key == ("name",) and named_by_file:
            message += "; the name defaults to the file's, so set 'name:' in the file"
        raise ConfigError(config_file.source, message, key=_dotted(key), line=config_file.line_of(key)) from None


def _model_file_schema(model_file: _YamlFile) -> type[BaseModel]:
    """The config class of a model file by its ``kind``, once the file is known to be a model file and to hold
    only that kind's keys; a :class:`ConfigError` naming the file, key and line otherwise."""
    model_file.check_kind(ArmModelConfig)
    try:
        schema = model_config_type(model_file.data)
    except _KeyedError as error:
        raise ConfigError(model_file.source, str(error), key="kind", line=model_file.line_of(["kind"])) from None
    model_file.check_keys(schema)
    return schema


def _with_resolved_folder(model: dict, relative_to: Path) -> dict:
    """A ``kind: casadi`` model mapping with its ``folder`` made absolute (relative to the file that gave it),
    so that the resolved config a run stores finds the functions from anywhere; others unchanged."""
    if _kind_of(model) != "casadi" or not isinstance(model.get("folder", "."), str):
        return model
    return {**model, "folder": str((relative_to / model.get("folder", ".")).resolve())}


WITH_CHANGES_SOURCE = "with_changes"
"""The source an error of :meth:`TaskConfig.with_changes` names (the CLI's overrides name ``--set``)."""


def _overridden(schema: type[BaseModel], data: dict, overrides: list[tuple[tuple[str, ...], Any]], source: str):
    """``data`` (a valid config's dump) with ``overrides`` applied and validated: the checks of ``--set``
    (known key, storable text, the schema), each error one :class:`ConfigError` from ``source``."""
    for key, _ in overrides:
        try:
            check_key_path(schema, key)
        except ConfigError as error:
            raise ConfigError(source, error.message, key=error.key) from None
    apply_overrides(data, overrides)
    unstorable = _unstorable_text(data)
    if unstorable is not None:
        key, problem = unstorable
        raise ConfigError(source, problem, key=_dotted(key))
    try:
        return schema.model_validate(data)
    except ValidationError as error:
        key, message = _described(error, schema)
        raise ConfigError(source, message, key=_dotted(key)) from None


_REPLACED_WHOLE = {("start",)}
"""Sections that are one choice (``start``: ``hand`` or ``joints``), which a mapping replaces."""


def _flattened(changes) -> list[tuple[tuple[str, ...], Any]]:
    """``(key path, value)`` pairs with every mapping value split into one pair per key it names, so a
    mapping merges into its section instead of replacing it (but for :data:`_REPLACED_WHOLE`)."""
    pairs = []
    for key, value in changes:
        if isinstance(value, dict) and value and key not in _REPLACED_WHOLE:
            pairs += _flattened(((*key, str(name)), item) for name, item in value.items())
        else:
            pairs.append((key, value))
    return pairs


def _yaml_like(value: Any) -> Any:
    """``value`` as YAML would give it: tuples as lists, settings as mappings, and numpy arrays and
    numbers (anything with ``tolist``) as lists and Python numbers."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_yaml_like(item) for item in value]
    if isinstance(value, dict):
        return {key: _yaml_like(item) for key, item in value.items()}
    return value


def _unstorable_text(data: Any, key: tuple = ()) -> tuple[tuple, str] | None:
    """The first text in ``data`` (a key or a value) that cannot be stored in a run folder: one holding a
    NUL character or a lone surrogate (not UTF-8). HDF5 and the YAML copy could not hold it."""
    if isinstance(data, str):
        if "\x00" in data:
            return key, "text with a NUL character cannot be stored"
        try:
            data.encode("utf-8")
        except UnicodeEncodeError:
            return key, "text that is not valid Unicode (a lone surrogate) cannot be stored"
        return None
    if isinstance(data, dict):
        for name, value in data.items():
            found = _unstorable_text(name, key + (name,)) if isinstance(name, str) else None
            found = found or _unstorable_text(value, key + (name,))
            if found:
                return found
    if isinstance(data, list):
        for index, value in enumerate(data):
            if found := _unstorable_text(value, key + (index,)):
                return found
    return None


def validate_trial(sweep_path: Path, data: dict, trial_id: str, grid_keys: Sequence[str]) -> TaskConfig:
    """One sweep trial's task (``base`` + grid values + model + mpc) as a :class:`TaskConfig`; an error names
    the trial and the line of the grid key or ``base`` key it comes from."""
    try:
        return TaskConfig.model_validate(data, context={WITHIN_SWEEP: True})
    except ValidationError as error:
        key, message = _described(error, TaskConfig)
        sweep_file = _YamlFile(sweep_path)
        grid_key = next((grid for grid in grid_keys if key[: len(grid.split("."))] == tuple(grid.split("."))), None)
        line = sweep_file.line_of(("grid", grid_key)) if grid_key else sweep_file.line_of(("base", *key))
        raise ConfigError(sweep_file.source, f"trial {trial_id}: {message}", key=_dotted(key), line=line) from None


def _described(error: ValidationError, schema: type[BaseModel]) -> tuple[tuple, str]:
    """The key and a one-line message of the first problem in ``error`` (validating ``schema``), an unknown key
    first: it is the cause of a missing key it was meant to be."""
    problems = error.errors()
    problem = next((problem for problem in problems if problem["type"] == "extra_forbidden"), problems[0])
    key = tuple(part for index, part in enumerate(problem["loc"])
                if not (index == 1 and problem["loc"][0] == "model" and part in MODEL_CONFIGS))  # the union's tag
    message = problem["msg"]
    if problem["type"] == "value_error":
        cause = problem.get("ctx", {}).get("error")
        if isinstance(cause, _KeyedError):
            key = cause.key
        message = str(cause) if cause is not None else message.removeprefix("Value error, ")
    elif problem["type"] == "extra_forbidden":
        tag = problem["loc"][1] if len(problem["loc"]) > 1 and problem["loc"][0] == "model" else None
        other_kind = f"unknown key (a key of another model kind; this model is {tag})" if tag in MODEL_CONFIGS else "unknown key"
        message = unknown_key(schema, key) or other_kind
    elif problem["type"] == "missing":
        message = "required key is missing"
    else:
        message = f"{_shown(problem.get('input'))}: {message}"
    extra = len(problems) - 1
    if extra:
        message += f" (and {extra} more problem{'s' if extra > 1 else ''})"
    return key, message


def _shown(value: Any) -> str:
    """A value as it reads in a one-line message: strings quoted (so escaped), at most 60 characters."""
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _shown_path(path: str | Path) -> str:
    """A path as it reads in a one-line message: quoted (so escaped) if it holds an unprintable character."""
    text = str(path)
    return text if text.isprintable() else repr(text)


def _dotted(key: Sequence) -> str:
    """A key path as ``a.b.0``; a part with an unprintable character is quoted, so the message stays one line."""
    parts = [str(part) if str(part).isprintable() else repr(part) for part in key]
    return ".".join(parts) or "(top level)"
