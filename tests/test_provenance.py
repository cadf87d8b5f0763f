"""Provenance: every root attribute documented, the command line, SLURM, git and the solver versions."""

from __future__ import annotations

import json
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import fittsctl
from fittsctl.runs import provenance
from tests.conftest import REPO


def _documented_root_attributes() -> set[str]:
    """The attribute names in the first column of FORMAT.md's root attribute table of a plan."""
    text = (REPO / "docs" / "FORMAT.md").read_text()
    table = text.split("### Root attributes", 1)[1].split("\n### ", 1)[0]
    rows = [line.split("|")[1] for line in table.splitlines() if line.startswith("| `")]
    return {name for row in rows for name in re.findall(r"`([a-z_0-9]+)`", row)}


def test_every_provenance_attribute_is_documented(monkeypatch):
    for variable in provenance.SLURM_ATTRIBUTES.values():
        monkeypatch.setenv(variable, "1")
    recorded = set(provenance.provenance())
    assert {"command", "host", "ipopt_version", "mumps_version", "slurm_job_id"} <= recorded
    assert recorded | {"git_commit", "git_dirty"} <= _documented_root_attributes()


def test_command_line_names_the_program_by_its_name_and_quotes_arguments(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/opt/env/bin/fittsctl", "plan", "my task.yaml", "--set", "radius=0.02"])
    assert provenance.command_line() == "fittsctl plan 'my task.yaml' --set radius=0.02"
    monkeypatch.setattr(sys, "argv", ["/opt/env/lib/fittsctl/__main__.py", "fit", "runs/a b"])
    assert provenance.command_line() == "python -m fittsctl fit 'runs/a b'"


def test_slurm_job_is_recorded_from_the_environment_only_when_present(monkeypatch):
    for variable in provenance.SLURM_ATTRIBUTES.values():
        monkeypatch.delenv(variable, raising=False)
    assert not set(provenance.SLURM_ATTRIBUTES) & set(provenance.provenance())
    monkeypatch.setenv("SLURM_JOB_ID", "4242")
    monkeypatch.setenv("SLURM_ARRAY_JOB_ID", "4200")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "7")
    recorded = provenance.provenance()
    assert (recorded["slurm_job_id"], recorded["slurm_array_job_id"], recorded["slurm_array_task_id"]) == ("4242", "4200", "7")
    monkeypatch.delenv("SLURM_ARRAY_TASK_ID")
    assert "slurm_array_task_id" not in provenance.provenance() and provenance.provenance()["slurm_job_id"] == "4242"


def test_a_result_records_the_command_that_made_it_its_host_git_commit_and_solver_versions(tmp_path: Path):
    out = tmp_path / "my run"
    arguments = ["plan", str(REPO / "configs" / "reach.yaml"), "--out", str(out), "--set", "nodes=10", "-q"]
    subprocess.run([sys.executable, "-m", "fittsctl", *arguments], check=True, capture_output=True, timeout=300)
    with h5py.File(out / "result.h5") as result:
        attrs = dict(result.attrs)
    assert attrs["command"] == "python -m fittsctl " + " ".join(
        f"'{word}'" if " " in word else word for word in arguments
    )
    assert attrs["host"] == socket.gethostname()
    assert re.fullmatch(r"\d+\.\d+\.\d+", attrs["ipopt_version"]) and re.fullmatch(r"\d+\.\d+\.\d+", attrs["mumps_version"])
    if _imported_from_checkout():
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        assert attrs["git_commit"] == head.stdout.strip() and isinstance(attrs["git_dirty"], (bool, np.bool_))
    else:
        assert "git_commit" not in attrs


def _imported_from_checkout() -> bool:
    return shutil.which("git") is not None and (REPO / ".git").exists() and Path(fittsctl.__file__).resolve().parent == REPO / "fittsctl"


def test_git_commit_is_that_of_the_checkout_fittsctl_is_imported_from():
    git = shutil.which("git")
    if not _imported_from_checkout():
        pytest.skip("fittsctl is not imported from a git checkout with git installed")
    head = subprocess.run([git, "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    changed = subprocess.run([git, "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                             capture_output=True, text=True, check=True).stdout.strip()
    recorded = provenance.git_checkout()
    assert recorded["git_commit"] == head
    assert recorded["git_dirty"] == bool(changed)


def test_solver_versions_are_the_ones_ipopt_reports_in_its_banner():
    """A fresh process solves a tiny NLP with IPOPT's banner on, and reads the versions as fittsctl does."""
    script = (
        "import json, casadi as ca\n"
        "x = ca.SX.sym('x')\n"
        "ca.nlpsol('s', 'ipopt', {'x': x, 'f': (x - 1) ** 2}, {'print_time': 0, 'ipopt.print_level': 5})(x0=0)\n"
        "from fittsctl.runs.provenance import solver_versions\n"
        "print('VERSIONS', json.dumps(solver_versions()))\n"
    )
    output = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=60).stdout
    banner = next(line for line in output.splitlines() if line.startswith("This is Ipopt version"))
    versions = json.loads(next(line for line in output.splitlines() if line.startswith("VERSIONS"))[len("VERSIONS "):])
    assert banner.startswith(f"This is Ipopt version {versions['ipopt_version']},")
    assert f"MUMPS {versions['mumps_version']}" in banner
