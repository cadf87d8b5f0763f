"""Benchmark of online MPC on the paper's tasks: warm-started replans and whole reaches.

Tasks: start hand (0, 0.30) m; targets (0, y) and (0.1, y) for y in 0.35 .. 0.60; radius 0.03 and 0.04;
one noisy reach per task (seed 0, repeat index = task index), t_iter 0.1 s. One NLP per process.
Targets (2-core machine): warm-started replans median <= 0.3 s and <= 25 iterations; one full reach
<= 3 s median. Run: `python benchmarks/mpc_benchmark.py [--set KEY=VALUE ...]`.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from fittsctl.config import load_task
from fittsctl.mpc import ModelPredictiveController
from fittsctl.plan import problem_for

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)


def main() -> int:
    overrides = [argument for argument in sys.argv[1:] if argument != "--set"]
    base = load_task(REACH, overrides=overrides)
    started = time.perf_counter()
    problem = problem_for(base)
    build_s = time.perf_counter() - started
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"{'x':>5} {'y':>5} {'radius':>6} {'reached':>7} {'plans':>5} {'first it':>8} {'first s':>7} "
          f"{'replan it':>16} {'reach s':>7} {'MD s':>6}")
    first_iterations, first_times, replan_iterations, replan_times, reach_times = [], [], [], [], []
    reached, index = 0, 0
    for x in (0.0, 0.1):
        for y in TARGET_Y:
            for radius in (0.03, 0.04):
                task = base.model_copy(update={"target": (x, y), "radius": radius})
                controller = ModelPredictiveController(problem, task)
                reach_started = time.perf_counter()
                execution = controller.execute(np.random.default_rng([task.mpc.seed, index]))
                reach_times.append(time.perf_counter() - reach_started)
                index += 1
                reached += execution.reached
                first = execution.plans[0].solution
                first_iterations.append(first.iterations)
                first_times.append(first.solve_time_s)
                replans = [record.solution for record in execution.plans[1:]]
                replan_iterations += [solution.iterations for solution in replans]
                replan_times += [solution.solve_time_s for solution in replans]
                print(
                    f"{x:5.2f} {y:5.2f} {radius:6.3f} {str(execution.reached):>7} {len(execution.plans):5d} "
                    f"{first.iterations:8d} {first.solve_time_s:7.3f} "
                    f"{','.join(str(s.iterations) for s in replans):>16} {reach_times[-1]:7.3f} {execution.duration:6.3f}"
                )
    print(f"build: cold NLP {build_s:.2f} s, warm-start solver {problem.warm_build_time_s:.2f} s (once per process)")
    print(f"reaches {index}, reached {reached}; replans {len(replan_times)}")
    print(f"cold first plan: median {statistics.median(first_iterations):.1f} iterations, "
          f"{statistics.median(first_times):.3f} s")
    print(f"warm replans: median {statistics.median(replan_iterations):.1f} iterations (max {max(replan_iterations)}), "
          f"median {statistics.median(replan_times):.3f} s (max {max(replan_times):.3f} s)")
    print(f"full reach: median {statistics.median(reach_times):.3f} s (max {max(reach_times):.3f} s)")
    return 0 if reached == index else 3


if __name__ == "__main__":
    raise SystemExit(main())
