"""How a sweep shows its progress on stderr: a live bar on a terminal, plain lines in a log file.

Under SLURM (stderr a file) a bar would only ever draw its last state, so :class:`ProgressLines`
writes a line when each worker has finished its first trial (it has built its NLP), then every
``every_s`` seconds or every ``every_fraction`` of the shard's trials, whichever comes first, and
at the end: trials done, failed, the rate and the time left. No science here: it only reads
:class:`fittsctl.sweep.SweepProgress` events.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from fittsctl.sweep import SweepProgress

LINE_EVERY_S = 30.0
LINE_EVERY_FRACTION = 0.1


def duration_text(seconds: float) -> str:
    """``1h02m``, ``3m05s`` or ``12s``."""
    seconds = max(0, round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    return f"{minutes}m{seconds:02d}s" if minutes else f"{seconds}s"


class ProgressLines:
    """Plain progress lines through ``write``; :meth:`tick` (called about once a second from a timer)
    writes the periodic line when no trial finished for ``every_s`` seconds."""

    def __init__(self, label: str, workers: int, write: Callable[[str], None], verbose: bool = False,
                 clock: Callable[[], float] = time.monotonic, every_s: float = LINE_EVERY_S,
                 every_fraction: float = LINE_EVERY_FRACTION):
        self.label, self.workers, self.write, self.verbose = label, workers, write, verbose
        self.clock, self.every_s, self.every_fraction = clock, every_s, every_fraction
        self.started = clock()
        self.state: SweepProgress | None = None
        self.ready: set[int] = set()
        self.last_line_at, self.last_line_done = self.started, 0
        self.lock = threading.Lock()

    def update(self, progress: SweepProgress) -> None:
        with self.lock:
            first = self.state is None
            self.state = progress
            outcome = progress.outcome
            if first:
                skipped = progress.done - progress.ran
                self._line(f"{progress.total} trials in this shard, {skipped} already complete, {self.workers} worker(s)")
                return
            if outcome is None:
                return
            if self.verbose:
                self.write(f"{self.label}: {outcome.trial_id}: {outcome.status} ({outcome.wall_time_s:.1f} s)")
            if outcome.worker_pid and outcome.worker_pid not in self.ready and len(self.ready) < self.workers:
                self.ready.add(outcome.worker_pid)
                self._line(f"worker {len(self.ready)}/{self.workers} has built its problem; {self._counts()}")
            if progress.done == progress.total:
                self._line(f"finished: {self._counts()}")
            elif progress.done - self.last_line_done >= self.every_fraction * progress.total:
                self._line(self._counts())

    def tick(self) -> None:
        with self.lock:
            if self.state is not None and self.clock() - self.last_line_at >= self.every_s:
                self._line(self._counts())

    def _counts(self) -> str:
        state = self.state
        elapsed = self.clock() - self.started
        text = f"{state.done}/{state.total} done, {state.failed} failed"
        if state.ran and elapsed > 0:
            rate = state.ran / elapsed
            text += f", {rate * 60:.1f} trials/min"
            if state.done < state.total:
                text += f", ETA {duration_text((state.total - state.done) / rate)}"
        return text + f", elapsed {duration_text(elapsed)}"

    def _line(self, text: str) -> None:
        self.write(f"{self.label}: {text}")
        self.last_line_at = self.clock()
        self.last_line_done = self.state.done if self.state else 0


class ProgressBar:
    """A live Rich bar (stderr a terminal); with ``verbose`` a line per finished trial above it."""

    def __init__(self, label: str, console: Console, verbose: bool = False):
        self.verbose = verbose
        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=console, transient=False,
        )
        self.bar = self.progress.add_task(label, total=None, failed=0)

    def update(self, progress: SweepProgress) -> None:
        self.progress.update(self.bar, completed=progress.done, total=progress.total, failed=progress.failed)
        if self.verbose and progress.outcome is not None:
            outcome = progress.outcome
            self.progress.console.print(f"{outcome.trial_id}: {outcome.status} ({outcome.wall_time_s:.1f} s)", markup=False)


class SweepProgressView:
    """The right view for ``console``: a bar on a terminal, lines otherwise, nothing when ``quiet``.
    Use as a context manager; pass :meth:`update` to :func:`fittsctl.sweep.run_sweep`."""

    def __init__(self, label: str, workers: int, console: Console, quiet: bool = False, verbose: bool = False):
        self.bar = self.lines = None
        self.timer_stop = threading.Event()
        if quiet:
            return
        if console.is_terminal:
            self.bar = ProgressBar(label, console, verbose)
        else:
            self.lines = ProgressLines(label, workers, lambda text: console.print(text, markup=False), verbose)

    def update(self, progress: SweepProgress) -> None:
        if self.bar:
            self.bar.update(progress)
        elif self.lines:
            self.lines.update(progress)

    def __enter__(self) -> SweepProgressView:
        if self.bar:
            self.bar.progress.start()
        elif self.lines:
            threading.Thread(target=self._tick, name="progress lines", daemon=True).start()
        return self

    def __exit__(self, *exc) -> None:
        self.timer_stop.set()
        if self.bar:
            self.bar.progress.stop()

    def _tick(self) -> None:
        while not self.timer_stop.wait(1.0):
            self.lines.tick()
