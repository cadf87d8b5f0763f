"""Benchmark of the paper's sweep (configs/fitts.yaml) on N workers: plan mode, then mpc mode.

Targets (2-core machine, 2 workers): 128 plan trials <= 180 s wall; 384 MPC executions (128 tasks
x 3 repeats) <= 1200 s wall; every trial converged / reached (ok). The last four columns are per-trial
medians from index.csv (an MPC trial's iterations and solve time are summed over its repeats' plans).
Run: `python benchmarks/sweep_benchmark.py [OUT_DIR] [WORKERS]` (default runs/benchmark-sweep, 2).
Writes benchmarks/results/sweep.json; exit code 0 when every target is met, 1 when one is missed.
"""

from __future__ import annotations

import csv
import shutil
import statistics
import sys
from pathlib import Path

from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.config import load_sweep_config
from fittsctl.runs.sweep import run_sweep
from fittsctl.runs.trials import enumerate_trials

SWEEP = Path(__file__).resolve().parents[1] / "configs" / "fitts.yaml"
WALL_LIMIT_S = {"plan": 180.0, "mpc": 1200.0}
HEADER = (f"{'mode':<4} {'trials':>6} {'execs':>5} {'wall s':>7} {'ok':>4} {'failed':>6} "
          f"{'trial wall s':>12} {'trial iter':>10} {'trial solve s':>13} {'MD s':>6}")
ROW = ("{mode:<4} {trials:6d} {executions:5d} {wall_time_s:7.1f} {succeeded:4d} {failed:6d} "
       "{median_trial_wall_s:12.3f} {median_iterations:10g} {median_solve_time_s:13.3f} {median_duration_s:6.3f}")


def main() -> int:
    out_root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/benchmark-sweep")
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    report = BenchmarkReport("sweep", HEADER, ROW)
    report.figure("workers", workers, "workers")
    print(f"{workers} workers; ok: converged (plan), reached in every repeat (mpc)")
    for mode in ("plan", "mpc"):
        sweep = load_sweep_config(SWEEP, overrides=[f"modes=[{mode}]"])
        trials = enumerate_trials(sweep, SWEEP)
        out = out_root / mode
        shutil.rmtree(out, ignore_errors=True)
        run = run_sweep(sweep, trials, out, workers)
        with open(out / "index.csv", newline="") as handle:
            rows = [row for row in csv.DictReader(handle) if row["state"] == "complete"]
        succeeded = sum(row["success"] == "True" for row in rows)
        executions = len(trials) * (sweep.mpc.repeats if mode == "mpc" else 1)
        report.row(
            mode=mode, trials=len(trials), executions=executions, wall_time_s=run.wall_time_s, succeeded=succeeded,
            failed=run.failed, median_trial_wall_s=statistics.median(float(row["wall_time_s"]) for row in rows),
            median_iterations=statistics.median(int(row["iterations"]) for row in rows),
            median_solve_time_s=statistics.median(float(row["solve_time_s"]) for row in rows),
            median_duration_s=statistics.median(float(row["duration_s"]) for row in rows),
        )
    for row in report.rows:
        report.target(f"{row['mode']}_wall_time", row["wall_time_s"], "<=", WALL_LIMIT_S[row["mode"]], "s")
        report.target(f"{row['mode']}_succeeded", row["succeeded"], "==", row["trials"], "trials")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
