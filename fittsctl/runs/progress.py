"""How a sweep shows its progress on stderr: a live bar on a terminal, plain lines in a log file.

Under SLURM (stderr a file) a bar would only ever draw its last state, so :class:`ProgressLines`
writes a line when each worker has finished its first trial (it has built its NLP), then every
``every_s`` seconds or every ``every_fraction`` of the shard's trials, whichever comes first, and
at the end: trials done, failed, the rate and the time left. No science here: it only reads
:class:`fittsctl.runs.sweep.SweepProgress` events.

The time left (:class:`TrialTimes`) is estimated per kind of trial (plan, plan-feedback, mpc, mpc-ekf:
an MPC trial takes about 20 plans' time): the remaining trials of each kind times the mean time of that
kind's trials finished by this run, over the workers. While a kind with trials left has none finished yet,
the estimate is a lower bound, shown ``ETA > 1m20s (no mpc trial finished yet)``, or ``ETA unknown`` if no
kind left is timed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn
from rich.text import Text

from fittsctl.ocp.compilation import duration_text
from fittsctl.runs.sweep import SweepProgress, TrialOutcome

LINE_EVERY_S = 30.0
LINE_EVERY_FRACTION = 0.1
__all__ = ["ProgressBar", "ProgressLines", "SweepProgressView", "TrialTimes", "duration_text"]


class TrialTimes:
    """The mean wall time of the trials this run finished, per kind (:func:`fittsctl.runs.sweep.trial_kind`),
    and the time left that it gives."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.count: dict[str, int] = {}

    def add(self, outcome: TrialOutcome) -> None:
        """Count a finished trial (not one found claimed or completed by another run: it took no time here)."""
        if outcome.elsewhere:
            return
        self.seconds[outcome.kind] = self.seconds.get(outcome.kind, 0.0) + outcome.wall_time_s
        self.count[outcome.kind] = self.count.get(outcome.kind, 0) + 1

    def estimate(self, progress: SweepProgress, workers: int) -> tuple[float | None, list[str]]:
        """``(seconds left, kinds not timed yet)``: the sum over the kinds with trials left and a finished trial
        of their trials left times their mean time, over ``min(workers, trials left)``; ``None`` if no kind
        left is timed. With kinds not timed yet the seconds are a lower bound."""
        remaining = progress.remaining or {"": progress.total - progress.done}
        left = {kind: count for kind, count in remaining.items() if count > 0}
        untimed = sorted(kind for kind in left if kind not in self.count)
        work = sum(count * self.seconds[kind] / self.count[kind] for kind, count in left.items() if kind in self.count)
        timed = any(kind in self.count for kind in left)
        return (work / max(1, min(workers, sum(left.values()))) if timed else None), untimed

    def text(self, progress: SweepProgress, workers: int, elapsed_since_s: float = 0.0) -> str:
        """``ETA 0m56s``; ``ETA > 0m56s (no mpc trial finished yet)``; ``ETA unknown (no mpc trial finished
        yet)``; ``elapsed_since_s``: time since ``progress`` arrived, taken off."""
        seconds, untimed = self.estimate(progress, workers)
        note = f" (no {', '.join(untimed)} trial finished yet)" if untimed and untimed != [""] else ""
        if seconds is None:
            return f"ETA unknown{note}"
        return f"ETA {'> ' if untimed else ''}{duration_text(max(0.0, seconds - elapsed_since_s))}{note}"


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
        self.times = TrialTimes()
        self.lock = threading.Lock()

    def update(self, progress: SweepProgress) -> None:
        with self.lock:
            first = self.state is None
            self.state = progress
            outcome = progress.outcome
            if outcome is not None:
                self.times.add(outcome)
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
            text += f", {state.ran / elapsed * 60:.1f} trials/min"
            if state.done < state.total:
                text += f", {self.times.text(state, self.workers)}"
        return text + f", elapsed {duration_text(elapsed)}"

    def _line(self, text: str) -> None:
        self.write(f"{self.label}: {text}")
        self.last_line_at = self.clock()
        self.last_line_done = self.state.done if self.state else 0


class _EtaColumn(ProgressColumn):
    """The bar's time left (:meth:`TrialTimes.text`), counting down between finished trials."""

    def __init__(self, owner: ProgressBar):
        super().__init__()
        self.owner = owner

    def render(self, task) -> Text:
        return Text(self.owner.eta_text())


class ProgressBar:
    """A live Rich bar (stderr a terminal); with ``verbose`` a line per finished trial above it."""

    def __init__(self, label: str, console: Console, verbose: bool = False, workers: int = 1,
                 clock: Callable[[], float] = time.monotonic):
        self.verbose, self.workers, self.clock = verbose, workers, clock
        self.times = TrialTimes()
        self.state: SweepProgress | None = None
        self.state_at = clock()
        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(), _EtaColumn(self),
            console=console, transient=False,
        )
        self.bar = self.progress.add_task(label, total=None, failed=0)

    def eta_text(self) -> str:
        """The time left as the bar shows it: nothing before a trial finished or once all are done."""
        state = self.state
        if state is None or not state.ran or state.done >= state.total:
            return ""
        return self.times.text(state, self.workers, self.clock() - self.state_at)

    def update(self, progress: SweepProgress) -> None:
        if progress.outcome is not None:
            self.times.add(progress.outcome)
        self.state, self.state_at = progress, self.clock()
        self.progress.update(self.bar, completed=progress.done, total=progress.total, failed=progress.failed)
        if self.verbose and progress.outcome is not None:
            outcome = progress.outcome
            self.progress.console.print(f"{outcome.trial_id}: {outcome.status} ({outcome.wall_time_s:.1f} s)", markup=False)


class SweepProgressView:
    """The right view for ``console``: a bar on a terminal, lines otherwise, nothing when ``quiet``.
    Use as a context manager; pass :meth:`update` to :func:`fittsctl.runs.sweep.run_sweep`."""

    def __init__(self, label: str, workers: int, console: Console, quiet: bool = False, verbose: bool = False):
        self.bar = self.lines = None
        self.timer_stop = threading.Event()
        if quiet:
            return
        if console.is_terminal:
            self.bar = ProgressBar(label, console, verbose, workers)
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
