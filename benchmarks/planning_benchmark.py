"""Benchmark of multi-start planning: the paper's 128 plan tasks with 20 random starts each
(configs/fitts-planning.yaml, 2560 solves) as a sweep on N workers, beside the same tasks from the default guess.

Target (2-core machine, 2 workers): the 2560-solve sweep <= 900 s wall, every task with a converged start.
Reported: per first guess (the default guess, in this process on one NLP; the random starts, from every
trial's /starts) the solves, how many converged, and the median and 90th percentile of IPOPT iterations and
solve time. Run: `python benchmarks/planning_benchmark.py [OUT_DIR] [WORKERS]` (default
runs/benchmark-planning, 2). Writes benchmarks/results/planning.json; exit code 0 when every target is
met, 1 when one is missed.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.config import load_sweep_config
from fittsctl.ocp.plan import solve_plan
from fittsctl.runs.storage import read_run
from fittsctl.runs.sweep import run_sweep, trial_folder
from fittsctl.runs.trials import enumerate_trials

SWEEP = Path(__file__).resolve().parents[1] / "configs" / "fitts-planning.yaml"
WALL_LIMIT_S = 900.0
HEADER = (f"{'first guess':<14} {'solves':>6} {'converged':>9} {'median it':>9} {'p90 it':>6} "
          f"{'median solve s':>14} {'p90 solve s':>11} {'wall s':>7}")
ROW = ("{guess:<14} {solves:6d} {converged:9d} {median_iterations:9g} {p90_iterations:6g} "
       "{median_solve_time_s:14.3f} {p90_solve_time_s:11.3f} {wall_time_s:7.1f}")


def _row(report: BenchmarkReport, guess: str, iterations, solve_times, success, wall_time_s: float) -> None:
    iterations, solve_times = np.asarray(iterations), np.asarray(solve_times)
    report.row(guess=guess, solves=len(iterations), converged=int(np.sum(success)),
               median_iterations=float(np.median(iterations)), p90_iterations=float(np.percentile(iterations, 90)),
               median_solve_time_s=float(np.median(solve_times)), p90_solve_time_s=float(np.percentile(solve_times, 90)),
               wall_time_s=wall_time_s)


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/benchmark-planning")
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    report = BenchmarkReport("planning", HEADER, ROW)
    report.figure("workers", workers, "workers")
    sweep = load_sweep_config(SWEEP)
    trials = enumerate_trials(sweep, SWEEP)

    defaults = [solve_plan(trial.task.with_changes(planning={"starts": 1})) for trial in trials]
    _row(report, "default guess", [plan.iterations for plan in defaults], [plan.solve_time_s for plan in defaults],
         [plan.success for plan in defaults], sum(plan.wall_time_s for plan in defaults))

    shutil.rmtree(out, ignore_errors=True)
    run = run_sweep(sweep, trials, out, workers)
    starts = [read_run(trial_folder(out, trial)).starts for trial in trials]
    _row(report, "random starts", np.concatenate([s.iterations for s in starts]), np.concatenate([s.solve_time_s for s in starts]),
         np.concatenate([s.success for s in starts]), run.wall_time_s)

    optima = [int(s.optimum.max()) + 1 for s in starts]
    at_best = [float(np.mean(s.optimum == 0)) for s in starts]
    same_as_default = [bool(abs(s.objective[s.selected] - plan.objective) <= 1e-3 * plan.objective)
                       for s, plan in zip(starts, defaults) if s.selected >= 0 and plan.success]
    report.figure("median_optima_per_task", float(np.median(optima)), "optima")
    report.figure("max_optima_per_task", max(optima), "optima")
    report.figure("mean_fraction_of_starts_at_best_optimum", float(np.mean(at_best)), "1")
    report.figure("tasks_whose_best_start_matches_the_default_guess", sum(same_as_default), "tasks")
    print(f"distinct optima per task: median {np.median(optima):g}, max {max(optima)}; "
          f"mean fraction of starts at the best optimum {np.mean(at_best):.3f}; best start = default-guess optimum "
          f"(cost within 0.1 %) in {sum(same_as_default)} of {len(same_as_default)} tasks")
    report.target("sweep_wall_time", run.wall_time_s, "<=", WALL_LIMIT_S, "s")
    report.target("tasks_with_a_converged_start", sum(s.selected >= 0 for s in starts), "==", len(trials), "tasks")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
