"""Claims in a sweep folder: concurrent runs over one folder share its trials, and ``--force`` sees who works there.

A claim is a folder ``DIR/claims/NAME`` made by ``mkdir`` (atomic, also on NFS) holding ``owner.json`` (host,
pid, time). There are two kinds:

- a trial claim (:class:`TrialClaim`, ``NAME`` the trial id), held while the trial runs, so that two runs never
  solve one trial at once;
- a run claim (:class:`RunClaim`, ``NAME`` = ``run.HOST.PID``), held by a sweep process for as long as it works
  in the folder (also while it compiles and between trials), so that ``--force`` refuses to take over a folder
  that another live process is running (:func:`live_claims`).

The owner refreshes the folder's time every :data:`HEARTBEAT_S` while it works. A claim is stale when its
owner's process is gone (same host) or its time is older than :data:`STALE_CLAIM_S` (any host); a stale trial
claim is taken over by renaming it away first, so that of two runs taking it over at once only one succeeds.
A worker killed mid-trial cannot release its claim: the parent that stopped it does (:func:`release_claims_of`).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import threading
import time
import uuid
from collections.abc import Collection
from pathlib import Path

from fittsctl.runs.outputs import process_alive

HEARTBEAT_S = 30.0
STALE_CLAIM_S = 600.0
OWNER_FILE = "owner.json"
RUN_PREFIX = "run."
"""Names of run claims start with this; trial ids start with their mode, so the two never meet."""


class Claim:
    """A claim folder at ``path``, with its owner's record and heartbeat; ``release`` removes it if this object holds it."""

    def __init__(self, path: Path):
        self.path = path
        self._held = False
        self._heartbeat: threading.Thread | None = None
        self._stop = threading.Event()

    def owner(self) -> dict | None:
        """``owner.json``: ``host``, ``pid`` and ``claimed`` (epoch seconds); None while it is being written or unreadable."""
        try:
            owner = json.loads((self.path / OWNER_FILE).read_text())
        except (OSError, ValueError):
            return None
        return owner if isinstance(owner, dict) else None

    def is_stale(self, now: float | None = None) -> bool:
        """Whether an existing claim's owner is gone: a dead process on this host, or no heartbeat
        for :data:`STALE_CLAIM_S`."""
        now = time.time() if now is None else now
        try:
            age = now - self.path.stat().st_mtime
        except FileNotFoundError:
            return True
        owner = self.owner()
        if owner and owner.get("host") == socket.gethostname() and isinstance(owner.get("pid"), int):
            return not process_alive(owner["pid"]) or age > STALE_CLAIM_S
        return age > STALE_CLAIM_S

    def describe(self) -> str:
        """Who holds the claim, for a message: ``process PID on HOST (since TIME UTC)``."""
        owner = self.owner() or {}
        claimed = owner.get("claimed")
        if not isinstance(claimed, (int, float)):
            try:
                claimed = self.path.stat().st_mtime
            except OSError:
                claimed = time.time()
        since = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(claimed))
        if "pid" not in owner or "host" not in owner:
            return f"another process (its claim {self.path.name} has no {OWNER_FILE} yet; since {since})"
        return f"process {owner['pid']} on {owner['host']} (since {since})"

    def _take(self) -> None:
        """Just after ``mkdir`` made the claim: hold it (``release`` removes it from here on, also when an interrupt
        ends this), record this process as the owner and start the heartbeat. A claim that cannot be written is removed."""
        self._held = True
        owner = {"host": socket.gethostname(), "pid": os.getpid(), "claimed": time.time()}
        try:
            (self.path / OWNER_FILE).write_text(json.dumps(owner) + "\n")
        except OSError:
            self._held = False
            shutil.rmtree(self.path, ignore_errors=True)  # no half-made claim to block others
            raise
        self._start_heartbeat()

    def _start_heartbeat(self) -> None:
        def beat() -> None:
            while not self._stop.wait(HEARTBEAT_S):
                try:
                    os.utime(self.path)
                except OSError:
                    return

        self._stop.clear()
        self._heartbeat = threading.Thread(target=beat, name=f"claim {self.path.name}", daemon=True)
        self._heartbeat.start()

    def release(self) -> None:
        """Remove the claim (the folder first, so that an interrupt in the heartbeat's join leaves none). A
        heartbeat that an interrupt kept from starting is not joined: once it runs, it sees the stop and ends."""
        if not self._held:
            return
        self._held = False
        self._stop.set()
        shutil.rmtree(self.path, ignore_errors=True)
        if self._heartbeat is not None and self._heartbeat.is_alive():
            self._heartbeat.join()
        self._heartbeat = None


class TrialClaim(Claim):
    """The claim of one trial; ``acquire`` it before running the trial and ``release`` it after."""

    def __init__(self, claims_dir: Path, trial_id: str):
        super().__init__(claims_dir / trial_id)

    def acquire(self) -> bool:
        """Take the claim (taking over a stale one); False when another live run holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                self.path.mkdir()
            except FileExistsError:
                if not self.is_stale():
                    return False
                stale = self.path.with_name(f".stale-{self.path.name}-{uuid.uuid4().hex[:8]}")
                try:
                    self.path.rename(stale)
                except OSError:
                    return False  # another run took it over first
                shutil.rmtree(stale, ignore_errors=True)
                continue
            self._take()
            return True
        return False


def _host_label() -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:64] or "host"


class RunClaim(Claim):
    """The claim of this sweep process on its folder (``claims/run.HOST.PID``): taken before anything runs there
    (the compile included) and released when the run ends, whatever ends it."""

    def __init__(self, claims_dir: Path):
        super().__init__(claims_dir / f"{RUN_PREFIX}{_host_label()}.{os.getpid()}")

    def acquire(self) -> None:
        """Take the claim. Its name is this process's own, so one already there is a leftover of a dead process
        that had this pid (or of this process): it is replaced."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(self.path, ignore_errors=True)
        self.path.mkdir()
        self._take()


def _claims(claims_dir: Path) -> list[Claim]:
    try:
        names = sorted(entry.name for entry in os.scandir(claims_dir) if entry.is_dir(follow_symlinks=False))
    except FileNotFoundError:
        return []
    return [Claim(claims_dir / name) for name in names if not name.startswith(".")]


def live_claims(claims_dir: Path) -> list[Claim]:
    """The claims in ``claims_dir`` held by processes at work, other than this one: run claims first (a sweep
    process at work, also while it holds no trial), then trial claims (a run of a fittsctl without run claims)."""
    found = []
    for claim in _claims(claims_dir):
        owner = claim.owner() or {}
        mine = owner.get("host") == socket.gethostname() and owner.get("pid") == os.getpid()
        if not mine and not claim.is_stale():
            found.append(claim)
    return sorted(found, key=lambda claim: not claim.path.name.startswith(RUN_PREFIX))


def remove_stale_run_claims(claims_dir: Path) -> list[str]:
    """Remove the run claims whose process is gone (killed by SIGKILL, say); returns their names."""
    removed = []
    for claim in _claims(claims_dir):
        if claim.path.name.startswith(RUN_PREFIX) and claim.is_stale():
            stale = claim.path.with_name(f".stale-{claim.path.name}-{uuid.uuid4().hex[:8]}")
            try:
                claim.path.rename(stale)  # of two runs removing it at once, one does
            except OSError:
                continue
            shutil.rmtree(stale, ignore_errors=True)
            removed.append(claim.path.name)
    return removed


def release_claims_of(claims_dir: Path, pids: Collection[int]) -> list[str]:
    """Remove the trial claims held by the processes ``pids`` of this host that have ended (a sweep's workers,
    stopped mid-trial by Ctrl-C, SIGTERM or a fatal error) or are this one (a serial sweep at its end, after an
    interrupt that came while it took a claim); returns the trial ids released."""
    released = []
    for claim in _claims(claims_dir):
        owner = claim.owner() or {}
        pid = owner.get("pid")
        if claim.path.name.startswith(RUN_PREFIX) or owner.get("host") != socket.gethostname():
            continue
        if isinstance(pid, int) and pid in pids and (pid == os.getpid() or not process_alive(pid)):
            shutil.rmtree(claim.path, ignore_errors=True)
            released.append(claim.path.name)
    return released
