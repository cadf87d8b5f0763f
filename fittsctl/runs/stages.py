"""The ``plan`` and ``mpc`` stages into run folders: the solve of :func:`fittsctl.ocp.plan.solve_plan` and the
reaches of :func:`fittsctl.control.mpc.solve_mpc`, written in the run format (:mod:`fittsctl.runs.storage`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from fittsctl.config import TaskConfig, check_a_reach
from fittsctl.control.execution import Execution
from fittsctl.control.mpc import MpcResult, check_mpc_task, execute_repeats
from fittsctl.ocp.plan import PlanResult, plan_result, plan_starts
from fittsctl.ocp.problem import expected_solves, problem_for
from fittsctl.ocp.transcription import PlanSolution
from fittsctl.runs.outputs import undone_if_nothing_written
from fittsctl.runs.storage import (
    RESULT_FILE,
    MpcSummary,
    RepeatSummary,
    prepare_mpc_folder,
    prepare_plan_folder,
    prepare_repeat_folder,
    repeat_folder_name,
    write_execution,
    write_plan_run,
)


@dataclass(frozen=True)
class PlanRun:
    """What ``run_plan`` did: the plan and where it was written."""

    out_dir: Path
    result: PlanResult
    solution: PlanSolution
    """The solve itself, with IPOPT's primal-dual point."""
    wall_time_s: float
    """Wall time of the whole run, the write included, s."""
    kept: list[str] = field(default_factory=list)
    """Entries of ``out_dir`` that fittsctl did not write, left in place by ``--force``."""

    @property
    def build_time_s(self) -> float:
        """One-off build time of the NLP this process used (s)."""
        return self.result.build_time_s

    def summary(self) -> dict:
        """The ``--json`` document of ``fittsctl plan``."""
        return {**self.result.summary(), "output": str(self.out_dir / RESULT_FILE), "kept": self.kept}


def run_plan(task: TaskConfig, out_dir: Path, force: bool = False, hint: bool = True) -> PlanRun:
    """Solve the offline plan of ``task`` and write its run folder ``out_dir``.

    A solve that does not converge is still written, with ``success = false``, IPOPT's status and the
    open-loop radius hint if there is one (:attr:`fittsctl.ocp.plan.PlanResult.hint`; ``hint=False`` skips its solves, as a
    sweep does, whose failed trials on small targets are expected results). The NLP is built (and the solver options
    checked) before the folder is touched; see :func:`fittsctl.ocp.plan.solve_plan` for when it is compiled.
    """
    check_a_reach(task)
    started = time.perf_counter()
    problem = problem_for(task, expected_solves(task))
    with undone_if_nothing_written(out_dir):
        kept = prepare_plan_folder(out_dir, force)
        starts, radius_hint = plan_starts(task, problem, hint)
    result = plan_result(task, problem, starts, radius_hint, started)
    write_plan_run(out_dir, task, problem, starts, result.wall_time_s, radius_hint)
    return PlanRun(out_dir, result, starts.plan, time.perf_counter() - started, kept)


@dataclass(frozen=True)
class MpcRun:
    """What ``run_mpc`` did."""

    out_dir: Path
    result: MpcResult
    executions: list[Execution]
    """Each repeat's execution, with every plan's IPOPT primal-dual point."""
    summary: MpcSummary
    kept: list[str] = field(default_factory=list)
    """Entries of ``out_dir`` that fittsctl did not write, left in place by ``--force``."""

    @property
    def reached(self) -> bool:
        return self.result.success


def run_mpc(task: TaskConfig, out_dir: Path, force: bool = False) -> MpcRun:
    """Run ``task.mpc.repeats`` noisy MPC reaches into ``out_dir/repeat-NNN/`` and ``out_dir/summary.json``.

    Repeat k draws its noise from ``numpy.random.default_rng([seed, k])``: a run is reproducible and
    repeats are independent. Every repeat is written, reached or not, as soon as it is executed.
    """
    check_mpc_task(task, f"task {task.name}")
    started = time.perf_counter()
    problem = problem_for(task, expected_solves(task, "mpc"))

    def write(repeat: int, execution: Execution, wall_time_s: float) -> None:
        single = task.model_copy(update={"mpc": task.mpc.model_copy(update={"first_repeat": repeat, "repeats": 1})})
        write_execution(prepare_repeat_folder(out_dir, repeat), single, problem, execution, repeat, wall_time_s)

    with undone_if_nothing_written(out_dir):
        kept = prepare_mpc_folder(out_dir, task.mpc.first_repeat, task.mpc.repeats, force)
        executions, repeats = execute_repeats(task, problem, write)
    result = MpcResult(task, repeats, problem.build_time_s, problem.warm_build_time_s, time.perf_counter() - started)
    document = result.summary()
    per_repeat = [RepeatSummary(folder=repeat_folder_name(entry["repeat"]), **entry) for entry in document.pop("per_repeat")]
    summary = MpcSummary(**document, per_repeat=per_repeat, output=str(out_dir))
    summary.write(out_dir)
    return MpcRun(out_dir, result, executions, summary, kept)
