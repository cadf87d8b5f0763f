"""What fittsctl puts on disk: atomic writes that fail cleanly, manifests, contained paths, stale
temporary files, and the claims that let two runs share a sweep."""

from __future__ import annotations

import errno
import json
import math
import os
import shlex
import shutil
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.errors import ConfigError, OutputError
from fittsctl.runs import outputs
from fittsctl.runs.claims import STALE_CLAIM_S, TrialClaim
from fittsctl.runs.outputs import (
    MANIFEST_FILE,
    atomic_path,
    child,
    claim_folder,
    contained,
    is_temporary,
    remove_owned,
    remove_stale_temporaries,
    subfolder,
    write_text_atomic,
)
from tests.conftest import CONFIGS

runner = CliRunner()


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def test_a_failing_write_names_the_final_path_and_leaves_no_temporary(tmp_path: Path, monkeypatch):
    target = tmp_path / "fit.json"

    def no_space(*_):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(OutputError, match=rf"^cannot write {target}: No space left on device$"):
        write_text_atomic(target, "{}")
    assert list(tmp_path.iterdir()) == []


def test_a_write_into_a_missing_folder_is_one_line(tmp_path: Path):
    with pytest.raises(OutputError, match="cannot write .*/missing/x.json: No such file or directory"):
        write_text_atomic(tmp_path / "missing" / "x.json", "{}")


def test_paths_stay_inside_their_folder(tmp_path: Path):
    root = tmp_path / "out"
    root.mkdir()
    assert subfolder(root, "plan-0001-a_b") == root / "plan-0001-a_b"
    for name in ("..", ".", "a/b", "../victim", "/etc", "x" * 256, ""):
        with pytest.raises(ConfigError):
            child(root, name)
    (root / "link").symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(ConfigError, match="outside the output folder"):
        contained(root, root / "link" / "elsewhere")
    with pytest.raises(ConfigError, match="outside the output folder"):
        subfolder(root, "link")


def test_force_removes_the_manifest_entries_without_following_symlinks(tmp_path: Path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("keep")
    run = tmp_path / "run"
    claim_folder(run, "mpc", ["repeat-000", "summary.json"], force=False)
    claim_folder(run / "repeat-000", "mpc-repeat", ["config.yaml", "result.h5"], force=False)
    (run / "repeat-000" / "result.h5").symlink_to(outside, target_is_directory=True)
    (run / "summary.json").symlink_to(outside / "precious.txt")
    (run / "repeat-x").symlink_to(outside, target_is_directory=True)  # the user's, not in the manifest
    kept = claim_folder(run, "plan", ["config.yaml", "result.h5"], force=True)
    assert kept == ["repeat-x"]
    assert sorted(p.name for p in run.iterdir()) == [MANIFEST_FILE, "repeat-x"]
    assert (outside / "precious.txt").read_text() == "keep"
    assert json.loads((run / MANIFEST_FILE).read_text())["entries"] == ["config.yaml", "result.h5"]


def test_a_manifest_cannot_name_a_path_outside_its_folder(tmp_path: Path):
    victim = tmp_path / "victim"
    victim.mkdir()
    run = tmp_path / "run"
    run.mkdir()
    (run / MANIFEST_FILE).write_text(json.dumps({"entries": ["../victim", "/etc/passwd", "ok.txt"]}))
    (run / "ok.txt").write_text("x")
    remove_owned(run)
    assert victim.is_dir() and list(run.iterdir()) == []


def test_only_stale_temporaries_are_removed(tmp_path: Path):
    host = outputs._HOST
    dead = tmp_path / f".result.h5.{host}.{_dead_pid()}.abc123.tmp"
    live = tmp_path / f".result.h5.{host}.{os.getpid()}.def456.tmp"
    old_foreign = tmp_path / ".result.h5.otherhost.12.ghi789.tmp"
    new_foreign = tmp_path / ".index.csv.otherhost.12.jkl012.tmp"
    users = tmp_path / ".notes.tmp"
    for path in (dead, live, old_foreign, new_foreign, users):
        path.write_text("partial")
    old = time.time() - outputs.STALE_TEMPORARY_S - 60
    os.utime(old_foreign, (old, old))
    assert sorted(remove_stale_temporaries(tmp_path)) == sorted([dead.name, old_foreign.name])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, new_foreign.name, users.name])


def test_atomic_temporaries_carry_host_and_pid(tmp_path: Path):
    with atomic_path(tmp_path / "result.h5") as temporary:
        assert outputs.is_temporary(temporary.name) and f".{os.getpid()}." in temporary.name


def test_a_claim_is_exclusive_and_a_stale_one_is_taken_over(tmp_path: Path):
    first, second = TrialClaim(tmp_path, "plan-0000"), TrialClaim(tmp_path, "plan-0000")
    assert first.acquire()
    assert not second.acquire()  # this process is alive: not stale
    first.release()
    assert second.acquire()
    second.release()

    dead = tmp_path / "plan-0001"
    dead.mkdir()
    (dead / "owner.json").write_text(json.dumps({"host": socket.gethostname(), "pid": _dead_pid()}))
    assert TrialClaim(tmp_path, "plan-0001").acquire()

    foreign = tmp_path / "plan-0002"
    foreign.mkdir()
    (foreign / "owner.json").write_text(json.dumps({"host": "elsewhere", "pid": 1}))
    assert not TrialClaim(tmp_path, "plan-0002").acquire()  # another host, heartbeat recent
    old = time.time() - STALE_CLAIM_S - 60
    os.utime(foreign, (old, old))
    assert TrialClaim(tmp_path, "plan-0002").acquire()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".stale-")]


def test_a_claim_that_cannot_be_written_leaves_no_claim_behind(tmp_path: Path, monkeypatch):
    def no_space(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", no_space)
    with pytest.raises(OSError):
        TrialClaim(tmp_path, "plan-0000").acquire()
    monkeypatch.undo()
    assert not (tmp_path / "plan-0000").exists()
    assert TrialClaim(tmp_path, "plan-0000").acquire()


def test_csv_numbers_are_the_shortest_text_that_reads_back_as_the_rounded_value():
    from fittsctl.runs.outputs import csv_number, csv_text

    assert csv_number(0.4 - 0.3) == "0.1" and csv_number(0.1 + 0.2) == "0.3"  # 0.10000000000000003, 0.30000000000000004
    assert csv_number(1 / 3) == "0.333333333333" and float(csv_number(1 / 3)) == pytest.approx(1 / 3, rel=1e-12)
    assert csv_number(2.5e-7) == "2.5e-07" and csv_number(123456.0) == "123456.0"
    assert csv_number(math.nan) == "nan" and csv_number(-math.inf) == "-inf"
    assert csv_text(["a", "b", "c"], [{"a": 0.7 - 0.6, "b": True, "c": "x"}, {"a": 1}]) == "a,b,c\n0.1,True,x\n1,,\n"


# --- targets that are not regular files, outputs over inputs, --force that would refuse ----------------


def _special_targets(folder: Path) -> dict[str, Path]:
    """A FIFO, a UNIX socket, a folder and a symlink to a character device, in ``folder``."""
    import socket as sockets

    fifo, socket_path, subfolder_path, link = folder / "pipe.csv", folder / "s.csv", folder / "d.csv", folder / "zero.csv"
    os.mkfifo(fifo)
    listener = sockets.socket(sockets.AF_UNIX)
    listener.bind(str(socket_path))
    listener.close()
    subfolder_path.mkdir()
    link.symlink_to("/dev/zero")
    return {"fifo": fifo, "socket": socket_path, "folder": subfolder_path, "device link": link}


def test_a_target_that_is_not_a_regular_file_is_refused_and_left_as_it_was(tmp_path: Path):
    targets = _special_targets(tmp_path)
    expected = {"fifo": "a FIFO", "socket": "a socket", "folder": "a folder", "device link": "a character device"}
    for name, target in targets.items():
        mode = os.stat(target).st_mode
        with pytest.raises(OutputError, match=f"^cannot write {target}: it exists and is {expected[name]}, which fittsctl never replaces$"):
            write_text_atomic(target, "x\n")
        assert os.stat(target).st_mode == mode
    assert targets["device link"].is_symlink() and not any(is_temporary(entry.name) for entry in tmp_path.iterdir())


def test_a_named_output_streams_into_a_fifo_and_refuses_a_device(tmp_path: Path):
    import threading

    fifo = tmp_path / "report.json"
    os.mkfifo(fifo)
    received: list[bytes] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    write_text_atomic(fifo, '{"a": 1}\n', streams=True)
    reader.join(timeout=10)
    assert received == [b'{"a": 1}\n'] and stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(OutputError, match="is a character device, which fittsctl never replaces; name a file, or - for standard output"):
        write_text_atomic(Path("/dev/zero"), "x", streams=True)


def _copied_sweep(quick_sweep, tmp_path: Path) -> Path:
    copy = tmp_path / "sweep"
    shutil.copytree(quick_sweep.out, copy, symlinks=True)
    return copy


def test_fit_export_plot_and_animate_refuse_devices_fifos_sockets_and_folders_as_files(quick_sweep, tmp_path: Path):
    sweep = _copied_sweep(quick_sweep, tmp_path)
    targets = _special_targets(tmp_path)
    plan = sorted((sweep / "trials").glob("plan-*"))[0]
    for target in (targets["socket"], targets["folder"], targets["device link"]):
        commands = [
            ["fit", str(sweep), "--csv", str(target), "-q"], ["fit", str(sweep), "--out", str(target), "-q"],
            ["export", str(sweep), "--to", "csv", str(target)], ["export", str(sweep), "--to", "netcdf", str(target)],
        ]
        for command in commands:
            result = runner.invoke(app, command)
            assert result.exit_code == 2, (command, result.output)
            assert result.output.count("\n") == 1 and "which fittsctl never replaces" in result.output, result.output
    gif_socket = tmp_path / "a.gif"
    import socket as sockets

    listener = sockets.socket(sockets.AF_UNIX)
    listener.bind(str(gif_socket))
    listener.close()
    animated = runner.invoke(app, ["animate", str(plan), "--out", str(gif_socket), "--fps", "5", "--speed", "2"])
    assert animated.exit_code == 2 and "is a socket" in animated.output
    figures = tmp_path / "figures"
    figures.mkdir()
    os.mkfifo(figures / "fitts.png")
    plotted = runner.invoke(app, ["plot", str(sweep), "--kind", "fitts", "--out", str(figures)])
    assert plotted.exit_code == 2 and "fitts.png: it exists and is a FIFO" in plotted.output
    assert stat.S_ISSOCK(os.stat(targets["socket"]).st_mode) and stat.S_ISFIFO(os.stat(figures / "fitts.png").st_mode)


def test_export_and_fit_stream_to_standard_output_and_fifos(quick_sweep, tmp_path: Path):
    import threading

    exported = runner.invoke(app, ["export", str(quick_sweep.out), "--to", "csv", "-"])
    assert exported.exit_code == 0 and exported.stdout.startswith("trial_id,mode,")
    assert exported.stdout.count("\n") == 1 + len(quick_sweep.trials) + 4  # a row per plan and per MPC repeat (2 each)
    fitted = runner.invoke(app, ["fit", str(quick_sweep.out), "--out", "-", "-q"])
    assert fitted.exit_code == 0 and "two_part" in json.loads(fitted.stdout)
    both = runner.invoke(app, ["fit", str(quick_sweep.out), "--out", "-", "--csv", "-"])
    assert both.exit_code == 2 and "--out and --csv would each write to standard output" in both.output
    fifo = tmp_path / "rows.csv"
    os.mkfifo(fifo)
    received: list[bytes] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    streamed = runner.invoke(app, ["fit", str(quick_sweep.out), "--csv", str(fifo), "-q"])
    reader.join(timeout=30)
    assert streamed.exit_code == 0 and received and received[0].startswith(b"trial_id,")


def test_standard_output_closed_early_is_no_error(quick_sweep):
    command = f"{shlex.quote(sys.executable)} -m fittsctl export {shlex.quote(str(quick_sweep.out))} --to csv - | head -c 10"
    finished = subprocess.run(["bash", "-o", "pipefail", "-c", command], capture_output=True, text=True, timeout=120)
    assert finished.returncode == 0 and finished.stdout == "trial_id,m", finished.stderr
    assert "Traceback" not in finished.stderr and "error" not in finished.stderr


def test_an_output_may_not_replace_what_the_command_reads(quick_sweep, tmp_path: Path):
    sweep = _copied_sweep(quick_sweep, tmp_path)
    plan = sorted((sweep / "trials").glob("plan-*"))[0]
    repeat = sorted((sweep / "trials").glob("mpc-*"))[0] / "repeat-000"
    before = {path: path.read_bytes() for path in sweep.rglob("*") if path.is_file()}
    commands = [
        ["export", str(sweep), "--to", "netcdf", str(sweep / "sweep.yaml")],
        ["export", str(sweep), "--to", "csv", str(plan / "config.yaml")],
        ["export", str(sweep), "--to", "csv", str(sweep / MANIFEST_FILE)],
        ["fit", str(sweep), "--csv", str(repeat / "result.h5"), "-q"],
        ["fit", str(plan), "--out", str(sweep / "index.csv"), "-q"],  # the sweep around the trial read
        ["fit", str(tmp_path), "--out", str(plan / "result.h5"), "-q"],  # a folder holding the sweep read
        ["plot", str(sweep), "--kind", "fitts", "--out", str(sweep / "claims")],
        ["plot", str(plan), "--kind", "velocity", "--out", str(plan / "result.h5")],
        ["animate", str(plan), "--out", str(plan / "result.h5" / "x.gif")],
        ["export", str(sweep), "--to", "csv", str(sweep)],
    ]
    for command in commands:
        result = runner.invoke(app, command)
        assert result.exit_code == 2, (command, result.output)
        assert result.output.count("\n") == 1 and ("write it elsewhere" in result.output), result.output
    assert {path: path.read_bytes() for path in sweep.rglob("*") if path.is_file()} == before
    into_the_sweep = runner.invoke(app, ["plot", str(sweep), "--kind", "fitts", "--out", str(sweep)])  # new files beside: fine
    assert into_the_sweep.exit_code == 0 and (sweep / "fitts.png").is_file(), into_the_sweep.output
    beside = runner.invoke(app, ["export", str(sweep), "--to", "csv", str(sweep / "rows.csv")])  # a new file beside them: fine
    assert beside.exit_code == 0 and (sweep / "rows.csv").is_file()
    inside_a_trial = runner.invoke(app, ["fit", str(plan), "--csv", str(plan / "fit-trials.csv"), "-q"])  # a trial folder's own new file
    assert inside_a_trial.exit_code in (0, 3) and (plan / "fit-trials.csv").is_file(), inside_a_trial.output


def test_force_refuses_before_it_removes_anything(tmp_path: Path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "result.h5").write_text("old result")
    (run / "config.yaml").mkdir()  # a user's folder where fittsctl wrote its config
    (run / "config.yaml" / "notes.txt").write_text("mine")
    (run / "figures").mkdir()
    (run / "figures" / MANIFEST_FILE).write_text(json.dumps({"kind": "figures", "entries": ["a.png"]}))
    (run / "figures" / "a.png").write_text("png")
    (run / MANIFEST_FILE).write_text(json.dumps({"kind": "plan", "entries": ["config.yaml", "result.h5", "figures"]}))
    before = sorted(str(path.relative_to(run)) for path in run.rglob("*"))
    with pytest.raises(ConfigError, match=r"config.yaml exists and was not written by fittsctl"):
        claim_folder(run, "plan", ["config.yaml", "result.h5"], force=True)
    assert sorted(str(path.relative_to(run)) for path in run.rglob("*")) == before
    (run / "config.yaml" / "notes.txt").unlink()  # a folder of fittsctl's own with the user's file: kept, no conflict
    (run / "config.yaml").rmdir()
    (run / "figures" / "mine.png").write_text("user's")
    kept = claim_folder(run, "plan", ["config.yaml", "result.h5"], force=True)
    assert kept == ["figures", "figures/mine.png"] and not (run / "result.h5").exists() and not (run / "figures" / "a.png").exists()


def test_plan_force_over_a_run_whose_file_became_a_folder_keeps_the_old_result(tmp_path: Path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "result.h5").write_bytes(b"an earlier result")
    (run / MANIFEST_FILE).write_text(json.dumps({"kind": "plan", "entries": ["config.yaml", "result.h5"]}))
    (run / "config.yaml").mkdir()
    result = runner.invoke(app, ["plan", str(CONFIGS / "reach.yaml"), "--out", str(run), "--force", "--set", "solver.compile=never"])
    assert result.exit_code == 2 and "config.yaml exists and was not written by fittsctl" in result.output
    assert (run / "result.h5").read_bytes() == b"an earlier result" and (run / MANIFEST_FILE).is_file()
