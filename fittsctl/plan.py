"""The ``plan`` stage: one offline stochastic plan from a task config into a run folder."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from fittsctl.config import TaskConfig
from fittsctl.ocp import plan_parameters, problem_for
from fittsctl.outputs import undone_if_nothing_written
from fittsctl.storage import RESULT_FILE, prepare_plan_folder, write_plan_run
from fittsctl.transcription import PlanSolution


@dataclass(frozen=True)
class PlanRun:
    """What ``run_plan`` did: the solution and where it was written."""

    out_dir: Path
    solution: PlanSolution
    build_time_s: float
    """One-off build time of the NLP this process used (s)."""
    wall_time_s: float
    kept: list[str] = field(default_factory=list)
    """Entries of ``out_dir`` that fittsctl did not write, left in place by ``--force``."""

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
            "kept": self.kept,
        }


def run_plan(task: TaskConfig, out_dir: Path, force: bool = False) -> PlanRun:
    """Solve the offline plan of ``task`` and write its run folder ``out_dir``.

    A solve that does not converge is still written, with ``success = false`` and IPOPT's status. The NLP
    is built (and the solver options checked) before the folder is touched.
    """
    started = time.perf_counter()
    problem = problem_for(task)
    with undone_if_nothing_written(out_dir):
        kept = prepare_plan_folder(out_dir, force)
        parameters = plan_parameters(task)
        solution = problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess))
    write_plan_run(out_dir, task, problem, solution, time.perf_counter() - started)
    return PlanRun(out_dir, solution, problem.build_time_s, time.perf_counter() - started, kept)
