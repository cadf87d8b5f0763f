"""Benchmark of online MPC on the paper's tasks: warm-started replans and whole reaches.

Tasks: start hand (0, 0.30) m; targets (0, y) and (0.1, y) for y in 0.35 .. 0.60; radius 0.03 and 0.04;
one noisy reach per task (seed 0, repeat index = task index), t_iter 0.1 s. One NLP per process.
Targets (2-core machine): warm-started replans median <= 0.3 s and <= 25 iterations; one full reach
<= 3 s median; every task reached. Run: `python benchmarks/mpc_benchmark.py [--reach=FILE] [--set KEY=VALUE ...]`
(FILE: the example reach in configs/ whose model and settings are used, by default reach.yaml; e.g.
reach-activation.yaml, reach-arm3.yaml). Writes benchmarks/results/mpc.json (mpc-FILE.json for another reach);
exit code 0 when every target is met, 1 when one is missed.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.config import load_task
from fittsctl.control.mpc import ModelPredictiveController
from fittsctl.ocp.problem import problem_for

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)
HEADER = (f"{'x':>5} {'y':>5} {'radius':>6} {'reached':>7} {'plans':>5} {'first it':>8} {'first s':>7} "
          f"{'replan it':>18} {'reach s':>7} {'MD s':>6}")
ROW = ("{target_x:5.2f} {target_y:5.2f} {radius:6.3f} {reached!s:>7} {plans:5d} {first_iterations:8d} "
       "{first_solve_time_s:7.3f} {replan_iterations!s:>18} {reach_time_s:7.3f} {duration_s:6.3f}")


def main() -> int:
    reach = next((argument.removeprefix("--reach=") for argument in sys.argv[1:] if argument.startswith("--reach=")), "reach.yaml")
    overrides = [argument for argument in sys.argv[1:] if argument != "--set" and not argument.startswith("--reach=")]
    base = load_task(CONFIGS / reach, overrides=overrides)
    report = BenchmarkReport("mpc" if reach == "reach.yaml" else f"mpc-{Path(reach).stem}", HEADER, ROW)
    started = time.perf_counter()
    problem = problem_for(base)
    build_s = time.perf_counter() - started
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
                report.row(
                    target_x=x, target_y=y, radius=radius, reached=execution.reached, status=execution.status,
                    plans=len(execution.plans), first_iterations=first.iterations, first_solve_time_s=first.solve_time_s,
                    replan_iterations=[solution.iterations for solution in replans],
                    replan_solve_times_s=[solution.solve_time_s for solution in replans],
                    reach_time_s=reach_times[-1], duration_s=execution.duration,
                )
    report.figure("reaches", index, "reaches")
    report.figure("replans", len(replan_times), "replans")
    report.figure("cold_build_time", build_s, "s")
    report.figure("warm_build_time", problem.warm_build_time_s, "s")
    report.figure("first_plan_median_iterations", statistics.median(first_iterations), "iterations")
    report.figure("first_plan_median_solve_time", statistics.median(first_times), "s")
    report.figure("replan_max_iterations", max(replan_iterations), "iterations")
    report.figure("replan_max_solve_time", max(replan_times), "s")
    report.figure("reach_max_time", max(reach_times), "s")
    print(f"build: cold NLP {build_s:.2f} s, warm-start solver {problem.warm_build_time_s:.2f} s (once per process)")
    print(f"reaches {index}, reached {reached}; replans {len(replan_times)}")
    print(f"cold first plan: median {statistics.median(first_iterations):.1f} iterations, "
          f"{statistics.median(first_times):.3f} s")
    print(f"warm replans: median {statistics.median(replan_iterations):.1f} iterations (max {max(replan_iterations)}), "
          f"median {statistics.median(replan_times):.3f} s (max {max(replan_times):.3f} s)")
    print(f"full reach: median {statistics.median(reach_times):.3f} s (max {max(reach_times):.3f} s)")
    report.target("replan_median_solve_time", statistics.median(replan_times), "<=", 0.3, "s")
    report.target("replan_median_iterations", statistics.median(replan_iterations), "<=", 25, "iterations")
    report.target("reach_median_time", statistics.median(reach_times), "<=", 3.0, "s")
    report.target("reached", reached, "==", index, "reaches")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
