"""Online nonlinear MPC of MODEL.md (the paper's Algorithm 1), and the ``mpc`` stage.

The first plan starts at rest. Each plan executes ``min(ceil(t_iter / dt), N)`` of its intervals on
the noisy arm (one motor noise sample per interval, from a seeded generator); then the plan is
re-solved from the executed state, with ``u_0`` fixed to the last applied activation, warm-started
from the previous solution shifted in time. The hand's stop region is checked after every executed
interval: inside the target (per axis ``|p - p_target| < r``) and slow (per axis ``|v| < v_acc``).
A replan that fails is recorded and the previous plan's next activations are executed instead.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fittsctl.config import TaskConfig
from fittsctl.execution import Execution, PlanRecord
from fittsctl.kinematics import N_MUSCLES
from fittsctl.metrics import summary_statistics, velocity_peak
from fittsctl.model import ArmModel, HandTrajectory
from fittsctl.ocp import ReachingProblem, plan_parameters, problem_for
from fittsctl.outputs import undone_if_nothing_written
from fittsctl.simulation import ArmSimulator, sample_motor_noise
from fittsctl.storage import MpcSummary, RepeatSummary, prepare_mpc_folder, prepare_repeat_folder, write_execution


class ModelPredictiveController:
    """The MPC loop of one task over one plan NLP; :meth:`execute` runs one noisy reach."""

    def __init__(self, problem: ReachingProblem, task: TaskConfig):
        self.problem, self.task, self.settings = problem, task, task.mpc
        self.simulator = ArmSimulator(problem.model, task.mpc.integrator)

    def _in_stop_region(self, state: np.ndarray) -> bool:
        task, model = self.task, self.problem.model
        position = np.array(model.hand_position(state)).ravel()
        velocity = np.array(model.hand_velocity(state)).ravel()
        return bool(np.all(np.abs(position - task.target) < task.radius) and np.all(np.abs(velocity) < task.velocity_accuracy))

    def execute(self, rng: np.random.Generator) -> Execution:
        problem, task, settings = self.problem, self.task, self.settings
        intervals = problem.intervals
        first_parameters = plan_parameters(task)
        current = problem.solve(first_parameters, problem.initial_guess(first_parameters, task.initial_guess))
        records = [[0.0, current, 0]]
        state = first_parameters.start_state.copy()
        times, states, activations, noises = [0.0], [state], [current.activation[0]], []
        if not current.success:
            return self._execution(times, states, activations, noises, records, False, f"first plan failed ({current.return_status})")
        in_use, offset, now = 0, 0, 0.0
        while True:
            dt = current.duration / intervals
            chunk = min(max(math.ceil(settings.replan_interval / dt - 1e-9), 1), intervals - offset)
            reached = False
            for i in range(offset, offset + chunk):
                noise = sample_motor_noise(rng, task.motor_noise_std, dt, ())
                try:
                    state = self.simulator.step(state, current.activation[i], current.activation[i + 1], noise, dt)
                except RuntimeError as error:  # the Newton solve of the executed system did not converge
                    reason = str(error).strip().splitlines()[-1]
                    return self._execution(
                        times, states, activations, noises, records, False,
                        f"executed system: integration failed at t = {now:.4f} s ({reason})",
                    )
                now += dt
                times.append(now)
                states.append(state)
                activations.append(current.activation[i + 1])
                noises.append(noise)
                records[in_use][2] += 1
                if self._in_stop_region(state):
                    reached = True
                    break
            offset = i + 1
            if reached:
                return self._execution(times, states, activations, noises, records, True, "reached")
            if len(records) - 1 >= settings.max_replans:
                return self._execution(
                    times, states, activations, noises, records, False, f"not reached after {settings.max_replans} replans"
                )
            parameters = dataclasses.replace(
                first_parameters,
                start_state=state,
                start_activation=current.activation[offset],
                initial_covariance=(
                    current.covariance[offset] if settings.replan_covariance == "predicted" else first_parameters.initial_covariance
                ),
            )
            solution = problem.solve(parameters, problem.shifted_start(current, offset * dt, parameters), warm=True)
            records.append([now, solution, 0])
            if solution.success:
                current, in_use, offset = solution, len(records) - 1, 0
            elif offset >= intervals:
                return self._execution(
                    times, states, activations, noises, records, False,
                    f"no usable plan: replan {len(records) - 1} failed ({solution.return_status}) at the end of the previous plan",
                )

    def _execution(self, times, states, activations, noises, records, reached: bool, status: str) -> Execution:
        failed = sum(not solution.success for _, solution, _ in records[1:])
        if failed and reached:
            status += f" ({failed} failed replan{'s' if failed > 1 else ''}: the previous plan was continued)"
        return Execution(
            time=np.array(times),
            state=np.array(states),
            activation=np.array(activations),
            noise=np.array(noises).reshape(-1, N_MUSCLES),
            plans=[PlanRecord(start, solution, executed) for start, solution, executed in records],
            reached=reached,
            status=status,
        )


def kinematics_summary(model: ArmModel, execution: Execution) -> dict:
    """Duration, peak hand speed and its time (absolute and normalized by the duration) of one reach."""
    peak_speed, peak_time = velocity_peak(execution.time, HandTrajectory.of(model, execution.state).velocity)
    return {
        "duration": execution.duration,
        "peak_speed": peak_speed,
        "peak_speed_time_s": peak_time * execution.duration,
        "peak_speed_time_normalized": peak_time,
    }


@dataclass(frozen=True)
class MpcRun:
    """What ``run_mpc`` did."""

    out_dir: Path
    executions: list[Execution]
    summary: MpcSummary
    kept: list[str] = field(default_factory=list)
    """Entries of ``out_dir`` that fittsctl did not write, left in place by ``--force``."""

    @property
    def reached(self) -> bool:
        return all(execution.reached for execution in self.executions)


def run_mpc(task: TaskConfig, out_dir: Path, force: bool = False) -> MpcRun:
    """Run ``task.mpc.repeats`` noisy MPC reaches into ``out_dir/repeat-NNN/`` and ``out_dir/summary.json``.

    Repeat k draws its noise from ``numpy.random.default_rng([seed, k])``: a run is reproducible and
    repeats are independent. Every repeat is written, reached or not.
    """
    started = time.perf_counter()
    problem = problem_for(task)
    with undone_if_nothing_written(out_dir):
        kept = prepare_mpc_folder(out_dir, task.mpc.first_repeat, task.mpc.repeats, force)
        controller = ModelPredictiveController(problem, task)
        executions, repeats = [], []
        for repeat in range(task.mpc.first_repeat, task.mpc.first_repeat + task.mpc.repeats):
            repeat_started = time.perf_counter()
            execution = controller.execute(np.random.default_rng([task.mpc.seed, repeat]))
            folder = prepare_repeat_folder(out_dir, repeat)
            single = task.model_copy(update={"mpc": task.mpc.model_copy(update={"first_repeat": repeat, "repeats": 1})})
            write_execution(folder, single, problem, execution, repeat, time.perf_counter() - repeat_started)
            replan_records = execution.plans[1:]
            repeats.append(
                RepeatSummary(
                    repeat=repeat,
                    folder=folder.name,
                    reached=execution.reached,
                    status=execution.status,
                    replans=execution.replans,
                    failed_replans=execution.failed_replans,
                    first_plan_iterations=execution.plans[0].solution.iterations,
                    first_plan_solve_time_s=execution.plans[0].solution.solve_time_s,
                    replan_iterations=[record.solution.iterations for record in replan_records],
                    replan_solve_time_s=[record.solution.solve_time_s for record in replan_records],
                    wall_time_s=time.perf_counter() - repeat_started,
                    **kinematics_summary(problem.model, execution),
                )
            )
            executions.append(execution)
    reached = [entry for entry in repeats if entry.reached]
    summary = MpcSummary(
        task=task.name,
        seed=task.mpc.seed,
        repeats=len(repeats),
        reached=len(reached),
        success=len(reached) == len(repeats),
        **{
            key: summary_statistics([getattr(entry, key) for entry in reached])
            for key in ("duration", "peak_speed", "peak_speed_time_s", "peak_speed_time_normalized")
        },
        build_time_s=problem.build_time_s,
        warm_build_time_s=problem.warm_build_time_s,
        wall_time_s=time.perf_counter() - started,
        per_repeat=repeats,
        output=str(out_dir),
    )
    summary.write(out_dir)
    return MpcRun(out_dir, executions, summary, kept)
