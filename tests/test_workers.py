"""Worker processes: they ignore Ctrl-C and SIGTERM, and the parent stops them at once (fittsctl/runs/workers.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fittsctl.runs.workers import WorkerPool
from tests.conftest import start_slow_plan


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_workers_ignore_ctrl_c_and_sigterm_which_their_parent_handles():
    handlers: list = []
    pool = WorkerPool(2)
    pool.run(signal.getsignal, [(signal.SIGINT,), (signal.SIGTERM,)], lambda handler: handlers.append(handler) or True)
    assert handlers == [signal.SIG_IGN, signal.SIG_IGN]
    assert len(pool.pids) == 2 and all(_gone(pid) for pid in pool.pids)


def test_stopping_the_pool_kills_workers_that_ignore_sigterm_at_once():
    pool = WorkerPool(2)
    started = time.monotonic()
    pool.run(time.sleep, [(0.0,), (60.0,), (60.0,)], lambda result: False)  # the first result stops the rest
    assert time.monotonic() - started < 20  # not the 60 s of the sleeps
    assert len(pool.pids) == 2 and all(_gone(pid) for pid in pool.pids)


def test_a_sigterm_handled_inside_a_finalizer_is_sent_again_not_printed():
    """Python cannot propagate what a signal handler raises inside a finalizer or weakref callback (it prints
    "Exception ignored in ..."): the interrupt is sent again and ends the process where it can."""
    script = """
import os, signal, sys, time
from fittsctl.runs.workers import Terminated, stop_on_sigterm

stop_on_sigterm()

class Finalized:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(100000):  # the handler runs in this loop, inside the finalizer
            pass

try:
    Finalized()
    time.sleep(10)
except Terminated:
    sys.exit(Terminated.exit_code)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 143 and "Exception ignored" not in done.stderr and "Traceback" not in done.stderr, done.stderr


@pytest.mark.slow
def test_sigterm_during_a_solve_ends_a_plan_as_ctrl_c_does(tmp_path: Path):
    """Every command handles SIGTERM: the solve is cut short, not written as a failure, exit 143 with one line."""
    out = tmp_path / "slow"
    process = start_slow_plan(out, "--set", "solver.compile=never")
    process.send_signal(signal.SIGTERM)
    terminated = time.monotonic()
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert time.monotonic() - terminated < 10
    assert [line for line in stderr.splitlines() if line.startswith("fittsctl:")] == [
        "fittsctl: error: terminated (SIGTERM): what was complete is kept"]
    assert "Traceback" not in stderr and not out.exists()  # the run had written nothing: no trace of it
