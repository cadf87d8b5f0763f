"""Benchmark of the feedback plan (``formulation: feedback``) on the paper's 32 benchmark tasks.

The tasks of plan_benchmark.py: start hand (0, 0.30) m; targets (0, y) and (0.1, y) for y in 0.35 .. 0.60;
radius 0.03 and 0.04. Each is solved as ``fittsctl plan`` solves it: the open-loop plan first (its NLP built
once), then the feedback plan from the open-loop optimum with K = 0 (its NLP built once). The solve time
and iterations are the feedback solve's; the open-loop guess is reported beside them.
Targets (2-core machine): all converge, median solve <= 2 s, median iterations <= 150.
Run: `python benchmarks/feedback_benchmark.py [KEY=VALUE ...]` (task overrides). Writes
benchmarks/results/feedback.json; exit code 0 when every target is met, 1 when one is missed.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.config import load_task
from fittsctl.ocp.problem import plan_parameters, problem_for, solve_first_plan

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)
HEADER = (f"{'target x':>8} {'target y':>8} {'radius':>6} {'status':<26} {'iter':>5} {'solve s':>8} {'T s':>7} "
          f"{'T open s':>8} {'guess it':>8} {'guess s':>7}")
ROW = ("{target_x:8.2f} {target_y:8.2f} {radius:6.3f} {status:<26} {iterations:5d} {solve_time_s:8.3f} {duration_s:7.4f} "
       "{open_loop_duration_s:8.4f} {guess_iterations:8d} {guess_solve_time_s:7.3f}")


def main() -> int:
    task = load_task(REACH, overrides=["formulation=feedback", *sys.argv[1:]])
    report = BenchmarkReport("feedback", HEADER, ROW)
    started = time.perf_counter()
    problem_for(task.with_changes(formulation="open-loop"))
    open_loop_build_s = time.perf_counter() - started
    started = time.perf_counter()
    problem = problem_for(task)
    build_s = time.perf_counter() - started
    base = plan_parameters(task)
    print(f"feedback NLP: {problem.n_variables} variables, {problem.n_constraints} constraints; build {build_s:.2f} s "
          f"(open-loop NLP {open_loop_build_s:.2f} s)")
    iterations, times, converged, faster = [], [], 0, 0
    for x in (0.0, 0.1):
        for y in TARGET_Y:
            for radius in (0.03, 0.04):
                parameters = dataclasses.replace(base, target=np.array([x, y]), radius=radius)
                plan = solve_first_plan(task.with_changes(target=[x, y], radius=radius), problem, parameters)
                guess = plan.first_guess
                open_loop = problem_for(task.with_changes(formulation="open-loop"))
                open_plan = open_loop.solve(parameters, open_loop.initial_guess(parameters, task.initial_guess))
                iterations.append(plan.iterations)
                times.append(plan.solve_time_s)
                converged += plan.success
                faster += plan.duration < open_plan.duration
                report.row(target_x=x, target_y=y, radius=radius, status=plan.return_status, success=plan.success,
                           iterations=plan.iterations, solve_time_s=plan.solve_time_s, duration_s=plan.duration,
                           open_loop_duration_s=open_plan.duration, guess_iterations=guess.iterations,
                           guess_solve_time_s=guess.solve_time_s)
    report.figure("variables", problem.n_variables, "variables")
    report.figure("constraints", problem.n_constraints, "constraints")
    report.figure("open_loop_build_time", open_loop_build_s, "s")
    report.figure("max_solve_time", max(times), "s")
    report.figure("max_iterations", max(iterations), "iterations")
    report.figure("faster_than_open_loop", faster, "tasks")
    print(
        f"tasks {len(times)}, converged {converged}, faster than open loop {faster}; iterations median "
        f"{statistics.median(iterations):.1f}, max {max(iterations)}; solve time median {statistics.median(times):.3f} s, "
        f"max {max(times):.3f} s; build {build_s:.2f} s"
    )
    report.target("median_solve_time", statistics.median(times), "<=", 2.0, "s")
    report.target("median_iterations", statistics.median(iterations), "<=", 150, "iterations")
    report.target("converged", converged, "==", len(times), "tasks")
    report.figure("build_time", build_s, "s")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
