"""The ``plan`` stage: one offline stochastic plan from a task config into a run folder."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from fittsctl.config import TaskConfig
from fittsctl.model import ArmModel
from fittsctl.ocp import PlanParameters, PlanSolution, ReachingProblem
from fittsctl.storage import RESULT_FILE, prepare_run_folder, write_run_folder, write_trajectory

_problems: dict[str, ReachingProblem] = {}


def problem_for(task: TaskConfig) -> ReachingProblem:
    """The NLP for this task's arm, node count, noise linearization and solver settings, built once per process."""
    key = task.model.model_dump_json() + str(task.nodes) + task.noise_linearization + task.solver.model_dump_json()
    if key not in _problems:
        _problems[key] = ReachingProblem(ArmModel.build(task.model), task.nodes, task.solver, task.noise_linearization)
    return _problems[key]


def plan_parameters(task: TaskConfig) -> PlanParameters:
    """The first plan's parameters: start at rest in the task's start posture."""
    return PlanParameters(
        start_state=np.array([*task.start_joints_rad, 0.0, 0.0]),
        target=np.array(task.target),
        radius=task.radius,
        velocity_accuracy=task.velocity_accuracy,
        motor_noise_std=task.motor_noise_std,
        initial_covariance=np.diag(task.initial_covariance),
        k_u=task.k_u,
        k_t=task.k_t,
    )


@dataclass(frozen=True)
class HandTrajectory:
    """Hand quantities along a state trajectory of K nodes."""

    position: np.ndarray
    """(K, 2), m."""
    velocity: np.ndarray
    """(K, 2), m/s."""
    position_covariance: np.ndarray | None
    """(K, 2, 2), m^2: ``H P H^T`` with ``H = dp/dx``; ``None`` without state covariances."""

    @classmethod
    def of(cls, model: ArmModel, state: np.ndarray, covariance: np.ndarray | None = None) -> HandTrajectory:
        nodes = state.shape[0]
        position = np.array(model.hand_position.map(nodes)(state.T)).T
        velocity = np.array(model.hand_velocity.map(nodes)(state.T)).T
        position_covariance = None
        if covariance is not None:
            # the mapped (2 x 4) Jacobians come side by side: (2, 4 nodes) -> (nodes, 2, 4)
            jacobians = np.array(model.hand_position_jacobian.map(nodes)(state.T)).reshape(2, nodes, 4).transpose(1, 0, 2)
            position_covariance = jacobians @ covariance @ jacobians.transpose(0, 2, 1)
        return cls(position, velocity, position_covariance)


def write_plan_group(group: h5py.Group, problem: ReachingProblem, solution: PlanSolution, time_offset_s: float = 0.0):
    """One plan in the FORMAT.md plan layout, with its ``/solver`` attributes, into ``group``."""
    hand = HandTrajectory.of(problem.model, solution.state, solution.covariance)
    write_trajectory(
        group,
        solution.time + time_offset_s,
        solution.state,
        solution.activation,
        hand.position,
        hand.velocity,
        problem.model.config.muscles.names,
        solution.covariance,
        hand.position_covariance,
    )
    solver = group.create_group("solver")
    solver.attrs.update(
        {
            "return_status": solution.return_status,
            "success": solution.success,
            "iterations": solution.iterations,
            "solve_time_s": solution.solve_time_s,
            "build_time_s": problem.build_time_s,
            "objective": solution.objective,
            "linear_solver": problem.settings.linear_solver,
            "hessian": problem.settings.hessian,
        }
    )


def write_task_group(result: h5py.File, task: TaskConfig, parameters: PlanParameters) -> None:
    group = result.create_group("task")
    group.attrs.update(
        {
            "name": task.name,
            "start_state": parameters.start_state,
            "target": parameters.target,
            "radius": task.radius,
            "velocity_accuracy": task.velocity_accuracy,
            "motor_noise_std": task.motor_noise_std,
            "initial_covariance": parameters.initial_covariance,
            "nodes": task.nodes,
            "noise_linearization": task.noise_linearization,
            "k_u": task.k_u,
            "k_t": task.k_t,
        }
    )


@dataclass(frozen=True)
class PlanRun:
    """What ``run_plan`` did: the solution and where it was written."""

    out_dir: Path
    solution: PlanSolution
    build_time_s: float
    """One-off build time of the NLP this process used (s)."""
    wall_time_s: float

    def summary(self) -> dict:
        """The ``--json`` document of ``fittsctl plan``."""
        solution = self.solution
        return {
            "success": solution.success,
            "status": solution.return_status,
            "duration": solution.duration,
            "iterations": solution.iterations,
            "solve_time_s": solution.solve_time_s,
            "build_time_s": self.build_time_s,
            "objective": solution.objective,
            "output": str(self.out_dir / RESULT_FILE),
        }


def run_plan(task: TaskConfig, out_dir: Path, force: bool = False) -> PlanRun:
    """Solve the offline plan of ``task`` and write its run folder ``out_dir``.

    A solve that does not converge is still written, with ``success = false`` and IPOPT's status.
    """
    started = time.perf_counter()
    prepare_run_folder(out_dir, force)
    problem = problem_for(task)
    parameters = plan_parameters(task)
    solution = problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess))

    attributes = {
        "mode": "plan",
        "success": solution.success,
        "status": solution.return_status,
        "duration": solution.duration,
        "wall_time_s": time.perf_counter() - started,
    }

    def fill(result: h5py.File) -> None:
        write_task_group(result, task, parameters)
        write_plan_group(result, problem, solution)

    write_run_folder(out_dir, task.to_yaml(), attributes, fill)
    return PlanRun(out_dir, solution, problem.build_time_s, time.perf_counter() - started)
