"""Benchmark of MPC with sensory noise, delay and the extended Kalman filter against today's true-state MPC.

Tasks: those of mpc_benchmark.py (start hand (0, 0.30) m; targets (0, y) and (0.1, y) for y in 0.35 .. 0.60;
radius 0.03 and 0.04), one NLP per process. Each task runs two noisy reaches on the same NLP, each with its own
controller (so each solves its own, identical, first plan): the true-state MPC and ``mpc.estimator: ekf`` with
the default ``sensing`` and ``sensing.delay_s`` 0.05 s, both with the motor noise ``default_rng([seed, index])``
and repeat index = task index. A reach time is the whole reach's wall time, the controller's construction and
the first plan included (an untimed reach of each kind first builds the warm-start solver); the time
outside IPOPT (the reach minus its IPOPT solves) is the simulation's, plus the filter's with ekf.
Targets (2-core machine): every ekf reach reached; the median ekf reach time <= 1.5 x the median true-state
reach time (the ratio of the medians; the median of the per-task ratios is reported beside it).
Run: `python benchmarks/sensing_benchmark.py [--set KEY=VALUE ...]` (task overrides, applied to both reaches
after the delay). Writes benchmarks/results/sensing.json; exit code 0 when every target is met, 1 when one is missed.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.config import TaskConfig, load_task
from fittsctl.control.execution import Execution
from fittsctl.control.mpc import ModelPredictiveController
from fittsctl.ocp.problem import ReachingProblem, problem_for

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
TARGET_Y = (0.35, 0.36, 0.38, 0.40, 0.45, 0.50, 0.55, 0.60)
DELAY_S = 0.05
RATIO_LIMIT = 1.5
HEADER = (f"{'x':>5} {'y':>5} {'radius':>6} {'reached':>7} {'inside':>6} {'error mm':>8} {'NEES':>6} "
          f"{'plans':>9} {'true s':>6} {'ekf s':>6} {'ratio':>5}")
ROW = ("{target_x:5.2f} {target_y:5.2f} {radius:6.3f} {reached!s:>7} {true_end_inside!s:>6} {end_error_mm:8.2f} "
       "{end_nees:6.2f} {plans_pair:>9} {true_reach_time_s:6.3f} {ekf_reach_time_s:6.3f} {reach_time_ratio:5.2f}")


def solve_times(execution: Execution) -> tuple[float, float]:
    """IPOPT wall time of the first plan (every start's) and of the replans, s."""
    first = execution.starts.solutions if execution.starts is not None else [execution.plans[0].solution]
    return sum(solution.solve_time_s for solution in first), sum(record.solution.solve_time_s for record in execution.plans[1:])


def timed_reach(problem: ReachingProblem, task: TaskConfig, index: int) -> tuple[Execution, float]:
    """One noisy reach of ``task`` by a new controller on ``problem`` and its wall time (the controller's
    construction, the filter's included), s."""
    started = time.perf_counter()
    controller = ModelPredictiveController(problem, task)
    execution = controller.execute(np.random.default_rng([task.mpc.seed, index]), repeat=index)
    return execution, time.perf_counter() - started


def main() -> int:
    overrides = [argument for argument in sys.argv[1:] if argument != "--set"]
    base = load_task(REACH, overrides=[f"sensing.delay_s={DELAY_S}", *overrides])
    true_base = base.with_changes(**{"mpc.estimator": "true-state"})
    ekf_base = base.with_changes(**{"mpc.estimator": "ekf"})
    report = BenchmarkReport("sensing", HEADER, ROW)
    started = time.perf_counter()
    problem = problem_for(true_base)
    build_s = time.perf_counter() - started
    for warm_up in (true_base, ekf_base):  # untimed: builds the warm-start solver, which would count in one reach only
        timed_reach(problem, warm_up, 0)
    times = {"true": [], "ekf": []}
    first_times = {"true": [], "ekf": []}
    outside = {"true": [], "ekf": []}
    intervals = {"true": [], "ekf": []}
    ratios, reached, true_inside, true_reached, errors, nees, index = [], 0, 0, 0, [], [], 0
    for x in (0.0, 0.1):
        for y in TARGET_Y:
            for radius in (0.03, 0.04):
                change = {"target": (x, y), "radius": radius}
                reaches = {
                    "true": timed_reach(problem, true_base.model_copy(update=change), index),
                    "ekf": timed_reach(problem, ekf_base.model_copy(update=change), index),
                }
                for name, (execution, reach_s) in reaches.items():
                    first_s, replans_s = solve_times(execution)
                    times[name].append(reach_s)
                    first_times[name].append(first_s)
                    outside[name].append(reach_s - first_s - replans_s)
                    intervals[name].append(len(execution.time) - 1)
                true_execution, ekf_execution = reaches["true"][0], reaches["ekf"][0]
                end_nees = ekf_execution.estimation.end_nees(ekf_execution.state)
                ratios.append(times["ekf"][-1] / times["true"][-1])
                reached += ekf_execution.reached
                true_inside += ekf_execution.true_end_inside
                true_reached += true_execution.reached
                errors.append(ekf_execution.end_error_m)
                nees.append(end_nees)
                index += 1
                report.row(
                    target_x=x, target_y=y, radius=radius, reached=ekf_execution.reached, status=ekf_execution.status,
                    true_end_inside=ekf_execution.true_end_inside, end_error_mm=1e3 * ekf_execution.end_error_m,
                    end_nees=end_nees, plans_pair=f"{len(true_execution.plans)}/{len(ekf_execution.plans)}",
                    true_reached=true_execution.reached, true_plans=len(true_execution.plans), ekf_plans=len(ekf_execution.plans),
                    true_first_solve_time_s=first_times["true"][-1], ekf_first_solve_time_s=first_times["ekf"][-1],
                    true_outside_ipopt_s=outside["true"][-1], ekf_outside_ipopt_s=outside["ekf"][-1],
                    true_intervals=intervals["true"][-1], ekf_intervals=intervals["ekf"][-1],
                    true_reach_time_s=times["true"][-1], ekf_reach_time_s=times["ekf"][-1], reach_time_ratio=ratios[-1],
                )
    median = {name: statistics.median(values) for name, values in times.items()}
    per_interval = {name: 1e3 * sum(outside[name]) / sum(intervals[name]) for name in times}
    filter_s = sum(outside["ekf"]) - sum(outside["true"])
    report.figure("reaches", index, "tasks")
    report.figure("cold_build_time", build_s, "s")
    report.figure("true_state_reached", true_reached, "tasks")
    report.figure("true_end_inside", true_inside, "tasks")
    report.figure("end_error_median", statistics.median(errors), "m")
    report.figure("end_nees_median", statistics.median(nees), "")
    report.figure("true_state_reach_median_time", median["true"], "s")
    report.figure("ekf_reach_median_time", median["ekf"], "s")
    report.figure("reach_time_ratio_median", statistics.median(ratios), "")
    report.figure("reach_time_ratio_max", max(ratios), "")
    for name in times:
        report.figure(f"{name}_first_plan_median_solve_time", statistics.median(first_times[name]), "s")
        report.figure(f"{name}_outside_ipopt_total_time", sum(outside[name]), "s")
        report.figure(f"{name}_outside_ipopt_per_interval", per_interval[name], "ms")
    report.figure("filter_total_time", filter_s, "s")
    print(f"build: cold NLP {build_s:.2f} s, warm-start solver {problem.warm_build_time_s:.2f} s (once per process)")
    print(f"tasks {index}: ekf reached {reached}, truly inside {true_inside}; true-state reached {true_reached}; "
          f"ekf end error median {1e3 * statistics.median(errors):.2f} mm, end NEES median {statistics.median(nees):.2f}")
    print(f"whole reach: true-state median {median['true']:.3f} s, ekf median {median['ekf']:.3f} s "
          f"(ratio of medians {median['ekf'] / median['true']:.2f}); per-task ratio median {statistics.median(ratios):.2f}, "
          f"max {max(ratios):.2f}")
    print(f"first plan: median solve true-state {statistics.median(first_times['true']):.3f} s, "
          f"ekf {statistics.median(first_times['ekf']):.3f} s")
    print(f"outside IPOPT: true-state {sum(outside['true']):.2f} s over {sum(intervals['true'])} intervals "
          f"({per_interval['true']:.2f} ms each), ekf {sum(outside['ekf']):.2f} s over {sum(intervals['ekf'])} intervals "
          f"({per_interval['ekf']:.2f} ms each); the filter's share {filter_s:.2f} s of {sum(times['ekf']):.2f} s of ekf reaches")
    report.target("ekf_reached", reached, "==", index, "tasks")
    report.target("reach_median_time_ratio", median["ekf"] / median["true"], "<=", RATIO_LIMIT, "")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
