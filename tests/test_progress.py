"""Plain progress lines for logs (stderr not a terminal), with a fake clock."""

from __future__ import annotations

import io

from rich.console import Console

from fittsctl.runs.progress import ProgressBar, ProgressLines, SweepProgressView, TrialTimes, duration_text
from fittsctl.runs.sweep import SweepProgress, TrialOutcome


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
    # 33 trials left of 1.0 s each (the trials' own times), over 2 workers
    assert lines[3] == "fitts shard 0/1: 7/40 done, 0 failed, 21.0 trials/min, ETA 16s, elapsed 20s"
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
    assert lines[1] == "s: worker 1/1 has built its problem; 31/40 done, 1 failed, 1.0 trials/min, ETA 9s, elapsed 1m00s"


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


def _trial(kind: str, seconds: float, pid: int = 1) -> TrialOutcome:
    return TrialOutcome(f"{kind}-x", True, "ok", seconds, worker_pid=pid, kind=kind)


def test_the_eta_is_per_kind_of_trial_and_a_lower_bound_while_a_kind_is_untimed():
    """16 plans of 2 s and 16 MPC trials of 40 s on 2 workers: the plans finish first, so an ETA from the
    rate of all trials so far would be 20 times too short; per kind it waits for an MPC trial to be exact."""
    clock, lines = Clock(), []
    log = ProgressLines("fitts shard 0/4", 2, lines.append, clock=clock, every_fraction=2.0)  # lines on tick only
    remaining = {"plan": 16, "mpc": 16}
    log.update(SweepProgress(0, 0, 32, 0, remaining=dict(remaining)))
    done = 0
    for _ in range(12):  # 12 plans of 2 s
        clock.now += 1.0
        done += 1
        remaining["plan"] -= 1
        log.update(SweepProgress(done, 0, 32, done, _trial("plan", 2.0, pid=1 + done % 2), dict(remaining)))
    clock.now = 100.0
    log.tick()
    # 4 plans x 2 s over 2 workers is known; the 16 MPC trials are not: a lower bound, said so
    assert lines[-1] == "fitts shard 0/4: 12/32 done, 0 failed, 7.2 trials/min, ETA > 4s (no mpc trial finished yet), elapsed 1m40s"
    for _ in range(4):
        clock.now += 1.0
        done += 1
        remaining["plan"] -= 1
        log.update(SweepProgress(done, 0, 32, done, _trial("plan", 2.0), dict(remaining)))
    clock.now = 200.0
    log.tick()
    assert "ETA unknown (no mpc trial finished yet)" in lines[-1]  # only MPC trials are left, none timed
    for seconds in (30.0, 50.0):  # MPC trials take 40 s on average
        clock.now += 1.0
        done += 1
        remaining["mpc"] -= 1
        log.update(SweepProgress(done, 0, 32, done, _trial("mpc", seconds), dict(remaining)))
    clock.now = 300.0
    log.tick()
    assert lines[-1] == "fitts shard 0/4: 18/32 done, 0 failed, 3.6 trials/min, ETA 4m40s, elapsed 5m00s"  # 14 x 40 s / 2


def test_trials_found_done_by_another_run_are_not_timed():
    times = TrialTimes()
    times.add(TrialOutcome("plan-1", True, "completed by another run", 0.0, elsewhere=True, kind="plan"))
    state = SweepProgress(1, 0, 3, 1, remaining={"plan": 2})
    assert times.estimate(state, 1) == (None, ["plan"]) and times.text(state, 1) == "ETA unknown (no plan trial finished yet)"
    times.add(_trial("plan", 3.0))
    assert times.estimate(state, 4) == (3.0, [])  # 2 trials left on 4 workers: they run side by side


def test_the_bar_shows_the_same_eta_counting_down():
    clock = Clock()
    bar = ProgressBar("s", Console(file=io.StringIO()), workers=2, clock=clock)
    bar.update(SweepProgress(0, 0, 6, 0, remaining={"plan": 2, "mpc": 4}))
    assert bar.eta_text() == ""  # nothing timed yet
    bar.update(SweepProgress(1, 0, 6, 1, _trial("mpc", 20.0), {"plan": 2, "mpc": 3}))
    assert bar.eta_text() == "ETA > 30s (no plan trial finished yet)"
    bar.update(SweepProgress(2, 0, 6, 2, _trial("plan", 2.0), {"plan": 1, "mpc": 3}))
    assert bar.eta_text() == "ETA 31s"  # (1 x 2 s + 3 x 20 s) / 2
    clock.now = 10.0
    assert bar.eta_text() == "ETA 21s"
