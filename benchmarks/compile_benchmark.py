"""Benchmark of the compiled NLP evaluation (``solver.compile``) side by side with CasADi's virtual machine.

In one run, on the paper's 32 benchmark tasks (those of plan_benchmark.py), each solved by both paths in turn:
- open-loop plans: median solve time of each path, the same optima (T to 1e-6 relative, iterations within 2);
- the first compile (the library removed from the cache first) and the cached start-up (the whole problem built
  again from the cache: the transcription, the stage templates, the hash, loading the library, IPOPT);
- warm-started MPC replans (one reach per task, the same seed on both paths);
- feedback plans, solved as `fittsctl plan` solves them (from the open-loop optimum);
- the paper's sweep (configs/fitts.yaml, plan and mpc modes) end to end on 2 workers, warm cache.
Per path it reports where IPOPT's time went: in the NLP's functions, or in IPOPT and its linear solver.
Targets (2-core machine): plans >= 2x faster, same optima, first compile <= 120 s, cached start-up <= 2 s;
replans >= 2x; feedback plans >= 3x (the same T to 1e-4, its solver's tolerance); the sweep >= 2x.
Run: `python benchmarks/compile_benchmark.py [--skip-sweep]`. Writes benchmarks/results/compile.json; exit code 0
when every target is met, 1 when one is missed.
"""

from __future__ import annotations

import dataclasses
import shutil
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.config import TaskConfig, load_sweep_config, load_task
from fittsctl.control.mpc import ModelPredictiveController
from fittsctl.models.arm import ArmModel
from fittsctl.ocp.compilation import cache_folder
from fittsctl.ocp.formulations import FORMULATIONS
from fittsctl.ocp.problem import ReachingProblem, plan_parameters, problem_for, solve_first_plan
from fittsctl.runs.sweep import run_sweep
from fittsctl.runs.trials import enumerate_trials

ROOT = Path(__file__).resolve().parents[1]
REACH = ROOT / "configs" / "reach.yaml"
SWEEP = ROOT / "configs" / "fitts.yaml"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)
PATHS = ("never", "always")
"""``solver.compile`` of the virtual machine and of the compiled path."""
HEADER = (f"{'part':<9} {'x':>4} {'y':>5} {'r':>5} {'it vm':>5} {'it c':>5} {'vm s':>7} {'comp s':>7} "
          f"{'speedup':>7} {'T rel diff':>10}")
ROW = ("{part:<9} {target_x:4.2f} {target_y:5.2f} {radius:5.3f} {iterations_vm:5d} {iterations_compiled:5d} "
       "{time_vm_s:7.3f} {time_compiled_s:7.3f} {speedup:7.2f} {duration_difference:10.1e}")


def with_compile(task: TaskConfig, setting: str) -> TaskConfig:
    return task.with_changes(**{"solver.compile": setting})


def benchmark_tasks():
    for x in (0.0, 0.1):
        for y in TARGET_Y:
            for radius in (0.03, 0.04):
                yield x, y, radius


def build(task: TaskConfig, setting: str) -> tuple[ReachingProblem, float]:
    started = time.perf_counter()
    model = ArmModel.build(task.model)
    problem = ReachingProblem(model, task.intervals, with_compile(task, setting).solver,
                              FORMULATIONS[task.formulation].for_task(model, task))
    return problem, time.perf_counter() - started


def first_compile(task: TaskConfig) -> tuple[ReachingProblem, float, float]:
    """The compiled problem of ``task`` built from a cache without its library, then again from the cache:
    the first build's compile time and the second's whole build time (the cached start-up)."""
    problem, _ = build(task, "always")
    (cache_folder() / problem.evaluation.library).unlink()
    first, _ = build(task, "always")
    assert not first.evaluation.cached
    cached, build_s = build(task, "always")
    compiled_part = cached.evaluation.structure_time_s + cached.evaluation.compile_time_s + cached.evaluation.load_time_s
    print(f"{task.formulation}: first compile {first.evaluation.compile_time_s:.1f} s ({first.evaluation.library}); "
          f"cached: build {build_s:.2f} s (of which the templates, hash and load {compiled_part:.2f} s)")
    return cached, first.evaluation.compile_time_s, build_s


def breakdown(label: str, solutions: list) -> tuple[float, float]:
    """Per-iteration milliseconds in the NLP's functions and in IPOPT with its linear solver."""
    iterations = sum(max(solution.iterations, 1) for solution in solutions)
    functions = sum(solution.evaluation_time_s for solution in solutions) / iterations * 1e3
    rest = sum(solution.solve_time_s - solution.evaluation_time_s for solution in solutions) / iterations * 1e3
    print(f"  {label}: per iteration {functions:.2f} ms in the NLP's functions, {rest:.2f} ms in IPOPT and MUMPS")
    return functions, rest


def compare(report: BenchmarkReport, part: str, pairs: list[tuple[tuple, object, object]]) -> float:
    """Rows for (task, virtual-machine solution, compiled solution) pairs; returns the ratio of median solve times."""
    for (x, y, radius), vm, compiled in pairs:
        report.row(part=part, target_x=x, target_y=y, radius=radius, iterations_vm=vm.iterations,
                   iterations_compiled=compiled.iterations, time_vm_s=vm.solve_time_s, time_compiled_s=compiled.solve_time_s,
                   speedup=vm.solve_time_s / compiled.solve_time_s,
                   duration_difference=abs(compiled.duration - vm.duration) / vm.duration, success=vm.success and compiled.success)
    vm_median = statistics.median(vm.solve_time_s for _, vm, _ in pairs)
    compiled_median = statistics.median(compiled.solve_time_s for _, _, compiled in pairs)
    print(f"{part}: median solve {vm_median:.3f} s on the virtual machine, {compiled_median:.3f} s compiled: "
          f"{vm_median / compiled_median:.2f}x")
    for name, index in (("virtual machine", 1), ("compiled", 2)):
        functions, rest = breakdown(name, [pair[index] for pair in pairs])
        report.figure(f"{part}_{name.replace(' ', '_')}_function_ms_per_iteration", functions, "ms")
        report.figure(f"{part}_{name.replace(' ', '_')}_ipopt_ms_per_iteration", rest, "ms")
    report.figure(f"{part}_median_solve_vm", vm_median, "s")
    report.figure(f"{part}_median_solve_compiled", compiled_median, "s")
    return vm_median / compiled_median


def plans(report: BenchmarkReport, base: TaskConfig) -> None:
    compiled, compile_s, startup_s = first_compile(base)
    vm, vm_build_s = build(base, "never")
    report.figure("plan_build_vm", vm_build_s, "s")
    pairs = []
    for x, y, radius in benchmark_tasks():
        parameters = dataclasses.replace(plan_parameters(base), target=np.array([x, y]), radius=radius)
        solved = [problem.solve(parameters, problem.initial_guess(parameters, base.initial_guess)) for problem in (vm, compiled)]
        pairs.append(((x, y, radius), *solved))
    speedup = compare(report, "plan", pairs)
    report.target("plan_speedup", speedup, ">=", 2.0, "x")
    report.target("plan_same_duration", max(abs(c.duration - v.duration) / v.duration for _, v, c in pairs), "<=", 1e-6, "relative")
    report.target("plan_same_iterations", max(abs(c.iterations - v.iterations) for _, v, c in pairs), "<=", 2, "iterations")
    report.target("plan_converged", sum(v.success and c.success for _, v, c in pairs), "==", len(pairs), "tasks")
    report.target("first_compile", compile_s, "<=", 120.0, "s")
    report.target("cached_startup", startup_s, "<=", 2.0, "s")


def replans(report: BenchmarkReport, base: TaskConfig) -> None:
    problems = {setting: problem_for(with_compile(base, setting)) for setting in PATHS}
    pairs, reaches = [], {setting: [] for setting in PATHS}
    for index, (x, y, radius) in enumerate(benchmark_tasks()):
        task = base.with_changes(target=[x, y], radius=radius)
        executions = {}
        for setting in PATHS:
            started = time.perf_counter()
            executions[setting] = ModelPredictiveController(problems[setting], task).execute(
                np.random.default_rng([task.mpc.seed, index]))
            reaches[setting].append(time.perf_counter() - started)
        replan_pairs = zip(executions["never"].plans[1:], executions["always"].plans[1:])
        pairs += [((x, y, radius), vm.solution, compiled.solution) for vm, compiled in replan_pairs]
    speedup = compare(report, "replan", pairs)
    report.figure("reach_median_vm", statistics.median(reaches["never"]), "s")
    report.figure("reach_median_compiled", statistics.median(reaches["always"]), "s")
    print(f"whole reach median {statistics.median(reaches['never']):.3f} s on the virtual machine, "
          f"{statistics.median(reaches['always']):.3f} s compiled")
    report.target("replan_speedup", speedup, ">=", 2.0, "x")


def feedback(report: BenchmarkReport, base: TaskConfig) -> None:
    task = base.with_changes(formulation="feedback")
    _, compile_s, startup_s = first_compile(task)
    report.figure("feedback_first_compile", compile_s, "s")
    report.figure("feedback_cached_startup", startup_s, "s")
    problems = {setting: problem_for(with_compile(task, setting)) for setting in PATHS}
    pairs = []
    for x, y, radius in benchmark_tasks():
        solved = []
        for setting in PATHS:
            variant = with_compile(task, setting).with_changes(target=[x, y], radius=radius)
            solved.append(solve_first_plan(variant, problems[setting], plan_parameters(variant)))
        pairs.append(((x, y, radius), *solved))
    speedup = compare(report, "feedback", pairs)
    report.target("feedback_speedup", speedup, ">=", 3.0, "x")
    # the feedback plan converges only to IPOPT's tolerance (its dual infeasibility stalls near tol, docs/MODEL.md), so
    # rounding differences between the paths move its optimum within that tolerance and change the iterations
    report.target("feedback_same_duration", max(abs(c.duration - v.duration) / v.duration for _, v, c in pairs), "<=", 1e-4, "relative")
    report.figure("feedback_max_iteration_difference", max(abs(c.iterations - v.iterations) for _, v, c in pairs), "iterations")


def sweep(report: BenchmarkReport, out_root: Path) -> None:
    walls = {}
    for setting in PATHS:
        configuration = load_sweep_config(SWEEP, overrides=[f"base.solver.compile={setting}"])
        out = out_root / setting
        shutil.rmtree(out, ignore_errors=True)
        run = run_sweep(configuration, enumerate_trials(configuration, SWEEP), out, 2)
        walls[setting] = run.wall_time_s
        print(f"sweep (plan and mpc, 2 workers), compile {setting}: {run.wall_time_s:.1f} s, {run.failed} failed")
    report.figure("sweep_wall_vm", walls["never"], "s")
    report.figure("sweep_wall_compiled", walls["always"], "s")
    report.target("sweep_speedup", walls["never"] / walls["always"], ">=", 2.0, "x")


def main() -> int:
    base = load_task(REACH)
    report = BenchmarkReport("compile", HEADER, ROW)
    print(f"cache folder {cache_folder()}")
    plans(report, base)
    replans(report, base)
    feedback(report, base)
    if "--skip-sweep" not in sys.argv[1:]:
        sweep(report, ROOT / "runs" / "benchmark-compile")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
