"""Benchmark of `fittsctl check-noise` on the paper's example task (configs/reach.yaml).

Target (2-core machine): 2000 Monte Carlo executions <= 10 s. The plan is solved first (not timed);
the Monte Carlo run, the statistics and the atomic store into result.h5 are timed. Columns: the
end-point std's relative error (empirical / predicted - 1) per axis and the end points inside the circle.
Run: `python benchmarks/check_noise_benchmark.py [SAMPLES ...]` (default 1000 2000 5000; the target's
2000 is always run). Writes benchmarks/results/check_noise.json; exit code 0 when the target is met, 1 when not.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from benchmark_report import BenchmarkReport  # beside this script

from fittsctl.analysis.noise_check import check_noise, store_noise_check
from fittsctl.config import load_task
from fittsctl.runs.stages import run_plan

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
TARGET_SAMPLES = 2000
HEADER = f"{'samples':>7} {'time s':>6} {'std error x':>11} {'std error y':>11} {'in circle':>9}"
ROW = "{samples:7d} {time_s:6.2f} {std_error_x:+11.2%} {std_error_y:+11.2%} {inside_target_fraction:9.1%}"


def main() -> int:
    sizes = sorted({TARGET_SAMPLES, *(int(value) for value in sys.argv[1:] or (1000, 5000))})
    report = BenchmarkReport("check_noise", HEADER, ROW)
    times = {}
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "reach"
        run_plan(load_task(REACH), run)
        for samples in sizes:
            started = time.perf_counter()
            check = check_noise(run, samples=samples, seed=0)
            store_noise_check(run, check)
            times[samples] = time.perf_counter() - started
            error_x, error_y = check.relative_error
            report.row(samples=samples, time_s=times[samples], std_error_x=float(error_x), std_error_y=float(error_y),
                       inside_target_fraction=check.inside_target_fraction)
    report.target(f"time_{TARGET_SAMPLES}_samples", times[TARGET_SAMPLES], "<=", 10.0, "s")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
