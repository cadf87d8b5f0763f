"""Provenance: the root attributes that say what made a ``result.h5``, how and where.

Versions (fittsctl, CasADi, IPOPT and MUMPS as the loaded libraries report them, numpy, h5py, HDF5,
Python), the time, the command line, the host, the git commit of a fittsctl checkout and the SLURM
job. Each is read once per process and nothing here ever fails a run.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
import re
import shlex
import socket
import subprocess
import sys
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import casadi as ca
import h5py
import numpy as np

from fittsctl import __version__

SLURM_ATTRIBUTES = {"slurm_job_id": "SLURM_JOB_ID", "slurm_array_job_id": "SLURM_ARRAY_JOB_ID",
                    "slurm_array_task_id": "SLURM_ARRAY_TASK_ID"}
"""Root attributes of a file written inside a SLURM job, from the job's environment variables."""
GIT_TIMEOUT_S = 2.0


def provenance() -> dict[str, str | bool]:
    """Root attributes that say what made a file, how and where: versions (also of IPOPT and MUMPS), the command
    line, the host, the git commit of a fittsctl checkout and the SLURM job. Nothing here fails a run."""
    attributes: dict[str, str | bool] = {
        "fittsctl_version": __version__,
        "casadi_version": ca.__version__,
        **solver_versions(),
        "numpy_version": np.__version__,
        "h5py_version": h5py.__version__,
        "hdf5_version": h5py.version.hdf5_version,
        "python_version": platform.python_version(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": command_line(),
        "host": socket.gethostname(),
        **git_checkout(),
    }
    attributes.update({name: os.environ[variable] for name, variable in SLURM_ATTRIBUTES.items() if variable in os.environ})
    return attributes


def command_line() -> str:
    """This process's command line, shell-quoted, with the program reduced to its name (``python -m fittsctl``
    for a package run with ``-m``)."""
    if not sys.argv:
        return ""
    program = Path(sys.argv[0])
    words = ["python", "-m", program.parent.name] if program.name == "__main__.py" else [program.name]
    return shlex.join([*words, *sys.argv[1:]])


@functools.cache
def git_checkout() -> dict[str, str | bool]:
    """``git_commit`` and ``git_dirty`` (tracked files changed) of the git checkout the fittsctl package is
    imported from, by one ``git status`` per process; empty for an installed package, without git, or when git
    fails or takes longer than :data:`GIT_TIMEOUT_S`."""
    package = Path(__file__).resolve().parents[1]  # the fittsctl package
    if {"site-packages", "dist-packages"} & set(package.parts):
        return {}  # an installed copy: a checkout around the environment is not the code that runs
    environment = {key: value for key, value in os.environ.items() if key not in ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE")}
    environment["GIT_OPTIONAL_LOCKS"] = "0"  # never take the index lock of a checkout someone is working in
    try:
        status = subprocess.run(
            ["git", "-C", str(package), "status", "--porcelain=v2", "--branch", "--untracked-files=no"],
            capture_output=True, text=True, timeout=GIT_TIMEOUT_S, env=environment, check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return {}
    lines = status.stdout.splitlines()
    commit = next((line.split()[2] for line in lines if line.startswith("# branch.oid ")), None)
    if status.returncode != 0 or commit is None or not re.fullmatch(r"[0-9a-f]{40,64}", commit):
        return {}
    return {"git_commit": commit, "git_dirty": any(not line.startswith("#") for line in lines)}


@functools.cache
def solver_versions() -> dict[str, str]:
    """``ipopt_version`` and ``mumps_version`` as the libraries CasADi solves with report them (IPOPT's
    ``GetIpoptVersion``, MUMPS's ``MUMPS_SET_VERSION``), read once per process; "unknown" where they cannot be."""
    with_ipopt = _solver_libraries("ipopt")
    return {
        "ipopt_version": _first_version(with_ipopt, _ipopt_version),
        "mumps_version": _first_version(_solver_libraries("mumps") + with_ipopt, _mumps_version),
    }


def _solver_libraries(name: str) -> list[Path]:
    """Shared libraries named like ``name`` that this process has loaded (Linux) or CasADi ships, loaded ones
    first; CasADi's own plugins and IPOPT's sIPOPT are not them."""
    ca.has_nlpsol("ipopt")  # loads the plugin (once), and with it the IPOPT and MUMPS it was linked with
    try:
        loaded = [Path(line.split(maxsplit=5)[5]) for line in Path("/proc/self/maps").read_text().splitlines()
                  if len(line.split(maxsplit=5)) == 6]
    except OSError:
        loaded = []
    shipped = sorted(Path(ca.__file__).parent.iterdir())
    libraries = []
    for path in [*loaded, *shipped]:
        file_name = path.name.lower()
        if (name in file_name and "casadi" not in file_name and "sipopt" not in file_name and path not in libraries
                and re.search(r"\.(so(\.\d+)*|dylib|dll)$", file_name)):
            libraries.append(path)
    return libraries


def _first_version(libraries: list[Path], version_of: Callable[[ctypes.CDLL], str]) -> str:
    """The version the first of ``libraries`` that answers ``version_of`` gives, else "unknown"."""
    for path in libraries:
        try:
            version = version_of(ctypes.CDLL(str(path)))
        except (OSError, AttributeError, UnicodeDecodeError):
            continue
        if re.fullmatch(r"\d+(\.\d+)+", version):
            return version
    return "unknown"


def _ipopt_version(library: ctypes.CDLL) -> str:
    numbers = [ctypes.c_int(-1) for _ in range(3)]
    library.GetIpoptVersion(*(ctypes.byref(number) for number in numbers))
    return ".".join(str(number.value) for number in numbers)


def _mumps_version(library: ctypes.CDLL) -> str:
    """MUMPS's Fortran ``MUMPS_SET_VERSION(VERSION_STR)``: the string's length is the hidden last argument."""
    length = 30
    text = ctypes.create_string_buffer(b" " * length, length)
    set_version = library.mumps_set_version_
    set_version.argtypes, set_version.restype = [ctypes.c_char_p, ctypes.c_size_t], None
    set_version(text, length)
    return text.raw.decode("ascii").strip()
