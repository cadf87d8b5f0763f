"""Benchmark of every built-in model on the paper's 32 plan tasks: convergence, iterations and solve time.

Tasks: those of plan_benchmark.py (start hand (0, 0.30) m; targets (0, y) and (0.1, y), y in 0.35 .. 0.60; radius
0.03 and 0.04), planned with each model's example reach (configs/reach.yaml, reach-activation.yaml, reach-arm3.yaml;
arm2d: examples/models/reach-biomod.yaml, the model folder imported from examples/models/arm2d.bioMod), side by
side in one run, each NLP built once and re-solved per task, from the first guess `fittsctl plan` uses (open loop: the
task's initial_guess; any other formulation: the open-loop optimum, whose solve is not counted in the time). All on CasADi's virtual
machine (`solver.compile=never`), so that no model's time holds a compile and the ratio compares like with like.
Targets: every task converges; each model's median solve at most 10 times arm26's (arm2d: 3 times).
Run: `python benchmarks/models_benchmark.py [--models=arm26,arm3] [KEY=VALUE ...]` (the models, arm26 always among
them; task overrides for every model, e.g. `formulation=feedback`). Writes benchmarks/results/models.json; exit code 0 when every target is met, 1 otherwise.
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

REPO = Path(__file__).resolve().parents[1]
MODELS = {"arm26": REPO / "configs" / "reach.yaml", "arm26-activation": REPO / "configs" / "reach-activation.yaml",
          "arm3": REPO / "configs" / "reach-arm3.yaml", "arm2d": REPO / "examples" / "models" / "reach-biomod.yaml"}
RATIO_LIMITS = {"arm2d": 3.0}
"""A model's median solve at most this many times arm26's (10 for the built-in models; the imported arm2d is
close to arm26, so at most 3)."""
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)
HEADER = f"{'model':<17} {'target x':>8} {'target y':>8} {'radius':>6} {'status':<26} {'iter':>5} {'solve s':>8} {'T s':>7}"
ROW = ("{model:<17} {target_x:8.2f} {target_y:8.2f} {radius:6.3f} {status:<26} {iterations:5d} {solve_time_s:8.3f} "
       "{duration_s:7.4f}")


def main() -> int:
    chosen = next((argument.removeprefix("--models=").split(",") for argument in sys.argv[1:] if argument.startswith("--models=")),
                  list(MODELS))
    overrides = [argument for argument in sys.argv[1:] if not argument.startswith("--models=")]
    kinds = ["arm26", *(kind for kind in chosen if kind != "arm26")]
    report = BenchmarkReport("models" if not overrides else "models-" + "-".join(overrides).replace("=", "_"), HEADER, ROW)
    medians: dict[str, float] = {}
    for kind in kinds:
        task = load_task(MODELS[kind], overrides=["solver.compile=never", *overrides])
        started = time.perf_counter()
        problem = problem_for(task)
        build_s = time.perf_counter() - started
        base = plan_parameters(task)
        iterations, times, converged = [], [], 0
        for x in (0.0, 0.1):
            for y in TARGET_Y:
                for radius in (0.03, 0.04):
                    target = np.array([x, y])
                    parameters = dataclasses.replace(base, target=target, radius=radius)
                    plan = solve_first_plan(task, problem, parameters)
                    iterations.append(plan.iterations)
                    times.append(plan.solve_time_s)
                    converged += plan.success
                    report.row(model=kind, target_x=x, target_y=y, radius=radius, status=plan.return_status,
                               success=plan.success, iterations=plan.iterations, solve_time_s=plan.solve_time_s,
                               duration_s=plan.duration)
        medians[kind] = statistics.median(times)
        print(f"{kind}: NLP {problem.n_variables} variables, {problem.n_constraints} constraints, build {build_s:.2f} s; "
              f"converged {converged}/{len(times)}; iterations median {statistics.median(iterations):.1f}, max {max(iterations)}; "
              f"solve median {medians[kind]:.3f} s, max {max(times):.3f} s")
        report.figure(f"{kind}_median_iterations", statistics.median(iterations), "iterations")
        report.figure(f"{kind}_median_solve_time", medians[kind], "s")
        report.figure(f"{kind}_build_time", build_s, "s")
        report.target(f"{kind}_converged", converged, "==", len(times), "tasks")
    for kind in kinds:
        if kind != "arm26":
            report.target(f"{kind}_solve_time_ratio", medians[kind] / medians["arm26"], "<=", RATIO_LIMITS.get(kind, 10.0), "x arm26")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
