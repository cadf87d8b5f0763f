"""Claims on sweep trials, so that concurrent runs over one sweep folder share the work.

A claim is a folder ``DIR/claims/TRIAL_ID`` made by ``mkdir`` (atomic, also on NFS) holding
``owner.json`` (host, pid, time). Its owner refreshes the folder's time every
:data:`HEARTBEAT_S` while it works. A claim is stale when its owner's process is gone (same host) or
its time is older than :data:`STALE_CLAIM_S` (any host); a stale claim is taken over by renaming it
away first, so that of two runs taking it over at once only one succeeds.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time
import uuid
from pathlib import Path

from fittsctl.outputs import process_alive

HEARTBEAT_S = 30.0
STALE_CLAIM_S = 600.0
OWNER_FILE = "owner.json"


class TrialClaim:
    """The claim of one trial; ``acquire`` it before running the trial and ``release`` it after."""

    def __init__(self, claims_dir: Path, trial_id: str):
        self.path = claims_dir / trial_id
        self._heartbeat: threading.Thread | None = None
        self._stop = threading.Event()

    def owner(self) -> dict | None:
        try:
            return json.loads((self.path / OWNER_FILE).read_text())
        except (OSError, ValueError):
            return None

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
            owner = {"host": socket.gethostname(), "pid": os.getpid(), "claimed": time.time()}
            try:
                (self.path / OWNER_FILE).write_text(json.dumps(owner) + "\n")
            except OSError:
                shutil.rmtree(self.path, ignore_errors=True)  # no half-made claim to block others
                raise
            self._start_heartbeat()
            return True
        return False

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
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join()
            self._heartbeat = None
        shutil.rmtree(self.path, ignore_errors=True)
