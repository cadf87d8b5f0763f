"""Worker processes for a sweep: spawned (CasADi/IPOPT are not thread-safe), single-threaded BLAS,
and gone as soon as their parent is; and SIGTERM, which fittsctl's processes handle as they handle Ctrl-C.

A worker ignores Ctrl-C and SIGTERM (the parent handles them: a terminal sends Ctrl-C, and SLURM sends SIGTERM
at a time limit or on preemption, to every process of the job, workers included) and ends when its parent
dies: by the kernel's parent-death signal on Linux, and by a watchdog thread everywhere. The parent can stop
the pool at once (:meth:`WorkerPool.terminate`, by SIGKILL), which is what it does on Ctrl-C, on SIGTERM or
when a trial reports a fatal error such as a full disk; it then releases the trial claims of the workers it
stopped (:func:`fittsctl.runs.claims.release_claims_of`, with :attr:`WorkerPool.pids`).

:func:`stop_on_sigterm` (installed by the command line) makes SIGTERM raise :class:`Terminated`, a
``KeyboardInterrupt``, so that everything that cleans up after Ctrl-C cleans up after SIGTERM too.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys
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


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises KeyboardInterrupt (see :func:`stop_on_sigterm`): a terminated run
    stops as an interrupted one does (workers stopped, claims released, the index written) and exits with
    :attr:`exit_code`."""

    exit_code = 128 + signal.SIGTERM
    """143, the shell's code for a process ended by SIGTERM (what SLURM and ``kill`` expect)."""


_sigterm_received = threading.Event()


def _raise_terminated(signum, frame) -> None:
    """SIGTERM's handler. During a solve CasADi runs Python's signal handlers inside IPOPT and swallows what they
    raise (the solve would end as a failure, recorded as a result): the solve's own Ctrl-C handler
    (``fittsctl.ocp.problem._interruptible``) notes the interrupt and raises it after the solve, so it gets SIGTERM too."""
    _sigterm_received.set()
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler) and handler is not signal.default_int_handler:
        handler(signal.SIGINT, frame)
    raise Terminated


REDELIVER_S = 0.01
"""How soon an interrupt that could not propagate is sent again (see :func:`_redeliver_interrupts`)."""


def _redeliver_interrupts(unraisable) -> None:
    """``sys.unraisablehook``: an interrupt raised where Python cannot propagate it (the signal handler ran inside a
    weakref callback or a finalizer) is not printed as a traceback but sent again, to land in ordinary code."""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        signum = signal.SIGTERM if _sigterm_received.is_set() else signal.SIGINT
        again = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum))
        again.daemon = True
        again.start()
        return
    sys.__unraisablehook__(unraisable)


def stop_on_sigterm() -> None:
    """Make SIGTERM raise :class:`Terminated` in this process's main thread, as Ctrl-C raises KeyboardInterrupt,
    and either of them, raised where it cannot propagate, be sent again rather than lost."""
    signal.signal(signal.SIGTERM, _raise_terminated)
    sys.unraisablehook = _redeliver_interrupts


def sigterm_received() -> bool:
    """Whether SIGTERM came (after :func:`stop_on_sigterm`), also when what it raised was swallowed: inside CasADi
    where no solve's Ctrl-C handler is in place (a process started with Ctrl-C ignored, as ``cmd &`` in a script)."""
    return _sigterm_received.is_set()


def raise_if_terminated() -> None:
    """Raise :class:`Terminated` if SIGTERM came (:func:`sigterm_received`): the run ends, whatever swallowed it."""
    if _sigterm_received.is_set():
        raise Terminated


def was_terminated(error: BaseException | None) -> bool:
    """Whether ``error`` (a KeyboardInterrupt) ends the run because of SIGTERM: a :class:`Terminated`, or the
    interrupt raised after a solve that SIGTERM stopped."""
    return isinstance(error, Terminated) or isinstance(error, KeyboardInterrupt) and sigterm_received()


def _end_with_parent(parent_pid: int) -> None:
    """Worker initializer: ignore Ctrl-C and SIGTERM (the parent stops its workers), die with the parent process,
    and leave the science modules' notices (a compile, no C compiler) to the parent, which compiled before
    starting the workers and said so once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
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
        self._pids: set[int] = set()

    @property
    def pids(self) -> set[int]:
        """The processes this pool started (they have ended once :meth:`run` has returned or raised)."""
        return self._pids | set(self._processes())

    def _processes(self) -> dict:
        return dict(getattr(self._pool, "_processes", None) or {})  # no public API before Python 3.14

    def run(self, function: Callable[..., Any], calls: Iterable[tuple], on_result: Callable[[Any], bool]) -> None:
        """Run every call; ``on_result(result)`` sees each result as it comes and returns False to stop
        the rest at once. Ctrl-C and SIGTERM (KeyboardInterrupt) stop them at once too, then propagate."""
        try:
            with _single_threaded_environment():  # the workers are spawned by the first submits
                futures = [self._pool.submit(function, *arguments) for arguments in calls]
            self._pids |= set(self._processes())
            for future in as_completed(futures):
                if not on_result(future.result()):
                    self.terminate()
                    return
            self._pids |= set(self._processes())
            self._pool.shutdown()
        except BaseException:
            self.terminate()
            raise

    def terminate(self) -> None:
        """Kill the workers (SIGKILL: they ignore SIGTERM; their unfinished trials stay incomplete, to be run
        again), drop the queue and shut the pool down, its queues closed (no leaked semaphores at exit)."""
        processes = self._processes()
        self._pids |= set(processes)
        for process in processes.values():
            process.kill()
        for process in processes.values():
            process.join(timeout=5.0)
        self._pool.shutdown(wait=True, cancel_futures=True)
