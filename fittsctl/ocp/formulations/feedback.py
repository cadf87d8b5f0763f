"""The feedback stochastic plan (docs/MODEL.md, "Feedback stochastic plan"): the mean movement and time-varying
feedback gains planned together.

At each point the muscles receive ``e_i = u_i + K_i (s_i - s_bar_i)`` (plus signal-dependent noise on
``e_i``), where ``s = [p; v]`` is the sensed hand position and velocity with sensory noise. Linearized
about the mean, the state covariance follows the closed-loop recursion

    A_cl = A + B K S,   C_cl = [C, B K],   noise [w; nu] with Sigma = blockdiag(sigma_m^2 / dt I, Sigma_s)

in the trapezoid's positive-definiteness preserving form, imposed as constraints like the open-loop
plan's. The cost's effort is the expected effort ``|u|^2 + tr(K (S P S^T + Sigma_s) K^T)``; each command
is kept ``c`` feedback stds inside ``[0.001, 1]`` by the smooth form
``u -/+ c (sqrt(var + eps^2) - eps)``, which implies the bounds on ``u`` (so those are relaxed).

Three choices make IPOPT converge (an independent prototype measured them, docs/MODEL.md): the covariances
are parametrized by their Cholesky factors ``P = L L^T`` (with the entries of ``P`` free, IPOPT leaves the
positive semidefinite cone and drives the expected effort negative); the margin is the smooth form
above, not its degenerate square; IPOPT's ``bound_push`` and ``bound_frac`` are 1e-8, so that a first
guess with commands at their lower bound stays feasible. And since that first guess is the open-loop
optimum, IPOPT's barrier starts small (``mu_init`` 1e-6; at the default 0.1 it pushes the iterates far
from it: 217 iterations on the example reach, 82 at 1e-4, 44 at 1e-6), and its first constraint
multipliers are least-squares estimates (``constr_mult_init_max`` 1000: on the 32 plan tasks a median of 41
iterations instead of 47 with zero multipliers; the activation model's reach at N = 20 converges only with
them). The first solve from K = 0 bounds the gains (:attr:`FeedbackFormulation.first_solve_box`). With
``K = 0`` this is the open-loop plan.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from fittsctl.config import TaskConfig
from fittsctl.kinematics import N_HAND_AXES
from fittsctl.models.arm import ArmModel
from fittsctl.ocp.covariance import interval_terms, triangle_entries, upper
from fittsctl.ocp.formulations.end_point import NoiseParameters, bound_end_point
from fittsctl.ocp.transcription import (
    ACTIVATION_MAX,
    ACTIVATION_MIN,
    EFFORT_SCALE,
    FeedbackLaw,
    Formulation,
    PlanParameters,
    TrajectoryGuess,
    TrapezoidalTranscription,
)

N_SENSED = 2 * N_HAND_AXES
SENSED_SIGNALS = ("p_x", "p_y", "v_x", "v_y")
"""The sensed signal s(x): hand position (m) and velocity (m/s)."""
MARGIN_SMOOTHING = 1e-3
"""eps of the command bounds ``u - c (sqrt(var + eps^2) - eps) >= 0.001``: keeps them smooth at var = 0."""


def lower_triangle(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the n (n + 1) / 2 entries of an n x n Cholesky factor L, row by row."""
    return np.tril_indices(size)


def cholesky_factor(entries, size: int) -> ca.SX:
    """The lower-triangular ``size`` x ``size`` L from its entries (row by row)."""
    factor = ca.SX.zeros(size, size)
    for k, (row, col) in enumerate(zip(*lower_triangle(size))):
        factor[row, col] = entries[k]
    return factor


def gain_matrix(entries, muscles: int) -> ca.SX:
    """K (n_muscles x 4) from its entries, column by column (all muscles' gains on p_x first)."""
    return ca.reshape(entries, muscles, N_SENSED)


def sensing_variance(sensory_noise_std, dt):
    """diag(Sigma_s): the discrete variances (4,) of one interval's sensory noise, sigma^2 / dt."""
    return ca.vertcat(sensory_noise_std[0] ** 2, sensory_noise_std[0] ** 2,
                      sensory_noise_std[1] ** 2, sensory_noise_std[1] ** 2) / dt


class FeedbackFormulation(Formulation):
    """Mean commands and feedback gains planned together; the closed-loop covariance as constraints."""

    name = "feedback"
    compile_break_even_solves = 12
    """Measured on the reach at N = 40 on 2 cores: the -O1 compile takes 45 s, a solve (44 iterations) 4.2 s
    uncompiled and 0.95 s compiled, the uncompiled build 4.7 s more than loading the library."""
    activation_bounds = (-np.inf, np.inf)
    ipopt_defaults = {"bound_push": 1e-8, "bound_frac": 1e-8, "mu_init": 1e-6, "constr_mult_init_max": 1000.0}
    first_solve_box = {"gain": 1.0}
    """``|K| <= 1`` (command per m, per m/s) for the first solve from the open-loop optimum. From K = 0 IPOPT's
    first step can jump to gains of order 1-2 where the covariance recursion is far from feasible and
    IPOPT does not come back (the activation model's reach at N = 40: 300-3000 iterations). The optima
    measured lie well inside (largest gain 0.13 on arm26's example reach, 0.58 on the activation model's),
    and an optimum that reaches the box is solved again without it."""

    def __init__(self, model: ArmModel, free_gains: bool, covariance_scale: tuple[float, ...]):
        self.free_gains = free_gains
        """False: K = 0 (``feedback.gains: zero``), the open-loop plan through this formulation."""
        self.covariance_scale = np.asarray(covariance_scale, dtype=float)
        """``D`` of ``L = D L_s`` (one per state: rad, rad/s, ...), so ``P = D L_s L_s^T D`` as in the open-loop plan."""
        self.states, self.muscles = model.layout.n_states, model.layout.n_muscles
        self.gain_count = self.muscles * N_SENSED
        """Entries of one point's K (n_muscles x 4)."""
        self.point_terms = self._point_function(model)
        self.step = self._step_function(model)

    @classmethod
    def for_task(cls, model: ArmModel, task: TaskConfig) -> FeedbackFormulation:
        return cls(model, task.feedback.gains == "free", task.solver.covariance_scale)

    @classmethod
    def task_key(cls, task: TaskConfig) -> str:
        return f"{cls.name}:{task.feedback.gains}:{list(task.solver.covariance_scale)}"

    # --- the closed loop at one point, and over one interval -------------------------------------

    def _point_function(self, model: ArmModel) -> ca.Function:
        """``(x, u, K entries, P, dt, (sigma_p, sigma_v), p) -> (A_cl, C_cl, command variance (n_muscles), s(x))``,
        ``p`` the arm's parameters."""
        x, u = ca.SX.sym("x", self.states), ca.SX.sym("u", self.muscles)
        parameters = ca.SX.sym("p", model.functions.parameter_count)
        model = model.at(parameters)
        gains, covariance = ca.SX.sym("K", self.gain_count), ca.SX.sym("P", self.states, self.states)
        dt, sensory_std = ca.SX.sym("dt"), ca.SX.sym("sensory_noise_std", 2)
        zero = ca.DM.zeros(self.muscles)
        state_jacobian, noise_jacobian = model.dynamics_jacobians(x, u, zero)
        activation_jacobian = model.activation_jacobian(x, u, zero)
        sensed_jacobian = ca.vertcat(model.hand_position_jacobian(x), model.hand_velocity_jacobian(x))
        gain = gain_matrix(gains, self.muscles)
        feedback_effect = activation_jacobian @ gain
        sensed_covariance = sensed_jacobian @ covariance @ sensed_jacobian.T + ca.diag(sensing_variance(sensory_std, dt))
        command_variance = ca.sum2((gain @ sensed_covariance) * gain)
        return ca.Function(
            "closed_loop_point",
            [x, u, gains, covariance, dt, sensory_std, parameters],
            [state_jacobian + feedback_effect @ sensed_jacobian, ca.horzcat(noise_jacobian, feedback_effect),
             command_variance, ca.vertcat(model.hand_position(x), model.hand_velocity(x))],
            ["x", "u", "K", "P", "dt", "sensory_noise_std", "p"],
            ["A_cl", "C_cl", "command_variance", "sensed"],
        )

    def _interval(self, start, end, covariance, dt, motor_noise_std, sensory_noise_std, model_parameters):
        """``(DG_DZ, spread)`` of the closed-loop recursion over one interval; ``start`` and ``end`` are
        ``(x, u, K entries)`` of its two points, ``covariance`` the start's P."""
        a_start, c_start, _, _ = self.point_terms(*start, covariance, dt, sensory_noise_std, model_parameters)
        a_end, c_end, _, _ = self.point_terms(*end, covariance, dt, sensory_noise_std, model_parameters)
        noise_variance = ca.vertcat(motor_noise_std**2 / dt * ca.DM.ones(self.muscles), sensing_variance(sensory_noise_std, dt))
        return interval_terms(a_start, c_start, a_end, c_end, covariance, dt, noise_variance)

    def _step_function(self, model: ArmModel) -> ca.Function:
        """The closed-loop recursion forward: ``(x, u, K, x_next, u_next, K_next, P, dt, sigma_m, (sigma_p, sigma_v), p) -> P_next``."""
        start = (ca.SX.sym("x", self.states), ca.SX.sym("u", self.muscles), ca.SX.sym("K", self.gain_count))
        end = (ca.SX.sym("x_next", self.states), ca.SX.sym("u_next", self.muscles), ca.SX.sym("K_next", self.gain_count))
        covariance, dt = ca.SX.sym("P", self.states, self.states), ca.SX.sym("dt")
        motor_std, sensory_std = ca.SX.sym("sigma_m"), ca.SX.sym("sensory_noise_std", 2)
        parameters = ca.SX.sym("p", model.functions.parameter_count)
        dg_dz, spread = self._interval(start, end, covariance, dt, motor_std, sensory_std, parameters)
        step_map = ca.solve(dg_dz, ca.DM.eye(self.states))
        return ca.Function(
            "closed_loop_covariance_step",
            [*start, *end, covariance, dt, motor_std, sensory_std, parameters],
            [step_map @ spread @ step_map.T],
        )

    def propagate(self, state, activation, gains, duration_s, parameters: PlanParameters) -> np.ndarray:
        """Closed-loop covariances (K, n_states, n_states) along a mean movement with gains ``gains`` (K, n_muscles * 4)."""
        points = state.shape[0]
        dt = duration_s / (points - 1)
        covariances = np.empty((points, self.states, self.states))
        covariances[0] = parameters.initial_covariance
        for i in range(points - 1):
            covariances[i + 1] = np.array(self.step(
                state[i], activation[i], gains[i], state[i + 1], activation[i + 1], gains[i + 1], covariances[i], dt,
                parameters.motor_noise_std, parameters.sensory_noise_std, parameters.model_parameters,
            ))
        return covariances

    # --- the NLP -------------------------------------------------------------------------------

    def declare(self, nlp: TrapezoidalTranscription) -> None:
        noise = NoiseParameters.declare(nlp)
        sensory_std = nlp.parameter("sensory_noise_std", 2, lambda p: p.sensory_noise_std)
        margin = nlp.parameter("excitation_margin", 1, lambda p: p.excitation_margin)
        gain_bound = np.inf if self.free_gains else 0.0
        gains = nlp.variable("gain", self.gain_count, nlp.points, lower=-gain_bound, upper=gain_bound)
        rows, columns = lower_triangle(self.states)
        factors = nlp.variable(
            "covariance_factor", triangle_entries(self.states), nlp.intervals,
            lower=np.where(rows == columns, 0.0, -np.inf), scale=self.covariance_scale[rows],
        )
        covariances = [noise.initial_covariance]
        for i in range(nlp.intervals):
            factor = cholesky_factor(factors[:, i], self.states)
            covariances.append(factor @ factor.T)

        points = [(nlp.states[:, i], nlp.activations[:, i], gains[:, i]) for i in range(nlp.points)]
        inverse_scale = ca.DM(np.diag(1 / self.covariance_scale))
        noise_variance = ca.vertcat(noise.motor_noise_std**2 / nlp.dt * ca.DM.ones(self.muscles),
                                    sensing_variance(sensory_std, nlp.dt))
        closed_loop = [self.point_terms(*point, covariance, nlp.dt, sensory_std, nlp.model.parameters)
                       for point, covariance in zip(points, covariances)]
        defects = []
        for i in range(nlp.intervals):
            a_start, c_start, _, _ = closed_loop[i]
            a_end, c_end, _, _ = closed_loop[i + 1]
            dg_dz, spread = interval_terms(a_start, c_start, a_end, c_end, covariances[i], nlp.dt, noise_variance)
            defect = dg_dz @ covariances[i + 1] @ dg_dz.T - spread
            defects.append(upper(inverse_scale @ defect @ inverse_scale))
        nlp.path_constraint("covariance", ca.vertcat(*defects), per="interval")

        command_variance = ca.horzcat(*(terms[2] for terms in closed_loop))  # (n_muscles, K)
        spread_of_command = margin * (ca.sqrt(command_variance + MARGIN_SMOOTHING**2) - MARGIN_SMOOTHING)
        room = ca.vec(ca.vertcat(  # per point: the n_muscles lower, then the n_muscles upper margins
            nlp.activations - spread_of_command - ACTIVATION_MIN,
            ACTIVATION_MAX - nlp.activations - spread_of_command,
        ))
        nlp.path_constraint("excitation_margin", room, 0.0, np.inf, per="point")
        nlp.add_effort(EFFORT_SCALE / 2 * nlp.dt * ca.sum1(command_variance), per="point")
        bound_end_point(nlp, noise, covariances[nlp.intervals])

    # --- guesses and solutions -------------------------------------------------------------------

    def guess(self, nlp: TrapezoidalTranscription, trajectory: TrajectoryGuess, parameters: PlanParameters) -> dict[str, np.ndarray]:
        gains = np.zeros((nlp.points, self.gain_count))
        previous = trajectory.previous
        if self.free_gains and previous is not None and "gain" in previous.formulation_values:
            times = trajectory.elapsed_s + np.linspace(0.0, trajectory.duration, nlp.points)
            stored = previous.formulation_values["gain"]
            gains = np.column_stack([np.interp(times, previous.time, column) for column in stored.T])
        covariance = self.propagate(trajectory.state, trajectory.activation, gains, trajectory.duration, parameters)
        factors = np.linalg.cholesky(covariance[1:])
        rows, columns = lower_triangle(self.states)
        return {"gain": gains, "covariance_factor": factors[:, rows, columns]}

    def covariance(self, nlp: TrapezoidalTranscription, values: dict[str, np.ndarray], parameters: PlanParameters) -> np.ndarray:
        factors = np.zeros((nlp.intervals, self.states, self.states))
        rows, columns = lower_triangle(self.states)
        factors[:, rows, columns] = values["covariance_factor"]
        return np.concatenate([parameters.initial_covariance[None], factors @ factors.transpose(0, 2, 1)])

    def feedback_law(self, nlp: TrapezoidalTranscription, values: dict[str, np.ndarray], parameters: PlanParameters) -> FeedbackLaw:
        covariance = self.covariance(nlp, values, parameters)
        dt = float(values["duration"][0, 0]) / nlp.intervals
        mapped = self.point_terms.map(nlp.points)
        covariance_side_by_side = np.hstack(list(covariance))
        _, _, command_variance, sensed = mapped(
            values["state"].T, values["activation"].T, values["gain"].T, covariance_side_by_side, dt,
            parameters.sensory_noise_std, parameters.model_parameters,
        )
        gain = values["gain"].reshape(nlp.points, N_SENSED, self.muscles).transpose(0, 2, 1)
        return FeedbackLaw(gain=gain, sensed_mean=np.array(sensed).T,
                           command_std=np.sqrt(np.maximum(np.array(command_variance).T, 0.0)))
