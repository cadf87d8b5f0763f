"""Plain progress lines for logs (stderr not a terminal), with a fake clock."""

from __future__ import annotations

import io

from rich.console import Console

from fittsctl.progress import ProgressLines, SweepProgressView, duration_text
from fittsctl.sweep import SweepProgress, TrialOutcome


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _finished(done: int, ran: int, pid: int, total: int = 40, failed: int = 0) -> SweepProgress:
    outcome = TrialOutcome(f"plan-{done:04d}", True, "Solve_Succeeded", 1.0, worker_pid=pid)
    return SweepProgress(done, failed, total, ran, outcome)


def test_lines_when_workers_are_ready_every_tenth_every_30_s_and_at_the_end():
    clock, lines = Clock(), []
    log = ProgressLines("fitts shard 0/1", 2, lines.append, clock=clock)
    log.update(SweepProgress(done=0, failed=0, total=40, ran=0))
    assert lines == ["fitts shard 0/1: 40 trials in this shard, 0 already complete, 2 worker(s)"]
    clock.now = 10.0
    log.update(_finished(1, 1, pid=11))
    clock.now = 11.0
    log.update(_finished(2, 2, pid=11))  # same worker, under 10 %: no line
    clock.now = 12.0
    log.update(_finished(3, 3, pid=12))
    assert lines[1].startswith("fitts shard 0/1: worker 1/2 has built its problem; 1/40 done, 0 failed")
    assert lines[2].startswith("fitts shard 0/1: worker 2/2 has built its problem; 3/40 done")
    assert len(lines) == 3
    clock.now = 20.0
    log.update(_finished(7, 7, pid=11))  # 4 more = 10 % of 40 since the last line
    assert lines[3] == "fitts shard 0/1: 7/40 done, 0 failed, 21.0 trials/min, ETA 1m34s, elapsed 20s"
    clock.now = 49.0
    log.tick()
    assert len(lines) == 4  # 29 s since the last line
    clock.now = 50.0
    log.tick()
    assert lines[4].startswith("fitts shard 0/1: 7/40 done") and "elapsed 50s" in lines[4]
    clock.now = 90.0
    log.update(_finished(40, 40, pid=12, failed=2))
    assert lines[5] == "fitts shard 0/1: finished: 40/40 done, 2 failed, 26.7 trials/min, elapsed 1m30s"


def test_a_resumed_shard_rates_only_the_trials_run_now():
    clock, lines = Clock(), []
    log = ProgressLines("s", 1, lines.append, clock=clock)
    log.update(SweepProgress(done=30, failed=1, total=40, ran=0))
    assert "30 already complete" in lines[0]
    clock.now = 60.0
    log.update(_finished(31, 1, pid=5, failed=1))
    assert lines[1] == "s: worker 1/1 has built its problem; 31/40 done, 1 failed, 1.0 trials/min, ETA 9m00s, elapsed 1m00s"


def test_verbose_adds_a_line_per_trial_and_quiet_prints_nothing():
    lines = []
    log = ProgressLines("s", 1, lines.append, verbose=True, clock=Clock())
    log.update(SweepProgress(0, 0, 10, 0))
    log.update(_finished(1, 1, pid=3, total=10))
    assert "s: plan-0001: Solve_Succeeded (1.0 s)" in lines
    stream = io.StringIO()
    with SweepProgressView("s", 1, Console(file=stream), quiet=True) as view:
        view.update(SweepProgress(0, 0, 10, 0))
        view.update(_finished(1, 1, pid=3, total=10))
    assert stream.getvalue() == ""


def test_a_log_file_gets_lines_not_a_bar():
    stream = io.StringIO()  # not a terminal
    with SweepProgressView("s", 1, Console(file=stream, width=200)) as view:
        view.update(SweepProgress(0, 0, 2, 0))
        view.update(_finished(2, 2, pid=3, total=2))
    text = stream.getvalue()
    assert text.splitlines()[0] == "s: 2 trials in this shard, 0 already complete, 1 worker(s)"
    assert "finished: 2/2 done" in text and "\r" not in text and "\x1b" not in text


def test_duration_text():
    assert [duration_text(s) for s in (0, 12.4, 185, 3720)] == ["0s", "12s", "3m05s", "1h02m"]
