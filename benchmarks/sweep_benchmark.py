"""Benchmark of the paper's sweep (configs/fitts.yaml) on N workers: plan mode, then mpc mode.

Targets (2-core machine, 2 workers): 128 plan trials <= 3 minutes wall; 384 MPC executions (128 tasks
x 3 repeats) <= 20 minutes; every trial converged / reached. Prints per-trial medians from index.csv.
Run: `python benchmarks/sweep_benchmark.py [OUT_DIR] [WORKERS]` (default runs/benchmark-sweep, 2).
"""

from __future__ import annotations

import csv
import os
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

from fittsctl.config import load_sweep
from fittsctl.sweep import enumerate_trials, run_sweep

SWEEP = Path(__file__).resolve().parents[1] / "configs" / "fitts.yaml"


def main() -> int:
    out_root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/benchmark-sweep")
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; {workers} workers")
    all_ok = True
    for mode in ("plan", "mpc"):
        sweep = load_sweep(SWEEP, overrides=[f"modes=[{mode}]"])
        trials = enumerate_trials(sweep, SWEEP)
        out = out_root / mode
        shutil.rmtree(out, ignore_errors=True)
        started = time.perf_counter()
        run = run_sweep(sweep, trials, out, workers)
        wall = time.perf_counter() - started
        with open(out / "index.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
        ok = sum(row["success"] == "True" for row in rows)
        executions = len(rows) * (sweep.mpc.repeats if mode == "mpc" else 1)
        print(
            f"{mode}: {len(rows)} trials ({executions} executions) in {wall:.1f} s wall; "
            f"{ok}/{len(rows)} {'reached in every repeat' if mode == 'mpc' else 'converged'}; failed {run.failed}"
        )
        print(
            f"  per trial: median wall {statistics.median(float(r['wall_time_s']) for r in rows):.3f} s, "
            f"median IPOPT iterations {statistics.median(int(r['iterations']) for r in rows)}, "
            f"median solve time {statistics.median(float(r['solve_time_s']) for r in rows):.3f} s, "
            f"median movement duration {statistics.median(float(r['duration_s']) for r in rows):.3f} s"
        )
        all_ok &= ok == len(rows)
    return 0 if all_ok else 3


if __name__ == "__main__":
    raise SystemExit(main())
