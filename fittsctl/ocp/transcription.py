"""Trapezoidal direct collocation of a reach: the part of the plan NLP that every formulation shares.

Free final time ``T``, ``N`` intervals, ``N + 1`` points. The transcription owns the states
``x_0..x_N``, the activations ``u_0..u_N`` and ``T``, the trapezoidal dynamics defects, the boundary
conditions (start at rest, end at rest on the target), the bounds, the cost ``k_u * effort + k_t * T``
and the parameters. A :class:`Formulation` (implementations in :mod:`fittsctl.ocp.formulations`) adds its own parameters, variables,
constraints and effort terms through :meth:`TrapezoidalTranscription.parameter`, :meth:`variable`,
:meth:`path_constraint`, :meth:`terminal_constraint` and :meth:`add_effort`.

The layout is fixed, so that a solution fits as the warm start of the next solve:
decision ``[x, u, the formulation's variables, T]``; constraints ``[dynamics, the formulation's path
constraints, start at rest, end at rest, target, the formulation's terminal constraints]``. Each
parameter is declared once, by name, with the function that reads its value from :class:`PlanParameters`.

Constraints and effort terms that repeat along the movement are declared ``per`` interval or point (one
equal chunk each, in order): :attr:`TrapezoidalTranscription.stages` lists them, so that
:mod:`fittsctl.ocp.structure` can evaluate their derivatives one interval (or point) at a time.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from fittsctl.config import AnyModelConfig, InitialGuess, TaskConfig
from fittsctl.ocp import trapezoid
from fittsctl.kinematics import N_HAND_AXES
from fittsctl.models.arm import ArmModel

ACTIVATION_MIN = 0.001
ACTIVATION_MAX = 1.0
DURATION_BOUNDS_S = (0.01, 10.0)
MIN_REPLAN_GUESS_S = 0.05
EFFORT_SCALE = 1e3
Per = Literal["interval", "point"]
"""What one chunk of a repeated constraint or effort term belongs to: an interval (N chunks) or a point (N + 1)."""


@dataclass(frozen=True)
class PlanParameters:
    """Everything that may change between two solves of one NLP."""

    start_state: np.ndarray
    """State ``x_0`` (n_states,): rad, rad/s, then the model's internal states. A first plan (``start_activation``
    None) fixes only the joint angles and velocities; its internal states are the first guess's."""
    target: np.ndarray
    """Target centre (2,), m."""
    radius: float
    """Target radius (m); end-point position std per axis <= radius / 2."""
    velocity_accuracy: float
    """End-point velocity bound (m/s); velocity std per axis <= velocity_accuracy / 2."""
    motor_noise_std: float
    """Continuous-time relative motor noise std sigma_m."""
    initial_covariance: np.ndarray
    """``P_0`` (n_states, n_states)."""
    k_u: float
    """Effort weight."""
    k_t: float
    """Duration weight (1/s)."""
    model_parameters: np.ndarray
    """The arm's parameter vector p (:func:`fittsctl.models.arm.parameter_values`): the model config's numbers."""
    model_config: AnyModelConfig
    """The model config the parameters are of: its posture for the target is the first guess's end posture."""
    sensory_noise_std: tuple[float, float] = (0.0, 0.0)
    """Continuous-time stds ``(sigma_p, sigma_v)`` of the sensed hand position (m) and velocity (m/s):
    the feedback plan's sensory noise (docs/MODEL.md, "Sensing")."""
    excitation_margin: float = 0.0
    """c of the feedback plan's command bounds (the commands stay c feedback stds inside [0.001, 1])."""
    start_activation: np.ndarray | None = None
    """``None``: start at rest, ``f(x_0, u_0, 0) = 0`` with ``u_0`` (and the model's internal states of ``x_0``)
    free (first plan). Otherwise ``u_0`` is fixed to this (n_muscles,) command, ``x_0`` to ``start_state``, and the
    start need not be at rest (a replan in MPC)."""

    @property
    def target_posture_rad(self) -> np.ndarray:
        """The model's joint angles (n_joints,) for the hand at ``target`` (rad)."""
        return np.array(self.model_config.posture_for(self.target))


@dataclass(frozen=True)
class WarmStart:
    """A point of the NLP, primal and dual, in its own layout: a first guess or a previous solution."""

    primal: np.ndarray
    bound_multipliers: np.ndarray
    constraint_multipliers: np.ndarray


@dataclass(frozen=True)
class FeedbackLaw:
    """The feedback of a plan, ``e_i = u_i + K_i (s_i - s_bar_i)`` on the sensed hand position and velocity."""

    gain: np.ndarray
    """K (K points, n_muscles, 4 sensed): command per m (position) and per m/s (velocity)."""
    sensed_mean: np.ndarray
    """s_bar (K, 4): the planned hand position (m) and velocity (m/s)."""
    command_std: np.ndarray
    """(K, n_muscles): std of each muscle's command from feedback, sqrt of diag(K (S P S^T + Sigma_s) K^T)."""


@dataclass(frozen=True)
class FirstGuess:
    """Where a plan's solve started: recorded with the plan (``/solver`` attributes ``first_guess*``)."""

    source: str
    """``initial_guess``: the task's ``initial_guess`` keys; ``open-loop optimum``: the open-loop plan of the same
    task (with K = 0 for the feedback plan); where the task's radius is infeasible open loop,
    ``feedback plan at a larger radius``: the feedback plan at ``radius_m``, the smallest feasible radius tried,
    itself solved from the open-loop optimum there (``open-loop optimum at a larger radius`` if that failed)."""
    radius_m: float = float("nan")
    """Radius (m) of the open-loop plan the guess came from; NaN for ``initial_guess``."""
    iterations: int = 0
    """IPOPT iterations of the solves made to find the guess (failed ones included)."""
    solve_time_s: float = 0.0
    """Their wall time, s."""


@dataclass(frozen=True)
class PlanSolution:
    """One solve: the planned trajectory with its covariances and how IPOPT got there."""

    time: np.ndarray
    """Point times (K,), s."""
    state: np.ndarray
    """(K, n_states): rad, rad/s, then the model's internal states."""
    activation: np.ndarray
    """(K, n_muscles): the commands (the activations, or the excitations of a model with activation dynamics)."""
    covariance: np.ndarray
    """State covariance (K, n_states, n_states) from the propagation; ``covariance[0]`` is ``P_0``."""
    duration: float
    """Movement duration T, s."""
    objective: float
    success: bool
    return_status: str
    iterations: int
    solve_time_s: float
    warm_start: WarmStart = field(repr=False)
    evaluation_time_s: float = 0.0
    """Of ``solve_time_s``, the wall time in the NLP's functions (cost, constraints and their derivatives); the
    rest is IPOPT itself and its linear solver."""
    formulation_values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """The formulation's own variables by block name, physical values shaped as
    :meth:`TrapezoidalTranscription.unpack` gives them (e.g. ``covariance`` (N, 10))."""
    terminal_multipliers: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """IPOPT's multiplier of each of the formulation's terminal constraints, by block name, one entry per
    constraint row (e.g. ``position_variance`` (2,), per hand axis): see
    :meth:`TrapezoidalTranscription.terminal_multipliers` for the sign convention and units."""
    feedback: FeedbackLaw | None = field(default=None, repr=False)
    """The planned feedback law; ``None`` for an open-loop plan."""
    first_guess: FirstGuess | None = None
    """How this solve was started; ``None`` for a warm-started replan."""


@dataclass(frozen=True)
class TrajectoryGuess:
    """A guessed mean movement over the N + 1 points, from which a formulation guesses its own variables."""

    state: np.ndarray
    """(K, n_states)."""
    activation: np.ndarray
    """(K, n_muscles)."""
    duration: float
    """T, s."""
    previous: PlanSolution | None = None
    """For a replan: the solution this guess was shifted from (its formulation values included)."""
    elapsed_s: float = 0.0
    """For a replan: how far ``previous`` was moved forward (s)."""


class Formulation(ABC):
    """How a plan treats the noise: what it adds to the shared transcription, and how its own variables
    are guessed and read back. A new formulation subclasses this; nothing else in the NLP changes."""

    name: str
    """Short name: the task key ``formulation`` that selects it, recorded with every plan."""
    activation_bounds: tuple[float, float] = (ACTIVATION_MIN, ACTIVATION_MAX)
    """Bounds of the mean commands u; a formulation whose constraints imply them relaxes them."""
    ipopt_defaults: dict[str, float] = {"constr_mult_init_max": 0.0}
    """IPOPT options this formulation needs, applied before the task's own ``solver.constr_mult_init_max`` and
    ``solver.ipopt``. The multipliers start at zero, which avoids ~50 heavily regularized first iterations of a
    plan from the task's first guess."""
    first_solve_box: dict[str, float] = {}
    """``|v| <= b`` on the named blocks of this formulation's variables for its first solve from the open-loop
    optimum (:func:`fittsctl.ocp.problem.solve_first_plan`), which is solved again without them where one is
    reached; none by default."""
    compile_break_even_solves: int = 50
    """Solves of this formulation's NLP in one run from which compiling its derivatives first (and then
    solving compiled) ends the run sooner than solving on CasADi's virtual machine while it compiles in the
    background (:func:`fittsctl.ocp.compilation.compile_choice`); measured per formulation."""

    @classmethod
    @abstractmethod
    def for_task(cls, model: ArmModel, task: TaskConfig) -> Formulation:
        """The formulation of ``task``'s settings for the arm ``model``."""

    @classmethod
    @abstractmethod
    def task_key(cls, task: TaskConfig) -> str:
        """The settings of ``task`` that change the NLP this formulation builds (NLPs are cached by them)."""

    @abstractmethod
    def declare(self, nlp: TrapezoidalTranscription) -> None:
        """Add this formulation's parameters, variables, constraints and effort terms to ``nlp``."""

    @abstractmethod
    def guess(self, nlp: TrapezoidalTranscription, trajectory: TrajectoryGuess, parameters: PlanParameters) -> dict[str, np.ndarray]:
        """Physical values of this formulation's variables along a guessed mean movement, by block name."""

    @abstractmethod
    def covariance(self, nlp: TrapezoidalTranscription, values: dict[str, np.ndarray], parameters: PlanParameters) -> np.ndarray:
        """The state covariance (K, n_states, n_states) of a solution, from its unpacked values."""

    def feedback_law(self, nlp: TrapezoidalTranscription, values: dict[str, np.ndarray], parameters: PlanParameters) -> FeedbackLaw | None:
        """The planned feedback of a solution, from its unpacked values; ``None`` without feedback."""
        return None


@dataclass(frozen=True)
class _VariableBlock:
    name: str
    symbol: ca.SX
    """The NLP's own (scaled) variables, shape (rows, columns): one column per point or interval."""
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    """Physical value = scale * NLP value, per row."""


@dataclass(frozen=True)
class _ConstraintBlock:
    name: str
    expression: ca.SX
    lower: np.ndarray
    upper: np.ndarray
    per: Per | None = None


@dataclass(frozen=True)
class Stage:
    """The constraint rows and effort terms that repeat once per interval (or point), chunk by chunk."""

    per: Per
    rows: np.ndarray
    """(chunks, rows per chunk): the constraint rows (indices into ``g``) of each chunk."""
    objective: ca.SX | None
    """(chunks, 1): each chunk's share of the cost ``f``, or ``None``."""


@dataclass(frozen=True)
class _Parameter:
    name: str
    symbol: ca.SX
    value: Callable[[PlanParameters], object]


def _slices(kind: str, sizes: list[tuple[str, int]]) -> dict[str, slice]:
    """Consecutive slices of named blocks of the given sizes; a name may appear once."""
    slices: dict[str, slice] = {}
    offset = 0
    for name, size in sizes:
        if name in slices:
            raise ValueError(f"{kind} block {name!r} declared twice")
        slices[name] = slice(offset, offset + size)
        offset += size
    return slices


class TrapezoidalTranscription:
    """The plan NLP of one arm, number of intervals and formulation, as a CasADi NLP with bounds.

    :attr:`nlp` (``x``, ``p``, ``f``, ``g``) is handed to a solver; :meth:`bounds`, :meth:`parameter_vector`,
    :meth:`pack` and :meth:`unpack` translate between it and plan quantities.
    """

    def __init__(self, model: ArmModel, intervals: int, formulation: Formulation):
        self.intervals, self.formulation = intervals, formulation
        self.points = intervals + 1
        self._parameters: list[_Parameter] = []
        self._formulation_variables: list[_VariableBlock] = []
        self._path_constraints: list[_ConstraintBlock] = []
        self._terminal_constraints: list[_ConstraintBlock] = []
        self._effort_terms: list[ca.SX] = []

        self.model = model.at(self.parameter("model", model.functions.parameter_count, lambda p: p.model_parameters))
        """The arm at the NLP's parameter ``model`` (its p): one NLP for every value of the model's parameters."""
        self.layout = model.layout
        """The model's names and sizes."""
        self.states = ca.SX.sym("x", self.layout.n_states, self.points)
        self.activations = ca.SX.sym("u", self.layout.n_muscles, self.points)
        self.duration = ca.SX.sym("T")
        self.dt = self.duration / intervals
        zero_noise = ca.DM.zeros(self.layout.n_muscles)
        self.rates = [self.model.dynamics(self.states[:, i], self.activations[:, i], zero_noise) for i in range(self.points)]
        """``f(x_i, u_i, 0)`` at every point."""

        target = self.parameter("target", N_HAND_AXES, lambda p: p.target)
        formulation.declare(self)
        k_u = self.parameter("k_u", 1, lambda p: p.k_u)
        k_t = self.parameter("k_t", 1, lambda p: p.k_t)
        self._assemble(target, k_u, k_t)

    # --- what a formulation calls -----------------------------------------------------------

    def parameter(self, name: str, size: int, value: Callable[[PlanParameters], object]) -> ca.SX:
        """Declare an NLP parameter of ``size`` entries, read from a :class:`PlanParameters` by ``value``."""
        if any(existing.name == name for existing in self._parameters):
            raise ValueError(f"parameter {name!r} declared twice")
        symbol = ca.SX.sym(name, size)
        self._parameters.append(_Parameter(name, symbol, value))
        return symbol

    def variable(self, name: str, rows: int, columns: int, lower=-np.inf, upper=np.inf, scale=1.0) -> ca.SX:
        """Declare a block of decision variables (rows x columns, one column per point or interval) and
        return its physical value ``scale * v``; ``scale`` (positive, scalar or per row) puts the NLP's
        ``v`` near order one. ``lower`` and ``upper`` bound the physical value (scalars or per row)."""
        symbol = ca.SX.sym(name, rows, columns)
        row_scale = np.broadcast_to(np.asarray(scale, dtype=float), (rows,)).copy()
        if np.any(row_scale <= 0):
            raise ValueError(f"variable {name!r}: scale must be positive")

        def scaled_bound(bound) -> np.ndarray:
            per_row = np.broadcast_to(np.asarray(bound, dtype=float), (rows,)) / row_scale
            return np.tile(per_row, columns)

        self._formulation_variables.append(
            _VariableBlock(name, symbol, scaled_bound(lower), scaled_bound(upper), row_scale)
        )
        if np.all(row_scale == 1.0):
            return symbol
        return ca.diag(ca.DM(row_scale)) @ symbol

    def path_constraint(self, name: str, expression: ca.SX, lower=0.0, upper=0.0, per: Per | None = None) -> None:
        """Constraints along the movement (placed after the dynamics defects). With ``per``, ``expression``
        is the vertcat of one equal chunk per interval or point, in order."""
        self._path_constraints.append(self._constraint(name, expression, lower, upper, per))

    def terminal_constraint(self, name: str, expression: ca.SX, lower=0.0, upper=0.0) -> None:
        """Constraints on the end of the movement (placed after the target)."""
        self._terminal_constraints.append(self._constraint(name, expression, lower, upper))

    def add_effort(self, terms: ca.SX, per: Per | None = None) -> None:
        """Further effort, added to ``1e3 sum|u_i|^2 / 2 dt`` before the weight ``k_u`` is applied (so it
        must carry its own factors, e.g. :data:`EFFORT_SCALE` / 2 * dt): the sum of ``terms``, with ``per``
        one term per interval or point, in order."""
        if per is not None and terms.numel() != self._chunks(per):
            raise ValueError(f"effort per {per} needs {self._chunks(per)} terms, got {terms.numel()}")
        self._effort_terms.append((ca.vec(terms), per))

    def _chunks(self, per: Per) -> int:
        return self.intervals if per == "interval" else self.points

    def _constraint(self, name: str, expression: ca.SX, lower, upper, per: Per | None = None) -> _ConstraintBlock:
        size = expression.numel()
        if per is not None and size % self._chunks(per):
            raise ValueError(f"constraint {name!r} per {per}: {size} rows are not {self._chunks(per)} equal chunks")
        return _ConstraintBlock(name, expression, np.broadcast_to(lower, size).astype(float),
                                np.broadcast_to(upper, size).astype(float), per)

    # --- assembly ---------------------------------------------------------------------------

    def _assemble(self, target: ca.SX, k_u: ca.SX, k_t: ca.SX) -> None:
        model, intervals, final_state = self.model, self.intervals, self.states[:, self.intervals]
        dynamics = ca.vertcat(*(
            trapezoid.defect(self.states[:, i], self.states[:, i + 1], self.rates[i], self.rates[i + 1], self.dt)
            for i in range(intervals)
        ))
        constraints = [
            self._constraint("dynamics", dynamics, 0.0, 0.0, per="interval"),
            *self._path_constraints,
            self._constraint("start_rest", self.rates[0][self.layout.n_joints:], 0.0, 0.0),
            self._constraint("end_rest", self.rates[intervals], 0.0, 0.0),
            self._constraint("target", model.hand_position(final_state) - target, 0.0, 0.0),
            *self._terminal_constraints,
        ]
        self.constraint_slices = _slices("constraint", [(block.name, block.expression.numel()) for block in constraints])
        self.terminal_constraint_names = tuple(block.name for block in self._terminal_constraints)
        """Names of the formulation's terminal constraint blocks, in layout order."""
        self._lbg = np.concatenate([block.lower for block in constraints])
        self._ubg = np.concatenate([block.upper for block in constraints])

        layout = self.layout
        internal = layout.n_states - layout.n_mechanical
        # an internal state (an activation) stays within the commands' range
        state_lower = np.tile([*layout.joint_lower_rad, *[-np.inf] * layout.n_joints, *[ACTIVATION_MIN] * internal], self.points)
        state_upper = np.tile([*layout.joint_upper_rad, *[np.inf] * layout.n_joints, *[ACTIVATION_MAX] * internal], self.points)
        activation_size = layout.n_muscles * self.points
        self.formulation_blocks = tuple(block.name for block in self._formulation_variables)
        """Names of the formulation's variable blocks, in layout order."""
        self._variables = [
            _VariableBlock("state", self.states, state_lower, state_upper, np.ones(layout.n_states)),
            _VariableBlock("activation", self.activations, np.full(activation_size, self.formulation.activation_bounds[0]),
                           np.full(activation_size, self.formulation.activation_bounds[1]), np.ones(layout.n_muscles)),
            *self._formulation_variables,
            _VariableBlock("duration", self.duration, np.array([DURATION_BOUNDS_S[0]]),
                           np.array([DURATION_BOUNDS_S[1]]), np.ones(1)),
        ]
        self.variable_slices = _slices("variable", [(block.name, block.symbol.numel()) for block in self._variables])
        self._lbx = np.concatenate([block.lower for block in self._variables])
        self._ubx = np.concatenate([block.upper for block in self._variables])
        self.n_variables, self.n_constraints = self._lbx.size, self._lbg.size

        effort_terms = [(EFFORT_SCALE / 2 * self.dt * ca.sum1(self.activations**2).T, "point"), *self._effort_terms]
        self.stages = self._stages(constraints, k_u, effort_terms)
        """The repeated rows and effort terms, by what a chunk belongs to (see :class:`Stage`)."""
        self.objective_remainder = k_u * sum((ca.sum1(terms) for terms, per in effort_terms if per is None), ca.SX(0)) \
            + k_t * self.duration
        """The cost outside the stages: ``f`` = this + the stages' objectives."""
        staged_cost = sum((ca.sum1(stage.objective) for stage in self.stages if stage.objective is not None), ca.SX(0))
        self.nlp = {
            "x": ca.vertcat(*(ca.vec(block.symbol) for block in self._variables)),
            "p": ca.vertcat(*(parameter.symbol for parameter in self._parameters)),
            "f": staged_cost + self.objective_remainder,
            "g": ca.vertcat(*(block.expression for block in constraints)),
        }

    def _stages(self, constraints: list[_ConstraintBlock], k_u: ca.SX, effort_terms: list[tuple[ca.SX, Per | None]]) -> tuple[Stage, ...]:
        stages = []
        for per in ("interval", "point"):
            chunks = self._chunks(per)
            rows = [np.arange(self.constraint_slices[block.name].start, self.constraint_slices[block.name].stop).reshape(chunks, -1)
                    for block in constraints if block.per == per]
            efforts = [terms for terms, term_per in effort_terms if term_per == per]
            if not rows and not efforts:
                continue
            stages.append(Stage(
                per,
                np.hstack(rows) if rows else np.zeros((chunks, 0), dtype=int),
                k_u * sum(efforts[1:], efforts[0]) if efforts else None,
            ))
        return tuple(stages)

    # --- translation between plan quantities and the NLP ---------------------------------------

    def parameter_vector(self, parameters: PlanParameters) -> np.ndarray:
        """The NLP's parameter vector for ``parameters``, in declaration order."""
        values = []
        for parameter in self._parameters:
            value = np.ravel(np.asarray(parameter.value(parameters), dtype=float))
            if value.size != parameter.symbol.numel():
                raise ValueError(f"parameter {parameter.name!r} has {value.size} entries, expected {parameter.symbol.numel()}")
            values.append(value)
        return np.concatenate(values)

    def bounds(self, parameters: PlanParameters, box: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(lbx, ubx, lbg, ubg)``: the joint angles and velocities of ``x_0`` fixed to the start state (the
        model's internal states held at rest by the start-at-rest constraint); for a replan all of ``x_0`` and
        ``u_0`` fixed to the applied command, and the start-at-rest constraint released. ``box``: ``|v| <= b``
        (physical values) on the named variable blocks as well, for this solve."""
        lbx, ubx, lbg, ubg = self._lbx.copy(), self._ubx.copy(), self._lbg.copy(), self._ubg.copy()
        for name, bound in (box or {}).items():
            block, where = self._block(name), self.variable_slices[name]
            scaled = bound / np.tile(block.scale, block.symbol.shape[1])
            lbx[where], ubx[where] = np.maximum(lbx[where], -scaled), np.minimum(ubx[where], scaled)
        state_start = self.variable_slices["state"].start
        fixed = self.layout.n_mechanical if parameters.start_activation is None else self.layout.n_states
        lbx[state_start:state_start + fixed] = ubx[state_start:state_start + fixed] = parameters.start_state[:fixed]
        if parameters.start_activation is not None:
            activation_start = self.variable_slices["activation"].start
            first_activation = slice(activation_start, activation_start + self.layout.n_muscles)
            lbx[first_activation] = ubx[first_activation] = parameters.start_activation
            lbg[self.constraint_slices["start_rest"]] = -np.inf
            ubg[self.constraint_slices["start_rest"]] = np.inf
        return lbx, ubx, lbg, ubg

    def reaches_box(self, decision: np.ndarray, box: Mapping[str, float]) -> bool:
        """Whether a variable of a block named in ``box`` is at its bound ``b`` there (within 0.1 %)."""
        values = self.unpack(decision)
        return any(np.max(np.abs(values[name]), initial=0.0) >= (1 - 1e-3) * bound for name, bound in box.items())

    def _block(self, name: str) -> _VariableBlock:
        return next(block for block in self._variables if block.name == name)

    def pack(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """A decision vector from physical values by block name, each shaped (columns, rows): one row per
        point or interval (``state`` (K, n_states), ``activation`` (K, n_muscles), ``duration`` a scalar)."""
        parts = []
        for block in self._variables:
            rows = block.symbol.shape[0]
            value = np.asarray(values[block.name], dtype=float).reshape(-1, rows)
            parts.append((value / block.scale).ravel())
        return np.concatenate(parts)

    def unpack(self, decision: np.ndarray) -> dict[str, np.ndarray]:
        """Physical values by block name from a decision vector, shaped as :meth:`pack` takes them."""
        values = {}
        for block in self._variables:
            rows = block.symbol.shape[0]
            values[block.name] = decision[self.variable_slices[block.name]].reshape(-1, rows) * block.scale
        return values

    def terminal_multipliers(self, constraint_multipliers: np.ndarray) -> dict[str, np.ndarray]:
        """The multipliers of the formulation's terminal constraints by block name, from IPOPT's ``lam_g``.

        Each is the multiplier of the constraint exactly as declared to :meth:`terminal_constraint`: the
        transcription does not scale constraint rows, and IPOPT returns the multipliers of the unscaled NLP
        (its internal scaling undone). Sign convention (CasADi's): the Lagrangian is ``f + lam_g^T g``, so a
        multiplier is >= 0 at an active upper bound, <= 0 at an active lower bound and 0 on an inactive row;
        it is the sensitivity ``-d f* / d ubg`` of the optimal cost to that bound, in units of the cost per
        unit of the constraint expression.
        """
        return {name: np.array(constraint_multipliers[self.constraint_slices[name]], dtype=float)
                for name in self.terminal_constraint_names}

    def guess(self, trajectory: TrajectoryGuess, parameters: PlanParameters) -> np.ndarray:
        """The decision vector of a guessed mean movement, with the formulation's variables guessed along it."""
        values = {"state": trajectory.state, "activation": trajectory.activation, "duration": trajectory.duration}
        values.update(self.formulation.guess(self, trajectory, parameters))
        return self.pack(values)

    def interpolated_guess(self, parameters: PlanParameters, guess: InitialGuess) -> TrajectoryGuess:
        """A first guess: the state path of ``guess.state``, constant activations and ``T = guess.duration_s``."""
        joints = self.layout.n_joints
        state = np.tile(parameters.start_state, (self.points, 1))
        if guess.state == "interpolate":
            progress = np.linspace(0.0, 1.0, self.points)[:, None]
            travel = np.asarray(parameters.target_posture_rad) - parameters.start_state[:joints]
            state[:, :joints] += (3 * progress**2 - 2 * progress**3) * travel
            state[:, joints:2 * joints] += 6 * progress * (1 - progress) * travel / guess.duration_s
        activation = np.full((self.points, self.layout.n_muscles), guess.activation)
        if parameters.start_activation is not None:
            activation[0] = parameters.start_activation
        return TrajectoryGuess(state, activation, guess.duration_s)

    def shifted_guess(self, previous: PlanSolution, elapsed_s: float, parameters: PlanParameters) -> TrajectoryGuess:
        """``previous`` moved ``elapsed_s`` forward, its remainder (at least :data:`MIN_REPLAN_GUESS_S`) spread
        over the N intervals, beginning at the replan's state and first activation."""
        remaining = max(previous.duration - elapsed_s, MIN_REPLAN_GUESS_S)
        times = elapsed_s + np.linspace(0.0, remaining, self.points)
        state = np.column_stack([np.interp(times, previous.time, column) for column in previous.state.T])
        activation = np.column_stack([np.interp(times, previous.time, column) for column in previous.activation.T])
        state[0] = parameters.start_state
        if parameters.start_activation is not None:
            activation[0] = parameters.start_activation
        return TrajectoryGuess(state, activation, remaining, previous, elapsed_s)
