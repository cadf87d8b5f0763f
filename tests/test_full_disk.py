"""A full file system: every write error is one line naming the path, exit code 2, and nothing half-written.

Needs a small tmpfs, which only root can mount; elsewhere the tests are skipped, saying so.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.runs.outputs import is_temporary
from fittsctl.runs.storage import is_complete, read_run
from tests.conftest import CONFIGS, QUICK


@pytest.fixture()
def small_disk(tmp_path: Path):
    """A 200 KiB tmpfs: room for about three plan results."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root and mount(8)")
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(disk)], capture_output=True, text=True)
    if mounted.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def _fill(disk: Path, leave_bytes: int) -> None:
    free = shutil.disk_usage(disk).free
    (disk / "filler").write_bytes(b"\0" * max(free - leave_bytes, 0))


def _temporaries(folder: Path) -> list[Path]:
    return [path for path in folder.rglob("*") if is_temporary(path.name)]


def test_plan_on_a_full_disk_is_one_line_and_leaves_no_partial_file(small_disk: Path):
    _fill(small_disk, leave_bytes=16 * 1024)  # the config fits, the result (about 55 KB) does not
    run = small_disk / "run"
    result = CliRunner().invoke(app, ["plan", str(CONFIGS / "reach.yaml"), "--out", str(run)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[-1] == f"fittsctl: error: cannot write {run / 'result.h5'}: No space left on device"
    assert "Traceback" not in result.output and not _temporaries(small_disk)
    assert not (run / "result.h5").exists()


@pytest.mark.slow
def test_a_sweep_on_a_full_disk_stops_cleanly_and_keeps_its_complete_trials(small_disk: Path):
    _fill(small_disk, leave_bytes=130 * 1024)  # room for about two plan results of four
    out = small_disk / "sweep"
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(out), "--workers", "2"])
    assert result.exit_code == 2, result.output
    message = result.stderr.strip().splitlines()[-1]
    assert message.startswith("fittsctl: error: cannot write ") and "No space left on device" in message
    assert "the sweep stopped," in message and "of 4 trials are complete and kept" in message
    kept = int(message.split("the sweep stopped, ")[1].split(" of ")[0])
    complete = [folder for folder in (out / "trials").iterdir() if is_complete(folder)]
    assert kept == len(complete) < 4  # two workers race for the space: how many fit varies
    for folder in complete:
        assert read_run(folder).config.radius in (0.03, 0.04)
    assert "Traceback" not in result.output and not _temporaries(small_disk)
