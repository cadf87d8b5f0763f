"""Run claims and the claim rules that ``--force`` and a stopped sweep rely on (fittsctl/runs/claims.py)."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from fittsctl.runs.claims import (
    OWNER_FILE,
    STALE_CLAIM_S,
    RunClaim,
    TrialClaim,
    live_claims,
    release_claims_of,
    remove_stale_run_claims,
)
from tests.conftest import ended_pid, make_claim

HOST = socket.gethostname()


def test_a_run_claim_is_named_after_this_process_replaces_a_leftover_and_is_released(tmp_path: Path):
    claim = RunClaim(tmp_path)
    assert re.fullmatch(rf"run\.[A-Za-z0-9-]+\.{os.getpid()}", claim.path.name)
    claim.path.mkdir()
    (claim.path / OWNER_FILE).write_text(json.dumps({"host": HOST, "pid": os.getpid(), "claimed": 0}))  # a dead namesake's
    claim.acquire()
    owner = json.loads((claim.path / OWNER_FILE).read_text())
    assert owner["pid"] == os.getpid() and owner["host"] == HOST and owner["claimed"] > time.time() - 60
    assert claim.describe().startswith(f"process {os.getpid()} on {HOST} (since ")
    claim.release()
    assert list(tmp_path.iterdir()) == []


def test_releasing_a_claim_not_taken_leaves_the_holders_alone(tmp_path: Path):
    holder, loser = TrialClaim(tmp_path, "plan-0000"), TrialClaim(tmp_path, "plan-0000")
    assert holder.acquire() and not loser.acquire()
    loser.release()
    assert (tmp_path / "plan-0000" / OWNER_FILE).is_file()
    holder.release()


def test_live_claims_are_other_processes_at_work_run_claims_first(tmp_path: Path):
    living = subprocess.Popen(["sleep", "60"])
    try:
        make_claim(tmp_path, "plan-0001", HOST, living.pid)
        make_claim(tmp_path, "run.elsewhere.7", "elsewhere", 7, age_s=STALE_CLAIM_S - 60)
        make_claim(tmp_path, "run.elsewhere.8", "elsewhere", 8, age_s=STALE_CLAIM_S + 60)  # no heartbeat for too long
        make_claim(tmp_path, f"run.here.{ended_pid()}", HOST, ended_pid())
        make_claim(tmp_path, "plan-0002", HOST, living.pid, age_s=STALE_CLAIM_S + 60)  # alive but silent: a hung run
        mine = RunClaim(tmp_path)
        mine.acquire()
        assert [claim.path.name for claim in live_claims(tmp_path)] == ["run.elsewhere.7", "plan-0001"]
        mine.release()
    finally:
        living.kill()
        living.wait()
    assert live_claims(tmp_path / "absent") == []


def test_stale_run_claims_are_removed_and_live_ones_kept(tmp_path: Path):
    dead = ended_pid()
    make_claim(tmp_path, f"run.here.{dead}", HOST, dead)
    make_claim(tmp_path, "run.elsewhere.8", "elsewhere", 8)
    make_claim(tmp_path, "plan-0003", HOST, ended_pid())  # trial claims are taken over by the next run of the trial
    assert remove_stale_run_claims(tmp_path) == [f"run.here.{dead}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan-0003", "run.elsewhere.8"]


def test_the_claims_of_stopped_workers_are_released_and_no_others(tmp_path: Path):
    living = subprocess.Popen(["sleep", "60"])
    dead, other_dead = ended_pid(), ended_pid()
    try:
        make_claim(tmp_path, "plan-0000", HOST, dead)
        make_claim(tmp_path, "plan-0001", HOST, os.getpid())  # this process, done with its trials
        make_claim(tmp_path, "plan-0002", HOST, living.pid)  # still at work
        make_claim(tmp_path, "plan-0003", HOST, other_dead)  # not one of the processes named
        make_claim(tmp_path, "plan-0004", "elsewhere", dead)  # the same pid on another host
        make_claim(tmp_path, f"run.here.{dead}", HOST, dead)
        released = release_claims_of(tmp_path, {dead, os.getpid(), living.pid})
    finally:
        living.kill()
        living.wait()
    assert released == ["plan-0000", "plan-0001"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan-0002", "plan-0003", "plan-0004", f"run.here.{dead}"]


def test_an_interrupt_before_the_heartbeat_starts_still_releases_the_claim(tmp_path: Path, monkeypatch):
    """A SIGTERM or Ctrl-C between creating the heartbeat thread and its start (seen in CI: "cannot join thread
    before it is started" in place of exit 143) leaves no claim and no error from the release."""
    def interrupted_start(thread):
        raise KeyboardInterrupt

    claim = TrialClaim(tmp_path, "trial-001")
    with monkeypatch.context() as patched:
        patched.setattr(threading.Thread, "start", interrupted_start)
        with pytest.raises(KeyboardInterrupt):
            claim.acquire()
    claim.release()
    assert list(tmp_path.iterdir()) == []
