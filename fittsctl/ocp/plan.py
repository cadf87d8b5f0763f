"""One offline stochastic plan of a task, in memory (:func:`solve_plan`;
:func:`fittsctl.runs.stages.run_plan` writes the same solve into a run folder)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fittsctl.config import TaskConfig, check_a_reach
from fittsctl.models.arm import ArmModel, HandTrajectory
from fittsctl.ocp.multi_start import MultiStartPlan, solve_starts
from fittsctl.ocp.problem import RadiusHint, ReachingProblem, expected_solves, open_loop_radius_hint, plan_parameters, problem_for
from fittsctl.ocp.transcription import FeedbackLaw, FirstGuess, PlanSolution


@dataclass(frozen=True, eq=False)
class SolvedPlan:
    """One solved plan as plain numpy arrays: K = N + 1 points, the layout of a plan in ``result.h5``."""

    time: np.ndarray = field(repr=False)
    """(K,), s: point times; 0 .. T for an offline plan, simulation time for a plan of an MPC reach."""
    state: np.ndarray = field(repr=False)
    """(K, 4), rad and rad/s: the mean state ``[q_s, q_e, dq_s, dq_e]``."""
    activation: np.ndarray = field(repr=False)
    """(K, 6), dimensionless: muscle activations u, in the model's muscle order."""
    covariance: np.ndarray = field(repr=False)
    """(K, 4, 4): the state covariance P of the propagation (rad^2, rad^2/s, (rad/s)^2 by entry); ``[0]`` is P_0."""
    hand: HandTrajectory = field(repr=False)
    """Hand position (K, 2) m, velocity (K, 2) m/s and position covariance (K, 2, 2) m^2 along the plan."""
    duration: float
    """Planned movement duration T, s."""
    success: bool
    """IPOPT converged."""
    status: str
    """IPOPT's return status, e.g. ``Solve_Succeeded``."""
    iterations: int
    """IPOPT iterations."""
    solve_time_s: float
    """Wall time of the IPOPT solve, s."""
    objective: float
    """Final cost."""

    @staticmethod
    def fields_of(model: ArmModel, solution: PlanSolution, time_offset_s: float = 0.0) -> dict:
        """The fields of a :class:`SolvedPlan` for ``solution``, its times moved by ``time_offset_s``."""
        return {
            "time": solution.time + time_offset_s,
            "state": solution.state,
            "activation": solution.activation,
            "covariance": solution.covariance,
            "hand": HandTrajectory.of(model, solution.state, solution.covariance),
            "duration": solution.duration,
            "success": solution.success,
            "status": solution.return_status,
            "iterations": solution.iterations,
            "solve_time_s": solution.solve_time_s,
            "objective": solution.objective,
        }


@dataclass(frozen=True, eq=False)
class PlanResult(SolvedPlan):
    """What :func:`solve_plan` returns: the offline plan of ``task`` and what solving it took."""

    task: TaskConfig = field(repr=False)
    """The task that was solved."""
    build_time_s: float
    """One-off wall time to build the NLP this process used (s); a later solve of the same NLP reuses it."""
    wall_time_s: float
    """Wall time of this call, s (the NLP's build included only if this call built it)."""
    first_guess: FirstGuess | None = None
    """Where the solve started (the feedback plan: from the open-loop optimum, solved first)."""
    feedback: FeedbackLaw | None = field(default=None, repr=False)
    """The planned feedback gains, sensed mean and command stds of a feedback plan; None open loop."""
    starts: MultiStartPlan | None = field(default=None, repr=False)
    """Every start of multi-start planning (``planning.starts``), this plan being the selected one."""
    hint: RadiusHint | None = None
    """For an open-loop plan that failed where a larger radius converges: that radius, and what to try
    (:func:`fittsctl.ocp.problem.open_loop_radius_hint`); None otherwise."""

    def summary(self) -> dict:
        """The numbers of ``fittsctl plan --json``: success, status, duration (s), iterations, solve and
        build time (s), objective, formulation, first guess, ``hint`` (text or null: see :attr:`hint`) and
        ``open_loop_feasible_radius`` (m, the hint's; null without one)."""
        return {
            "success": self.success,
            "status": self.status,
            "duration": self.duration,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time_s,
            "build_time_s": self.build_time_s,
            "objective": self.objective,
            "formulation": self.task.formulation,
            "first_guess": self.first_guess.source if self.first_guess else None,
            "hint": self.hint.text if self.hint else None,
            "open_loop_feasible_radius": self.hint.feasible_radius_m if self.hint else None,
            **(self.starts_summary() if self.starts is not None and self.starts.random else {}),
        }

    def starts_summary(self) -> dict:
        """Multi-start planning in ``--json``: starts, converged starts, distinct optima, the selected start
        (-1: none converged) and how many starts reached the least-cost optimum."""
        starts = self.starts
        return {
            "starts": len(starts.solutions),
            "converged_starts": int(sum(solution.success for solution in starts.solutions)),
            "optima": starts.optima,
            "selected_start": starts.selected,
            "starts_at_best_optimum": int(sum(starts.optimum == 0)),
        }


def plan_starts(task: TaskConfig, problem: ReachingProblem, hint: bool) -> tuple[MultiStartPlan, RadiusHint | None]:
    starts = solve_starts(task, problem, plan_parameters(task))
    return starts, None if starts.success or not hint else open_loop_radius_hint(task, problem, starts.plan)


def plan_result(task: TaskConfig, problem: ReachingProblem, starts: MultiStartPlan, hint: RadiusHint | None,
            started: float) -> PlanResult:
    solution = starts.plan
    fields = SolvedPlan.fields_of(ArmModel.build(task.model), solution)
    fields["success"] = starts.success
    return PlanResult(
        **fields,
        task=task,
        build_time_s=problem.build_time_s,
        wall_time_s=time.perf_counter() - started,
        first_guess=solution.first_guess,
        feedback=solution.feedback,
        starts=starts,
        hint=hint,
    )


def solve_plan(task: TaskConfig, hint: bool = True) -> PlanResult:
    """Solve the offline plan of ``task`` in memory; nothing is written.

    The NLP is built on the first solve of its arm, N, formulation and solver settings in this process
    and reused after (``task.with_changes(radius=0.02)`` is solved on the same NLP). A first plan whose
    compiled derivatives are not cached yet runs on CasADi's virtual machine while they compile in the
    background for later processes (the same optimum; :func:`fittsctl.ocp.problem.expected_solves` and
    :func:`fittsctl.ocp.compilation.compile_choice`); to solve many plans in one process compiled, compile
    first: ``solver.compile: always``. A solve that does not converge is returned with ``success = False``
    and IPOPT's status, and for an open-loop plan with a :attr:`PlanResult.hint` where a larger radius converges
    (up to five more solves; ``hint=False`` skips them).
    """
    check_a_reach(task)
    started = time.perf_counter()
    problem = problem_for(task, expected_solves(task))
    return plan_result(task, problem, *plan_starts(task, problem, hint), started)
