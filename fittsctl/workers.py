"""Worker processes for a sweep: spawned (CasADi/IPOPT are not thread-safe), single-threaded BLAS,
and gone as soon as their parent is.

A worker ignores Ctrl-C (the parent handles it) and ends when its parent dies: by the kernel's
parent-death signal on Linux, and by a watchdog thread everywhere. The parent can stop the pool at
once (:meth:`WorkerPool.terminate`), which is what it does on Ctrl-C or when a trial reports a fatal
error such as a full disk.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from multiprocessing import get_context
from typing import Any

SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
PARENT_POLL_S = 1.0
_PR_SET_PDEATHSIG = 1


def _end_with_parent(parent_pid: int) -> None:
    """Worker initializer: ignore Ctrl-C, die with the parent process, and leave the science modules' notices
    (a compile, no C compiler) to the parent, which compiled before starting the workers and said so once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("fittsctl").setLevel(logging.ERROR)
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass  # not Linux: the watchdog below still ends the worker
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent watchdog", daemon=True).start()


@contextmanager
def _single_threaded_environment() -> Iterator[None]:
    """Single-threaded BLAS for the processes spawned inside (they inherit the environment)."""
    saved = {key: os.environ.get(key) for key in SINGLE_THREADED}
    os.environ.update(SINGLE_THREADED)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


class WorkerPool:
    """``workers`` spawned processes that run ``function(*arguments)`` calls."""

    def __init__(self, workers: int):
        self._pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=get_context("spawn"),
            initializer=_end_with_parent, initargs=(os.getpid(),),
        )

    def run(self, function: Callable[..., Any], calls: Iterable[tuple], on_result: Callable[[Any], bool]) -> None:
        """Run every call; ``on_result(result)`` sees each result as it comes and returns False to stop
        the rest at once. Ctrl-C (KeyboardInterrupt) stops them at once too, then propagates."""
        with _single_threaded_environment():  # the workers are spawned by the first submits
            futures = [self._pool.submit(function, *arguments) for arguments in calls]
        try:
            for future in as_completed(futures):
                if not on_result(future.result()):
                    self.terminate()
                    return
            self._pool.shutdown()
        except BaseException:
            self.terminate()
            raise

    def terminate(self) -> None:
        """Kill the workers (their unfinished trials stay incomplete, to be run again) and drop the queue."""
        processes = list(getattr(self._pool, "_processes", {}).values())  # no public API before Python 3.14
        for process in processes:
            process.terminate()
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.join(timeout=2.0)
