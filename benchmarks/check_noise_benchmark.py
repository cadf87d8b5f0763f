"""Benchmark of `fittsctl check-noise` on the paper's example task (configs/reach.yaml).

Target (2-core machine): 2000 Monte Carlo executions <= 10 s. The plan is solved first (not timed);
the Monte Carlo run, the statistics and the atomic store into result.h5 are timed.
Run: `python benchmarks/check_noise_benchmark.py [SAMPLES ...]` (default 1000 2000 5000).
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from fittsctl.config import load_task
from fittsctl.noise_check import check_noise, store_noise_check
from fittsctl.plan import run_plan

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"


def main() -> int:
    sizes = [int(value) for value in sys.argv[1:]] or [1000, 2000, 5000]
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "reach"
        run_plan(load_task(REACH), run)
        for samples in sizes:
            started = time.perf_counter()
            check = check_noise(run, samples=samples, seed=0)
            store_noise_check(run, check)
            elapsed = time.perf_counter() - started
            error = check.relative_error
            print(f"{samples:6d} samples: {elapsed:6.2f} s; end-point std error x {error[0]:+.2%}, y {error[1]:+.2%}; "
                  f"inside the circle {check.inside_target_fraction:.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
