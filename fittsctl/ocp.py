"""The stochastic reaching plan of MODEL.md as one NLP, built once and solved many times.

Direct collocation with the trapezoidal rule, free final time ``T``, ``N`` intervals. Decision
variables: states ``x_0..x_N``, activations ``u_0..u_N``, the covariances ``P_1..P_N`` (symmetric,
10 entries each, scaled) and ``T``. Imposing the covariance recursion as constraints on ``P_i``,
with the exact Hessian, is what makes IPOPT converge in tens of iterations (MODEL.md).

What varies between solves enters without rebuilding: the target, radius, velocity accuracy, noise,
``P_0`` and weights are NLP parameters; the start state, and for a replan the first activation, are
fixed through variable bounds; the start-at-rest constraint is switched through its bounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fittsctl.config import ConfigError, InitialGuess, SolverSettings
from fittsctl.covariance import CovariancePropagation, linearization_noise
from fittsctl.model import JOINT_LOWER_RAD, JOINT_UPPER_RAD, N_MUSCLES, N_STATES, ArmModel, inverse_kinematics

ACTIVATION_MIN = 0.001
ACTIVATION_MAX = 1.0
DURATION_BOUNDS_S = (0.01, 10.0)
MIN_REPLAN_GUESS_S = 0.05
EFFORT_SCALE = 1e3
# IPOPT options of a warm-started replan: start from the given primal-dual point with a small barrier.
WARM_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-4,
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}
_UPPER = np.triu_indices(N_STATES)
N_COVARIANCE_ENTRIES = len(_UPPER[0])


def _symmetric(entries) -> ca.SX:
    """4x4 symmetric SX matrix from its 10 upper-triangular entries (row by row)."""
    matrix = ca.SX.zeros(N_STATES, N_STATES)
    for k, (row, col) in enumerate(zip(*_UPPER)):
        matrix[row, col] = entries[k]
        matrix[col, row] = entries[k]
    return matrix


def _upper(matrix) -> ca.SX:
    return ca.vertcat(*(matrix[row, col] for row, col in zip(*_UPPER)))


def upper_entries(matrix: np.ndarray) -> np.ndarray:
    """The 10 upper-triangular entries of a symmetric 4x4 array, row by row."""
    return np.asarray(matrix)[_UPPER]


@dataclass(frozen=True)
class PlanParameters:
    """Everything that may change between two solves of one :class:`ReachingProblem`."""

    start_state: np.ndarray
    """State ``x_0`` (4,): rad, rad/s."""
    target: np.ndarray
    """Target centre (2,), m."""
    radius: float
    """Target radius (m); end-point position std per axis <= radius / 2."""
    velocity_accuracy: float
    """End-point velocity bound (m/s); velocity std per axis <= velocity_accuracy / 2."""
    motor_noise_std: float
    """Continuous-time relative motor noise std sigma_m."""
    initial_covariance: np.ndarray
    """``P_0`` (4, 4)."""
    k_u: float
    """Effort weight."""
    k_t: float
    """Duration weight (1/s)."""
    start_activation: np.ndarray | None = None
    """``None``: start at rest, ``f(x_0, u_0, 0) = 0`` with ``u_0`` free (first plan). Otherwise ``u_0`` is
    fixed to this (6,) activation and the start need not be at rest (a replan in MPC)."""


@dataclass(frozen=True)
class WarmStart:
    """A previous solution's primal and dual values, in the NLP's own layout."""

    primal: np.ndarray
    bound_multipliers: np.ndarray
    constraint_multipliers: np.ndarray


@dataclass(frozen=True)
class PlanSolution:
    """One solve: the planned trajectory with its covariances and how IPOPT got there."""

    time: np.ndarray
    """Node times (K,), s."""
    state: np.ndarray
    """(K, 4): rad, rad/s."""
    activation: np.ndarray
    """(K, 6)."""
    covariance: np.ndarray
    """State covariance (K, 4, 4) from the propagation; ``covariance[0]`` is ``P_0``."""
    duration: float
    """Movement duration T, s."""
    objective: float
    success: bool
    return_status: str
    iterations: int
    solve_time_s: float
    warm_start: WarmStart = field(repr=False)


class ReachingProblem:
    """The plan NLP for one arm, number of intervals and IPOPT configuration.

    Build it once (``build_time_s`` says how long that took) and call :meth:`solve` for every task,
    replan or trial: nothing is rebuilt between solves. A second IPOPT instance with
    :data:`WARM_START_OPTIONS` over the same NLP serves warm-started solves; it is built on first use.
    """

    def __init__(self, model: ArmModel, nodes: int, solver: SolverSettings, noise_linearization: str = "zero"):
        started = time.perf_counter()
        self.model, self.nodes, self.settings = model, nodes, solver
        self.noise_linearization = noise_linearization
        # P = D S D with D = diag(covariance_scale) puts the covariance variables S near order one
        self._covariance_scale = np.array(solver.covariance_scale)
        self.propagation = CovariancePropagation.build(model, noise_linearization)
        self.warm_build_time_s = 0.0
        self._build_nlp()
        self.build_time_s = time.perf_counter() - started

    # --- construction ----------------------------------------------------------------------

    def _build_nlp(self) -> None:
        model, intervals = self.model, self.nodes
        knots = intervals + 1
        states = ca.SX.sym("x", N_STATES, knots)
        activations = ca.SX.sym("u", N_MUSCLES, knots)
        scaled_covariances = ca.SX.sym("S", N_COVARIANCE_ENTRIES, intervals)
        duration = ca.SX.sym("T")

        target = ca.SX.sym("target", 2)
        radius, velocity_accuracy, noise_std = ca.SX.sym("radius"), ca.SX.sym("v_acc"), ca.SX.sym("sigma_m")
        initial_covariance_entries = ca.SX.sym("P0", N_COVARIANCE_ENTRIES)
        k_u, k_t = ca.SX.sym("k_u"), ca.SX.sym("k_t")
        parameters = ca.vertcat(target, radius, velocity_accuracy, noise_std, initial_covariance_entries, k_u, k_t)

        dt = duration / intervals
        scale = ca.DM(np.diag(self._covariance_scale))
        inverse_scale = ca.DM(np.diag(1 / self._covariance_scale))
        zero_noise = ca.DM.zeros(N_MUSCLES)

        covariances = [_symmetric(initial_covariance_entries)]
        covariances += [scale @ _symmetric(scaled_covariances[:, i]) @ scale for i in range(intervals)]

        xdot = [model.dynamics(states[:, i], activations[:, i], zero_noise) for i in range(knots)]
        jacobian_noise = linearization_noise(self.noise_linearization, noise_std, dt)
        jacobians = [model.dynamics_jacobians(states[:, i], activations[:, i], jacobian_noise) for i in range(knots)]
        dynamics_defects, covariance_defects = [], []
        for i in range(intervals):
            dynamics_defects.append(states[:, i + 1] - states[:, i] - dt / 2 * (xdot[i] + xdot[i + 1]))
            defect = self.propagation.defect(
                *jacobians[i], *jacobians[i + 1], covariances[i], covariances[i + 1], dt, noise_std
            )
            covariance_defects.append(_upper(inverse_scale @ defect @ inverse_scale))

        final_state, final_covariance = states[:, intervals], covariances[intervals]
        position_jacobian = model.hand_position_jacobian(final_state)
        velocity_jacobian = model.hand_velocity_jacobian(final_state)
        position_variance = ca.diag(position_jacobian @ final_covariance @ position_jacobian.T)
        velocity_variance = ca.diag(velocity_jacobian @ final_covariance @ velocity_jacobian.T)

        blocks = {
            "dynamics": ca.vertcat(*dynamics_defects),
            "covariance": ca.vertcat(*covariance_defects),
            "start_rest": xdot[0][2:4],
            "end_rest": xdot[intervals],
            "target": model.hand_position(final_state) - target,
            "position_variance": position_variance / (radius / 2) ** 2 - 1,
            "velocity_variance": velocity_variance / (velocity_accuracy / 2) ** 2 - 1,
        }
        self._constraint_slices, offset = {}, 0
        for name, block in blocks.items():
            self._constraint_slices[name] = slice(offset, offset + block.numel())
            offset += block.numel()
        self._lbg = np.zeros(offset)
        self._lbg[self._constraint_slices["position_variance"]] = -np.inf
        self._lbg[self._constraint_slices["velocity_variance"]] = -np.inf
        self._ubg = np.zeros(offset)

        effort = EFFORT_SCALE * ca.sumsqr(activations) / 2 * dt
        decision = ca.vertcat(ca.vec(states), ca.vec(activations), ca.vec(scaled_covariances), duration)
        self._layout = {
            "state": slice(0, N_STATES * knots),
            "activation": slice(N_STATES * knots, (N_STATES + N_MUSCLES) * knots),
            "covariance": slice((N_STATES + N_MUSCLES) * knots, decision.numel() - 1),
            "duration": decision.numel() - 1,
        }
        self.n_variables = decision.numel()
        self.n_constraints = offset
        self._nlp = {"x": decision, "p": parameters, "f": k_u * effort + k_t * duration, "g": ca.vertcat(*blocks.values())}
        self._solvers = {False: self._ipopt("reaching_plan", self._ipopt_options())}

        lower, upper_x = np.full(self.n_variables, -np.inf), np.full(self.n_variables, np.inf)
        state_lower = np.tile([JOINT_LOWER_RAD, JOINT_LOWER_RAD, -np.inf, -np.inf], knots)
        state_upper = np.tile([JOINT_UPPER_RAD, JOINT_UPPER_RAD, np.inf, np.inf], knots)
        lower[self._layout["state"]], upper_x[self._layout["state"]] = state_lower, state_upper
        lower[self._layout["activation"]], upper_x[self._layout["activation"]] = ACTIVATION_MIN, ACTIVATION_MAX
        lower[self._layout["duration"]], upper_x[self._layout["duration"]] = DURATION_BOUNDS_S
        self._lbx, self._ubx = lower, upper_x

    def _ipopt(self, name: str, options: dict) -> ca.Function:
        try:
            return ca.nlpsol(name, "ipopt", self._nlp, options)
        except RuntimeError as error:
            reason = str(error).strip().splitlines()[-1].split(": ", 1)[-1]
            raise ConfigError("solver", f"{self.settings.ipopt}: {reason}", key="ipopt") from None

    def _solver(self, warm: bool) -> ca.Function:
        if warm not in self._solvers:
            started = time.perf_counter()
            options = self._ipopt_options()
            options["ipopt"] = {**options["ipopt"], **WARM_START_OPTIONS}
            cold = self._solvers[False]
            # reuse the derivative functions generated for the cold solver instead of generating them again
            options.update(jac_g=cold.get_function("nlp_jac_g"), grad_f=cold.get_function("nlp_grad_f"))
            if self.settings.hessian == "exact":
                options["hess_lag"] = cold.get_function("nlp_hess_l")
            self._solvers[warm] = self._ipopt("reaching_replan", options)
            self.warm_build_time_s = time.perf_counter() - started
        return self._solvers[warm]

    def _ipopt_options(self) -> dict:
        settings = self.settings
        ipopt = {
            "max_iter": settings.max_iter,
            "tol": settings.tol,
            "dual_inf_tol": settings.dual_inf_tol,
            "constr_viol_tol": settings.constr_viol_tol,
            "print_level": settings.print_level,
            "linear_solver": settings.linear_solver,
            "hessian_approximation": settings.hessian,
            "constr_mult_init_max": settings.constr_mult_init_max,
            "sb": "yes",
        }
        ipopt.update(settings.ipopt)
        return {"ipopt": ipopt, "print_time": False, "error_on_fail": False, "oracle_options": {"cse": True}}

    # --- solving ---------------------------------------------------------------------------

    def initial_guess(self, parameters: PlanParameters, guess: InitialGuess) -> WarmStart:
        """A first guess: the state path of ``guess.state``, constant activations, ``T = guess.duration_s``,
        the covariances propagated along it, and zero multipliers."""
        knots = self.nodes + 1
        state = np.tile(parameters.start_state, (knots, 1))
        if guess.state == "interpolate":
            skeleton = self.model.config.skeleton
            target_joints = np.array(inverse_kinematics(skeleton.l1, skeleton.l2, parameters.target))
            progress = np.linspace(0.0, 1.0, knots)[:, None]
            travel = target_joints - parameters.start_state[:2]
            state[:, :2] += (3 * progress**2 - 2 * progress**3) * travel
            state[:, 2:] += 6 * progress * (1 - progress) * travel / guess.duration_s
        activation = np.full((knots, N_MUSCLES), guess.activation)
        if parameters.start_activation is not None:
            activation[0] = parameters.start_activation
        covariance = self.propagation.propagate(
            state, activation, guess.duration_s, parameters.initial_covariance, parameters.motor_noise_std
        )
        primal = self._pack(state, activation, covariance, guess.duration_s)
        return WarmStart(primal, np.zeros(self.n_variables), np.zeros(self.n_constraints))

    def shifted_start(self, previous: PlanSolution, elapsed_s: float, parameters: PlanParameters) -> WarmStart:
        """A replan's start: ``previous`` moved ``elapsed_s`` forward, its remainder spread over the N
        intervals (at least :data:`MIN_REPLAN_GUESS_S`), beginning at the replan's state and first
        activation, with the covariances propagated along it and ``previous``'s multipliers."""
        remaining = max(previous.duration - elapsed_s, MIN_REPLAN_GUESS_S)
        times = elapsed_s + np.linspace(0.0, remaining, self.nodes + 1)
        state = np.column_stack([np.interp(times, previous.time, column) for column in previous.state.T])
        activation = np.column_stack([np.interp(times, previous.time, column) for column in previous.activation.T])
        state[0] = parameters.start_state
        if parameters.start_activation is not None:
            activation[0] = parameters.start_activation
        covariance = self.propagation.propagate(
            state, activation, remaining, parameters.initial_covariance, parameters.motor_noise_std
        )
        return WarmStart(
            self._pack(state, activation, covariance, remaining),
            previous.warm_start.bound_multipliers,
            previous.warm_start.constraint_multipliers,
        )

    def solve(self, parameters: PlanParameters, start: WarmStart, warm: bool = False) -> PlanSolution:
        """Solve the plan for ``parameters`` from the primal values in ``start``; with ``warm``, from its
        primal and dual values through IPOPT's warm start (for replans from a previous solution)."""
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        knots = self.nodes + 1
        first_state = slice(self._layout["state"].start, self._layout["state"].start + N_STATES)
        lbx[first_state] = ubx[first_state] = parameters.start_state
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        if parameters.start_activation is not None:
            first_activation = slice(self._layout["activation"].start, self._layout["activation"].start + N_MUSCLES)
            lbx[first_activation] = ubx[first_activation] = parameters.start_activation
            lbg[self._constraint_slices["start_rest"]] = -np.inf
            ubg[self._constraint_slices["start_rest"]] = np.inf
        primal = np.clip(start.primal, lbx, ubx)

        solver = self._solver(warm)
        started = time.perf_counter()
        result = solver(
            x0=primal,
            lam_x0=start.bound_multipliers,
            lam_g0=start.constraint_multipliers,
            p=self._parameter_vector(parameters),
            lbx=lbx,
            ubx=ubx,
            lbg=lbg,
            ubg=ubg,
        )
        solve_time_s = time.perf_counter() - started
        stats = solver.stats()
        if stats["return_status"] == "Invalid_Option":
            raise ConfigError(
                "solver",
                f"IPOPT rejected the options (linear_solver {self.settings.linear_solver!r}, ipopt {self.settings.ipopt}); "
                "the HSL linear solvers need their library installed, MUMPS is bundled",
                key="linear_solver",
            )

        decision = np.array(result["x"]).ravel()
        state, activation, covariance, duration = self._unpack(decision, parameters.initial_covariance)
        return PlanSolution(
            time=np.linspace(0.0, duration, knots),
            state=state,
            activation=activation,
            covariance=covariance,
            duration=duration,
            objective=float(result["f"]),
            success=bool(stats["success"]),
            return_status=str(stats["return_status"]),
            iterations=int(stats.get("iter_count", 0)),
            solve_time_s=solve_time_s,
            warm_start=WarmStart(
                decision, np.array(result["lam_x"]).ravel(), np.array(result["lam_g"]).ravel()
            ),
        )

    def _parameter_vector(self, parameters: PlanParameters) -> np.ndarray:
        return np.concatenate(
            [
                parameters.target,
                [parameters.radius, parameters.velocity_accuracy, parameters.motor_noise_std],
                upper_entries(parameters.initial_covariance),
                [parameters.k_u, parameters.k_t],
            ]
        )

    def _pack(self, state: np.ndarray, activation: np.ndarray, covariance: np.ndarray, duration: float) -> np.ndarray:
        inverse_scale = 1 / self._covariance_scale
        scaled = covariance[1:] * inverse_scale[None, :, None] * inverse_scale[None, None, :]
        return np.concatenate(
            [state.ravel(), activation.ravel(), scaled[:, _UPPER[0], _UPPER[1]].ravel(), [duration]]
        )

    def _unpack(self, decision: np.ndarray, initial_covariance: np.ndarray):
        knots = self.nodes + 1
        state = decision[self._layout["state"]].reshape(knots, N_STATES)
        activation = decision[self._layout["activation"]].reshape(knots, N_MUSCLES)
        entries = decision[self._layout["covariance"]].reshape(self.nodes, N_COVARIANCE_ENTRIES)
        covariance = np.empty((knots, N_STATES, N_STATES))
        covariance[0] = initial_covariance
        scaled = np.zeros((self.nodes, N_STATES, N_STATES))
        scaled[:, _UPPER[0], _UPPER[1]] = entries
        scaled[:, _UPPER[1], _UPPER[0]] = entries
        covariance[1:] = scaled * self._covariance_scale[None, :, None] * self._covariance_scale[None, None, :]
        return state, activation, covariance, float(decision[self._layout["duration"]])
