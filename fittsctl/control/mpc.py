"""Online nonlinear MPC of docs/MODEL.md (the paper's Algorithm 1), and its reaches in memory
(:func:`solve_mpc`; :func:`fittsctl.runs.stages.run_mpc` writes the same reaches into a run folder).

The first plan starts at rest. Each plan executes ``min(ceil(t_iter / dt), N)`` of its intervals on
the noisy arm (one motor noise sample per interval, from a seeded generator); then the plan is
re-solved from the executed state, with ``u_0`` fixed to the last applied activation, warm-started
from the previous solution shifted in time. The hand's stop region is checked after every executed
interval: inside the target (per axis ``|p - p_target| < r``) and slow (per axis ``|v| < v_acc``).
A replan that fails is recorded and the previous plan's next activations are executed instead.

With ``mpc.estimator: ekf`` the controller does not see the executed state: each executed interval ends
with one measurement of the hand (``sensing`` noise, from a generator separate from the motor noise's),
delivered ``sensing.delay_s`` later to an extended Kalman filter (:mod:`fittsctl.control.estimation`); the stop test
reads the estimate and every replan starts from it. The true end point is scored apart (inside the target
by the stop test's position criterion, and its distance to the target centre).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fittsctl.config import TaskConfig, check_a_reach
from fittsctl.control.estimation import ExtendedKalmanFilter, Measurement, ReachEstimator, sensory_noise_variance
from fittsctl.control.execution import EstimationRecord, Execution, PlanRecord
from fittsctl.control.simulation import ArmSimulator, sample_motor_noise, sample_sensory_noise
from fittsctl.errors import ConfigError
from fittsctl.metrics import summary_statistics, velocity_peak
from fittsctl.models.arm import ArmModel, HandTrajectory
from fittsctl.ocp.formulations.feedback import N_SENSED
from fittsctl.ocp.multi_start import MultiStartPlan, solve_starts
from fittsctl.ocp.plan import SolvedPlan
from fittsctl.ocp.problem import ReachingProblem, expected_solves, plan_parameters, problem_for


class ModelPredictiveController:
    """The MPC loop of one task over one plan NLP; :meth:`execute` runs one noisy reach."""

    def __init__(self, problem: ReachingProblem, task: TaskConfig):
        self.problem, self.task, self.settings = problem, task, task.mpc
        self.model = ArmModel.build(task.model)
        """The task's arm at its parameters (the problem's NLP takes them as parameters)."""
        self.simulator = ArmSimulator(self.model, task.mpc.integrator)
        self.kalman_filter = (
            ExtendedKalmanFilter(self.model, task.motor_noise_std, task.noise_linearization)
            if task.mpc.estimator == "ekf" else None
        )
        self._starts: MultiStartPlan | None = None

    def first_plans(self, repeat: int) -> MultiStartPlan:
        """The first plan's starts (``task.planning``), solved on the first call and reused by every repeat,
        with the plan of repeat ``repeat`` selected (``select: sample`` draws it per repeat)."""
        if self._starts is None:
            self._starts = solve_starts(self.task, self.problem, plan_parameters(self.task))
        return self._starts.select(self.task.planning, repeat)

    def _in_stop_region(self, state: np.ndarray) -> bool:
        return bool(self._inside_target(state) and np.all(np.abs(self._hand(state)[1]) < self.task.velocity_accuracy))

    def _inside_target(self, state: np.ndarray) -> bool:
        """The stop test's position criterion: per axis ``|p - p_target| < r``."""
        return bool(np.all(np.abs(self._hand(state)[0] - self.task.target) < self.task.radius))

    def _hand(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.model.hand_position(state)).ravel(), np.array(self.model.hand_velocity(state)).ravel()

    def execute(self, rng: np.random.Generator, repeat: int = 0, sensing_rng: np.random.Generator | None = None) -> Execution:
        """One noisy reach with the motor noise of ``rng``; ``repeat`` selects its first plan (:meth:`first_plans`).
        With ``mpc.estimator: ekf`` the sensory noise comes from ``sensing_rng`` (default: :func:`sensing_generator`)."""
        problem, task, settings = self.problem, self.task, self.settings
        intervals = problem.intervals
        first_parameters = plan_parameters(task)
        first = self.first_plans(repeat)
        current = first.plan
        records = [[0.0, current, 0]]
        state = first_parameters.start_state.copy()
        reach = _Reach(first, records, [0.0], [state], [current.activation[0]], [])
        if self.kalman_filter is not None:
            sensing_rng = sensing_generator(settings.seed, repeat) if sensing_rng is None else sensing_rng
            reach.estimator = ReachEstimator(self.kalman_filter, state, first_parameters.initial_covariance)
            reach.estimates, reach.estimate_covariances = [state], [first_parameters.initial_covariance]
        belief, belief_covariance = state, first_parameters.initial_covariance
        if not current.success:
            return self._execution(reach, False, f"first plan failed ({current.return_status})")
        in_use, offset, now = 0, 0, 0.0
        while True:
            dt = current.duration / intervals
            chunk = min(max(math.ceil(settings.replan_interval / dt - 1e-9), 1), intervals - offset)
            reached = False
            for i in range(offset, offset + chunk):
                noise = sample_motor_noise(rng, task.motor_noise_std, dt, (), self.model.layout.n_muscles)
                try:
                    state = self.simulator.step(state, current.activation[i], current.activation[i + 1], noise, dt)
                except RuntimeError as error:  # the Newton solve of the executed system did not converge
                    reason = str(error).strip().splitlines()[-1]
                    return self._execution(reach, False, f"executed system: integration failed at t = {now:.4f} s ({reason})")
                now += dt
                reach.add(now, state, current.activation[i + 1], noise)
                records[in_use][2] += 1
                belief = state
                if reach.estimator is not None:
                    belief, belief_covariance = self._sensed_and_estimated(
                        reach, sensing_rng, current.activation[i], current.activation[i + 1], dt, now)
                if self._in_stop_region(belief):
                    reached = True
                    break
            offset = i + 1
            if reached:
                return self._execution(reach, True, "reached")
            if len(records) - 1 >= settings.max_replans:
                return self._execution(reach, False, f"not reached after {settings.max_replans} replans")
            covariances = {
                "initial": first_parameters.initial_covariance,
                "predicted": current.covariance[offset],
                "estimate": belief_covariance,
            }
            parameters = dataclasses.replace(
                first_parameters,
                start_state=belief,
                start_activation=current.activation[offset],
                initial_covariance=covariances[settings.replan_covariance],
            )
            start = problem.shifted_start(current, offset * dt, parameters)
            solution = problem.solve(parameters, start, warm=True)
            if not solution.success and offset >= intervals and len(records) < settings.max_replans:
                # nothing of the previous plan is left to execute: the same guess once more, solved cold (without
                # the previous plan's multipliers, docs/MODEL.md "Online MPC")
                records.append([now, solution, 0])
                solution = problem.solve(parameters, start)
            records.append([now, solution, 0])
            if solution.success:
                current, in_use, offset = solution, len(records) - 1, 0
            elif offset >= intervals:
                return self._execution(
                    reach, False,
                    f"no usable plan: replan {len(records) - 1} failed ({solution.return_status}) at the end of the previous plan",
                )

    def _sensed_and_estimated(self, reach: _Reach, sensing_rng: np.random.Generator, activation: np.ndarray,
                              next_activation: np.ndarray, dt: float, now: float) -> tuple[np.ndarray, np.ndarray]:
        """Take the measurement at the end of the interval just executed and return the estimate at ``now``."""
        sensing = self.task.sensing
        nu = sample_sensory_noise(sensing_rng, sensing.position_std, sensing.velocity_std, dt, ())
        measurement = Measurement(
            value=self.kalman_filter.sensed(reach.states[-1]) + nu, noise_variance=sensory_noise_variance(sensing, dt),
            time_s=now, delivered_s=now + sensing.delay_s, node=len(reach.times) - 1,
        )
        reach.measurements.append(measurement)
        reach.estimator.executed(activation, next_activation, dt, measurement)
        belief, belief_covariance = reach.estimator.estimate(now)
        reach.estimates.append(belief)
        reach.estimate_covariances.append(belief_covariance)
        return belief, belief_covariance

    def _execution(self, reach: _Reach, reached: bool, status: str) -> Execution:
        failed = sum(not solution.success for _, solution, _ in reach.records[1:])
        if failed and reached:
            status += f" ({failed} failed replan{'s' if failed > 1 else ''}: the previous plan was continued)"
        end_position = self._hand(reach.states[-1])[0]
        return Execution(
            time=np.array(reach.times),
            state=np.array(reach.states),
            activation=np.array(reach.activations),
            noise=np.array(reach.noises).reshape(-1, self.model.layout.n_muscles),
            plans=[PlanRecord(start, solution, executed) for start, solution, executed in reach.records],
            reached=reached,
            status=status,
            true_end_inside=self._inside_target(reach.states[-1]),
            end_error_m=float(np.linalg.norm(end_position - np.asarray(self.task.target))),
            starts=reach.first if reach.first.random else None,
            estimation=reach.estimation(),
        )


@dataclass
class _Reach:
    """What one reach has recorded so far (the lists :class:`Execution` is made of)."""

    first: MultiStartPlan
    records: list
    """Per plan: [start time s, solution, executed intervals]."""
    times: list
    states: list
    activations: list
    noises: list
    estimator: ReachEstimator | None = None
    estimates: list = field(default_factory=list)
    estimate_covariances: list = field(default_factory=list)
    measurements: list[Measurement] = field(default_factory=list)

    def add(self, time_s: float, state: np.ndarray, activation: np.ndarray, noise: np.ndarray) -> None:
        """One more executed point, reached over an interval with motor noise ``noise``."""
        self.times.append(time_s)
        self.states.append(state)
        self.activations.append(activation)
        self.noises.append(noise)

    def estimation(self) -> EstimationRecord | None:
        """The estimator's record of the reach so far; None for the true-state MPC."""
        if self.estimator is None:
            return None
        return EstimationRecord(
            state=np.array(self.estimates),
            covariance=np.array(self.estimate_covariances),
            measurement_value=np.array([m.value for m in self.measurements]).reshape(-1, N_SENSED),
            measurement_time=np.array([m.time_s for m in self.measurements]),
            measurement_delivered=np.array([m.delivered_s for m in self.measurements]),
        )


SENSORY_NOISE_STREAM = 1
"""Spawn key of the sensory noise's generator beside the motor noise's ``default_rng([seed, repeat])``."""


def sensing_generator(seed: int, repeat: int) -> np.random.Generator:
    """The sensory noise of repeat ``repeat``: ``default_rng(SeedSequence([seed, repeat], spawn_key=(1,)))``, a
    stream separate from the motor noise, so that turning sensing on leaves the motor noise samples unchanged."""
    return np.random.default_rng(np.random.SeedSequence([seed, repeat], spawn_key=(SENSORY_NOISE_STREAM,)))


@dataclass(frozen=True, eq=False)
class MpcPlan(SolvedPlan):
    """One plan solved during an MPC reach, its times in simulation time (as under ``/plans`` of a repeat)."""

    start_time_s: float
    """Simulation time at which the plan starts, s."""
    executed_intervals: int
    """How many of its intervals were executed (0 for a failed replan)."""


@dataclass(frozen=True, eq=False)
class MpcRepeat:
    """One noisy MPC reach, in memory: what a ``repeat-NNN`` folder holds, and its numbers in ``summary.json``.

    K executed points; interval k runs from ``time[k]`` to ``time[k + 1]`` with ``noise[k]`` held over it."""

    repeat: int
    """Index k of the repeat: its noise comes from ``numpy.random.default_rng([mpc.seed, k])``."""
    reached: bool
    """The hand stopped inside the target (per axis) and slower than ``velocity_accuracy`` (per axis)."""
    status: str
    """``reached``, or why not (see docs/FORMAT.md)."""
    time: np.ndarray = field(repr=False)
    """(K,), s: the executed points."""
    state: np.ndarray = field(repr=False)
    """(K, n_states): the executed state ``x = [q, dq, internal states]`` (rad, rad/s, the model's units)."""
    activation: np.ndarray = field(repr=False)
    """(K, n_muscles): the planned activations at the executed points (the muscles received ``u + u w``)."""
    noise: np.ndarray = field(repr=False)
    """(K - 1, n_muscles), dimensionless: the motor noise sample ``w`` of each executed interval."""
    hand: HandTrajectory = field(repr=False)
    """Executed hand position (K, 2) m and velocity (K, 2) m/s; no position covariance (``None``)."""
    plans: list[MpcPlan] = field(repr=False)
    """Every plan solved, the first (from rest) and each replan, failed ones included."""
    replans: int
    """Plans solved after the first."""
    failed_replans: int
    """Replans that did not converge (the previous plan was continued)."""
    duration: float
    """Executed movement duration until the stop, s."""
    peak_speed: float
    """Peak executed hand speed, m/s."""
    peak_speed_time_normalized: float
    """Time of the peak speed divided by the duration."""
    wall_time_s: float
    """Wall time of this repeat, s (its folder's writing included when run by :func:`fittsctl.runs.stages.run_mpc`)."""
    true_end_inside: bool
    """The true end point is inside the target by the stop test's per-axis position criterion."""
    end_error_m: float
    """Distance of the true end point to the target centre, m."""
    estimation: EstimationRecord | None = field(default=None, repr=False)
    """The estimator's record (``mpc.estimator: ekf``), else None."""

    @property
    def true_success(self) -> bool:
        """Reached by the stop test and truly inside the target (the same as ``reached`` for the true-state MPC)."""
        return self.reached and self.true_end_inside

    @property
    def end_nees(self) -> float | None:
        """The normalized estimation error squared at the end, with ``estimator: ekf``; else None (and None when
        the filter's covariance is singular there: no sensory noise)."""
        if self.estimation is None:
            return None
        nees = self.estimation.end_nees(self.state)
        return nees if math.isfinite(nees) else None

    @classmethod
    def of(cls, model: ArmModel, repeat: int, execution: Execution, wall_time_s: float) -> MpcRepeat:
        """Repeat ``repeat``'s ``execution`` with the hand kinematics of it and of each of its plans."""
        hand = HandTrajectory.of(model, execution.state)
        peak_speed, peak_time = velocity_peak(execution.time, hand.velocity)
        plans = [
            MpcPlan(**SolvedPlan.fields_of(model, record.solution, record.start_time_s),
                    start_time_s=record.start_time_s, executed_intervals=record.executed_intervals)
            for record in execution.plans
        ]
        return cls(
            repeat=repeat, reached=execution.reached, status=execution.status, time=execution.time, state=execution.state,
            activation=execution.activation, noise=execution.noise, hand=hand, plans=plans, replans=execution.replans,
            failed_replans=execution.failed_replans, duration=execution.duration, peak_speed=peak_speed,
            peak_speed_time_normalized=peak_time, wall_time_s=wall_time_s, true_end_inside=execution.true_end_inside,
            end_error_m=execution.end_error_m, estimation=execution.estimation,
        )

    @property
    def peak_speed_time_s(self) -> float:
        """Time of the peak speed, s."""
        return self.peak_speed_time_normalized * self.duration

    def summary(self) -> dict:
        """This repeat's entry of ``summary.json``'s ``per_repeat`` (without its ``folder``)."""
        replans = self.plans[1:]
        return {
            "repeat": self.repeat,
            "reached": self.reached,
            "status": self.status,
            "replans": self.replans,
            "failed_replans": self.failed_replans,
            "first_plan_iterations": self.plans[0].iterations,
            "first_plan_solve_time_s": self.plans[0].solve_time_s,
            "replan_iterations": [plan.iterations for plan in replans],
            "replan_solve_time_s": [plan.solve_time_s for plan in replans],
            "wall_time_s": self.wall_time_s,
            "duration": self.duration,
            "peak_speed": self.peak_speed,
            "peak_speed_time_s": self.peak_speed_time_s,
            "peak_speed_time_normalized": self.peak_speed_time_normalized,
            "estimator": "true-state" if self.estimation is None else "ekf",
            "true_end_inside": self.true_end_inside,
            "end_error": self.end_error_m,
            "end_nees": self.end_nees,
        }


STATISTICS = ("duration", "peak_speed", "peak_speed_time_s", "peak_speed_time_normalized")
"""The per-repeat numbers that ``summary.json`` summarizes over the reached repeats."""


@dataclass(frozen=True, eq=False)
class MpcResult:
    """What :func:`solve_mpc` returns: every noisy reach of ``task`` and their statistics, in memory."""

    task: TaskConfig = field(repr=False)
    """The task that was executed (``mpc.seed``, ``mpc.repeats`` and ``mpc.first_repeat`` included)."""
    repeats: list[MpcRepeat]
    """One per repeat, in order from ``mpc.first_repeat``."""
    build_time_s: float
    """One-off wall time to build the plan NLP this process used, s."""
    warm_build_time_s: float
    """One-off wall time to build the warm-started replan solver over it, s."""
    wall_time_s: float
    """Wall time of the whole call, s."""

    @property
    def reached(self) -> list[bool]:
        """Per repeat, whether it reached the target."""
        return [repeat.reached for repeat in self.repeats]

    @property
    def success(self) -> bool:
        """Every repeat reached the target."""
        return all(self.reached)

    def statistics(self, name: str) -> dict | None:
        """``{"mean", "std" (ddof = 1), "n"}`` of one of :data:`STATISTICS` over the reached repeats, None if none did."""
        if name not in STATISTICS:
            raise ValueError(f"unknown statistic {name!r}; choose from {', '.join(STATISTICS)}")
        return summary_statistics([getattr(repeat, name) for repeat in self.repeats if repeat.reached])

    def summary(self) -> dict:
        """The numbers of ``summary.json`` (and ``fittsctl mpc --json``), without the folder names:
        durations and times in s, speeds in m/s."""
        return {
            "task": self.task.name,
            "seed": self.task.mpc.seed,
            "repeats": len(self.repeats),
            "reached": sum(self.reached),
            "success": self.success,
            **{name: self.statistics(name) for name in STATISTICS},
            "build_time_s": self.build_time_s,
            "warm_build_time_s": self.warm_build_time_s,
            "wall_time_s": self.wall_time_s,
            "per_repeat": [repeat.summary() for repeat in self.repeats],
            "estimator": self.task.mpc.estimator,
            "true_success_fraction": sum(repeat.true_success for repeat in self.repeats) / len(self.repeats),
            "end_error": summary_statistics([repeat.end_error_m for repeat in self.repeats if repeat.reached]),
            "end_nees": summary_statistics([repeat.end_nees for repeat in self.repeats if repeat.end_nees is not None]),
        }


RepeatWriter = Callable[[int, Execution, float], None]
"""Called with each repeat's index, execution and wall time so far (s) as soon as it is executed."""


def execute_repeats(task: TaskConfig, problem: ReachingProblem, write: RepeatWriter | None = None
                     ) -> tuple[list[Execution], list[MpcRepeat]]:
    """Run ``task.mpc.repeats`` noisy reaches; repeat k draws its noise from ``default_rng([seed, k])``."""
    controller = ModelPredictiveController(problem, task)
    executions, repeats = [], []
    for repeat in range(task.mpc.first_repeat, task.mpc.first_repeat + task.mpc.repeats):
        started = time.perf_counter()
        execution = controller.execute(np.random.default_rng([task.mpc.seed, repeat]), repeat)
        if write is not None:
            write(repeat, execution, time.perf_counter() - started)
        executions.append(execution)
        repeats.append(MpcRepeat.of(controller.model, repeat, execution, time.perf_counter() - started))
    return executions, repeats


def check_mpc_task(task: TaskConfig, source: str) -> None:
    """Raise :class:`ConfigError` (naming ``source``) for a task MPC cannot run: MPC replans open loop, and a
    task needs a reach (:func:`fittsctl.config.check_a_reach`)."""
    check_a_reach(task)
    if task.formulation != "open-loop":
        raise ConfigError(
            source, f"{task.formulation}: MPC replans open-loop plans; plan the feedback formulation with "
            "'fittsctl plan' (MPC senses the hand with mpc.estimator: ekf)", key="formulation",
        )


def solve_mpc(task: TaskConfig) -> MpcResult:
    """Execute ``task`` by online MPC ``task.mpc.repeats`` times in memory; nothing is written.

    The same reaches, noise and numbers as :func:`fittsctl.runs.stages.run_mpc` with the same seed. The plan NLP is built on
    the first solve of its arm, N, formulation and solver settings in this process and reused after. Its
    derivatives are compiled first if the reaches' expected solves (:func:`fittsctl.ocp.problem.expected_solves`:
    repeats x replans) repay that, else this run solves on CasADi's virtual machine while they compile in
    the background for later runs (:func:`fittsctl.ocp.compilation.compile_choice`; the same reaches).
    """
    check_mpc_task(task, f"task {task.name}")
    started = time.perf_counter()
    problem = problem_for(task, expected_solves(task, "mpc"))
    _, repeats = execute_repeats(task, problem)
    return MpcResult(task, repeats, problem.build_time_s, problem.warm_build_time_s, time.perf_counter() - started)
