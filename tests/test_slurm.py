"""The shipped SLURM example, end to end, on a real one-node SLURM cluster that this module starts.

The fixture runs its own munged (private key and socket), slurmctld and slurmd (SlurmUser=root, state
and spool in a temporary folder, free ports) and stops them by their pid files afterwards. It skips,
saying why, only where SLURM is not installed or not run as root; `.ci/run` installs slurm-wlm and munge.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import CONFIGS, REPO

DAEMONS = ("munged", "mungekey", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo")


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.5)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _stop(pid_file: Path) -> None:
    if not pid_file.is_file():
        return
    pid = int(pid_file.read_text().split()[0])
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    path = f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin"
    missing = [name for name in DAEMONS if shutil.which(name, path=path) is None]
    if missing:
        pytest.skip(f"SLURM/munge not installed (missing {', '.join(missing)}); apt-get install slurm-wlm munge")
    if os.geteuid() != 0:
        pytest.skip("the one-node test cluster runs slurmd as root (SlurmUser=root)")
    root = tmp_path_factory.mktemp("slurm")
    root.chmod(0o700)
    for folder in ("state", "spool", "log"):
        (root / folder).mkdir()
    env = {**os.environ, "PATH": path, "SLURM_CONF": str(root / "slurm.conf")}
    munge_socket = root / "munge.sock"
    subprocess.run(["mungekey", "--create", "--keyfile", str(root / "munge.key"), "--force"], check=True, env=env)
    host = socket.gethostname().split(".")[0]
    (root / "slurm.conf").write_text(
        "\n".join(
            [
                "ClusterName=fittsctl-test",
                f"SlurmctldHost={host}(127.0.0.1)",
                "SlurmUser=root",
                f"SlurmctldPort={_free_port()}",
                f"SlurmdPort={_free_port()}",
                "AuthType=auth/munge",
                f"AuthInfo=socket={munge_socket}",
                "ProctrackType=proctrack/linuxproc",
                "TaskPlugin=task/none",
                "SelectType=select/cons_tres",
                "SelectTypeParameters=CR_Core",
                "MpiDefault=none",
                "ReturnToService=2",
                "JobAcctGatherType=jobacct_gather/none",
                "AccountingStorageType=accounting_storage/none",
                f"StateSaveLocation={root / 'state'}",
                f"SlurmdSpoolDir={root / 'spool'}",
                f"SlurmctldPidFile={root / 'slurmctld.pid'}",
                f"SlurmdPidFile={root / 'slurmd.pid'}",
                f"SlurmctldLogFile={root / 'log' / 'slurmctld.log'}",
                f"SlurmdLogFile={root / 'log' / 'slurmd.log'}",
                f"NodeName={host} NodeAddr=127.0.0.1 CPUs={os.cpu_count()} State=UNKNOWN",
                "PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP",
                "",
            ]
        )
    )
    pid_files = [root / "slurmd.pid", root / "slurmctld.pid", root / "munged.pid"]
    try:
        subprocess.run(
            ["munged", "--force", f"--socket={munge_socket}", f"--key-file={root / 'munge.key'}",
             f"--pid-file={root / 'munged.pid'}", f"--log-file={root / 'log' / 'munged.log'}",
             f"--seed-file={root / 'munged.seed'}"],
            check=True, env=env,
        )
        subprocess.run(["slurmctld", "-f", str(root / "slurm.conf")], check=True, env=env)
        subprocess.run(["slurmd", "-f", str(root / "slurm.conf")], check=True, env=env)

        def node_idle() -> bool:
            state = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, env=env)
            return state.returncode == 0 and state.stdout.strip() == "idle"

        _wait(node_idle, 60, "the test node to become idle")
        yield env
    finally:
        for pid_file in pid_files:
            _stop(pid_file)


def _jobs_left(env: dict, job_ids: list[str]) -> list[str]:
    listing = subprocess.run(["squeue", "-h", "-o", "%A %T"], capture_output=True, text=True, env=env)
    return [line for line in listing.stdout.splitlines() if line.split()[0].split("_")[0] in job_ids]


@pytest.mark.slow
def test_sbatch_example_runs_the_sweep_in_shards_then_the_dependent_fit(slurm, tmp_path: Path):
    out = tmp_path / "fitts-quick"
    env = {
        **slurm,
        "SWEEP": str(CONFIGS / "fitts-quick.yaml"),
        "OUT": str(out),
        "FITTSCTL": str(Path(sys.executable).with_name("fittsctl")),
    }
    submitted = subprocess.run(
        ["bash", str(REPO / "examples" / "slurm" / "submit.sh"), "--array=0-1", "--cpus-per-task=1"],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60,
    )
    assert submitted.returncode == 0, submitted.stderr
    words = submitted.stdout.split()
    array_job, fit_job = words[words.index("job") + 1].rstrip(";"), words[words.index("fit") + 2]
    _wait(lambda: not _jobs_left(slurm, [array_job, fit_job]), 600, "the sweep array and the fit job")

    shard_outputs = sorted(tmp_path.glob(f"fitts-sweep-{array_job}_*.out"))
    assert len(shard_outputs) == 2, [p.name for p in tmp_path.iterdir()]
    summaries = [json.loads(path.read_text().strip().splitlines()[-1]) for path in shard_outputs]
    assert sorted(summary["shard"] for summary in summaries) == ["0/2", "1/2"]
    assert all(summary["ran"] == 2 and summary["failed"] == 0 for summary in summaries)

    fit_output = (tmp_path / f"fitts-fit-{fit_job}.out").read_text()
    finishing = json.loads(next(line for line in fit_output.splitlines() if line.startswith("{")))
    assert finishing["skipped_complete"] == 4 and finishing["ran"] == 0  # the shards left nothing to do
    index_rows = (out / "index.csv").read_text().splitlines()[1:]
    assert len(index_rows) == 4 and all(",complete,True," in row for row in index_rows)
    fit = json.loads((out / "fit.json").read_text())
    assert fit["fits"]["plan"]["n_trials"] == 4 and fit["fits"]["plan"]["b"] > 0
    assert len((out / "fit-trials.csv").read_text().splitlines()) == 5
