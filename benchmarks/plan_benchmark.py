"""Benchmark of the offline plan on the paper's tasks: iterations, solve time and the one-off build.

Tasks: start hand (0, 0.30) m; targets (0, y) and (0.1, y) for y in 0.35 .. 0.60; radius 0.03 and 0.04.
One NLP is built once and re-solved for every task, as a sweep worker does.
Targets (2-core machine): median solve <= 1 s and <= 60 iterations, none above 200, build <= 5 s, all converged.
Run: `python benchmarks/plan_benchmark.py [KEY=VALUE ...]` (task overrides). Writes benchmarks/results/plan.json;
exit code 0 when every target is met, 1 when one is missed.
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
from fittsctl.ocp.problem import plan_parameters, problem_for

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)
HEADER = f"{'target x':>8} {'target y':>8} {'radius':>6} {'status':<26} {'iter':>5} {'solve s':>8} {'T s':>7}"
ROW = "{target_x:8.2f} {target_y:8.2f} {radius:6.3f} {status:<26} {iterations:5d} {solve_time_s:8.3f} {duration_s:7.4f}"


def main() -> int:
    task = load_task(REACH, overrides=sys.argv[1:])
    report = BenchmarkReport("plan", HEADER, ROW)
    started = time.perf_counter()
    problem = problem_for(task)
    build_s = time.perf_counter() - started
    base = plan_parameters(task)
    print(f"NLP: {problem.n_variables} variables, {problem.n_constraints} constraints; build {build_s:.2f} s")
    iterations, times, converged = [], [], 0
    for x in (0.0, 0.1):
        for y in TARGET_Y:
            for radius in (0.03, 0.04):
                parameters = dataclasses.replace(base, target=np.array([x, y]), radius=radius)
                plan = problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess))
                iterations.append(plan.iterations)
                times.append(plan.solve_time_s)
                converged += plan.success
                report.row(target_x=x, target_y=y, radius=radius, status=plan.return_status, success=plan.success,
                           iterations=plan.iterations, solve_time_s=plan.solve_time_s, duration_s=plan.duration)
    report.figure("variables", problem.n_variables, "variables")
    report.figure("constraints", problem.n_constraints, "constraints")
    report.figure("max_solve_time", max(times), "s")
    print(
        f"tasks {len(times)}, converged {converged}; iterations median {statistics.median(iterations):.1f}, "
        f"max {max(iterations)}; solve time median {statistics.median(times):.3f} s, max {max(times):.3f} s; "
        f"build {build_s:.2f} s"
    )
    report.target("median_solve_time", statistics.median(times), "<=", 1.0, "s")
    report.target("median_iterations", statistics.median(iterations), "<=", 60, "iterations")
    report.target("max_iterations", max(iterations), "<=", 200, "iterations")
    report.target("build_time", build_s, "<=", 5.0, "s")
    report.target("converged", converged, "==", len(times), "tasks")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
