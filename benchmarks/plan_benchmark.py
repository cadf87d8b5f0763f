"""Benchmark of the offline plan on the paper's tasks: iterations, solve time and the one-off build.

Tasks: start hand (0, 0.30) m; targets (0, y) and (0.1, y) for y in 0.35 .. 0.60; radius 0.03 and 0.04.
One NLP is built once and re-solved for every task, as a sweep worker does. Run: `make benchmark`.
Targets (2-core machine): median solve <= 1 s and <= 60 iterations, none above 200, build <= 5 s, all converged.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from fittsctl.config import load_task
from fittsctl.plan import plan_parameters, problem_for

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)


def main() -> int:
    task = load_task(REACH, overrides=sys.argv[1:])
    started = time.perf_counter()
    problem = problem_for(task)
    build_s = time.perf_counter() - started
    base = plan_parameters(task)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"NLP: {problem.n_variables} variables, {problem.n_constraints} constraints; build {build_s:.2f} s")
    print(f"{'target x':>8} {'target y':>8} {'radius':>6} {'status':<26} {'iter':>5} {'solve s':>8} {'T s':>7}")
    iterations, times, converged = [], [], 0
    for x in (0.0, 0.1):
        for y in TARGET_Y:
            for radius in (0.03, 0.04):
                parameters = dataclasses.replace(base, target=np.array([x, y]), radius=radius)
                plan = problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess))
                iterations.append(plan.iterations)
                times.append(plan.solve_time_s)
                converged += plan.success
                print(
                    f"{x:8.2f} {y:8.2f} {radius:6.3f} {plan.return_status:<26} {plan.iterations:5d} "
                    f"{plan.solve_time_s:8.3f} {plan.duration:7.4f}"
                )
    print(
        f"tasks {len(times)}, converged {converged}; iterations median {statistics.median(iterations):.1f}, "
        f"max {max(iterations)}; solve time median {statistics.median(times):.3f} s, max {max(times):.3f} s; "
        f"build {build_s:.2f} s"
    )
    return 0 if converged == len(times) else 3


if __name__ == "__main__":
    raise SystemExit(main())
