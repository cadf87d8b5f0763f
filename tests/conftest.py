"""Shared fixtures: the shipped configs, one arm model, one plan NLP and one quick sweep per test session."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from fittsctl.config import SweepConfig, TaskConfig, load_sweep_config, load_task
from fittsctl.models.arm import ArmModel
from fittsctl.ocp.problem import ReachingProblem, problem_for
from fittsctl.runs.sweep import SweepRun, run_sweep
from fittsctl.runs.trials import Trial, enumerate_trials

# The NLP's derivatives run compiled as users' sweeps get them (solver.compile: auto), but at -O0, which
# compiles in seconds rather than half a minute, into this session's own cache (a cold cache, as on CI). A
# one-off plan compiles first too (no background compile, which would outlive a test and make its path depend
# on timing); tests/test_compilation.py turns the background compile on where it tests it.
os.environ["FITTSCTL_CFLAGS"] = "-O0"
os.environ["FITTSCTL_BACKGROUND_COMPILE"] = "0"
SESSION_CACHE = Path(tempfile.mkdtemp(prefix="fittsctl-test-cache-"))
os.environ["FITTSCTL_CACHE_DIR"] = str(SESSION_CACHE)


def pytest_unconfigure(config) -> None:
    shutil.rmtree(SESSION_CACHE, ignore_errors=True)


REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
DATA = Path(__file__).resolve().parent / "data"
QUICK = CONFIGS / "fitts-quick.yaml"


@pytest.fixture(scope="session")
def reach_task() -> TaskConfig:
    return load_task(CONFIGS / "reach.yaml")


@pytest.fixture(scope="session")
def arm(reach_task: TaskConfig) -> ArmModel:
    return ArmModel.build(reach_task.model)


@pytest.fixture(scope="session")
def problem(reach_task: TaskConfig) -> ReachingProblem:
    return problem_for(reach_task)


@dataclass(frozen=True)
class QuickSweep:
    """``configs/fitts-quick.yaml`` in both modes (4 plans, 4 MPC tasks of 2 repeats), run once on 2 workers."""

    out: Path
    sweep_file: Path
    sweep: SweepConfig
    trials: list[Trial]
    run: SweepRun
    progress: list[tuple[int, int, int]]

    @property
    def plan_folders(self) -> list[Path]:
        """The four plan trial folders (a plan-only view of the sweep)."""
        return sorted((self.out / "trials").glob("plan-*"))


@pytest.fixture(scope="session")
def quick_sweep(tmp_path_factory) -> QuickSweep:
    root = tmp_path_factory.mktemp("quick-sweep")
    data = yaml.safe_load(QUICK.read_text())
    data.update(model=str(CONFIGS / "model.yaml"), modes=["plan", "mpc"], mpc={"repeats": 2})
    sweep_file = root / "fitts-quick.yaml"
    sweep_file.write_text(yaml.safe_dump(data))
    sweep = load_sweep_config(sweep_file)
    trials = enumerate_trials(sweep, sweep_file)
    progress: list[tuple[int, int, int]] = []
    run = run_sweep(sweep, trials, root / "sweep", workers=2, on_progress=lambda state: progress.append((state.done, state.failed, state.total)))
    return QuickSweep(root / "sweep", sweep_file, sweep, trials, run, progress)


def parabola_peak(time: np.ndarray, speed: np.ndarray) -> tuple[float, float]:
    """(V_max, time of the peak) by hand: the vertex of the parabola (np.polyfit) through the largest speed
    sample and its two neighbours; at an end, that sample. An independent check of metrics.velocity_peak."""
    top = int(np.argmax(speed))
    if top in (0, len(speed) - 1):
        return float(speed[top]), float(time[top])
    a, b, c = np.polyfit(time[top - 1: top + 2], speed[top - 1: top + 2], 2)
    peak_time = -b / (2 * a)
    return float(np.polyval([a, b, c], peak_time)), float(peak_time)


def damage_sweep(sweep: Path) -> tuple[list[Path], list[Path]]:
    """Make three trials of a copy of the quick sweep incomplete: the first plan missing, the second ended by
    an exception (``error.json``), the third MPC task's ``summary.json`` corrupt. Returns (plans, mpc tasks)."""
    plans = sorted((sweep / "trials").glob("plan-*"))
    mpcs = sorted((sweep / "trials").glob("mpc-*"))
    (plans[0] / "result.h5").unlink()
    (plans[1] / "result.h5").unlink()
    (plans[1] / "error.json").write_text(json.dumps({"trial_id": plans[1].name, "error": "RuntimeError: boom", "traceback": ""}))
    (mpcs[2] / "summary.json").write_text("{")
    return plans, mpcs


@dataclass(frozen=True)
class FormulationSweep:
    """One reach (A = 15 cm, r = 3 cm) planned open-loop and with feedback (grid ``formulation``): the session's
    only feedback solve."""

    out: Path
    run: SweepRun

    def folder(self, formulation: str) -> Path:
        """The trial folder of one formulation."""
        return next(folder for folder in (self.out / "trials").iterdir() if f"formulation_{formulation}" in folder.name)


@pytest.fixture(scope="session")
def formulation_sweep(tmp_path_factory) -> FormulationSweep:
    root = tmp_path_factory.mktemp("formulation-sweep")
    data = yaml.safe_load(QUICK.read_text())
    data.update(name="formulations", model=str(CONFIGS / "model.yaml"), modes=["plan"],
                grid={"target": [[0.0, 0.45]], "radius": [0.03], "formulation": ["open-loop", "feedback"]})
    sweep_file = root / "formulations.yaml"
    sweep_file.write_text(yaml.safe_dump(data))
    sweep = load_sweep_config(sweep_file)
    run = run_sweep(sweep, enumerate_trials(sweep, sweep_file), root / "sweep", workers=2)
    return FormulationSweep(root / "sweep", run)


@dataclass(frozen=True)
class PlanningSweep:
    """``configs/fitts-quick.yaml`` (4 plans) with 4 random starts per task, run once on 2 workers."""

    out: Path
    sweep_file: Path
    run: SweepRun


PLANNING_STARTS = 4


@pytest.fixture(scope="session")
def planning_sweep(tmp_path_factory) -> PlanningSweep:
    root = tmp_path_factory.mktemp("planning-sweep")
    data = yaml.safe_load(QUICK.read_text())
    data.update(name="planning", model=str(CONFIGS / "model.yaml"))
    data["base"].update(planning={"starts": PLANNING_STARTS, "seed": 3})
    sweep_file = root / "planning.yaml"
    sweep_file.write_text(yaml.safe_dump(data))
    sweep = load_sweep_config(sweep_file)
    run = run_sweep(sweep, enumerate_trials(sweep, sweep_file), root / "sweep", workers=2)
    return PlanningSweep(root / "sweep", sweep_file, run)


def make_claim(claims: Path, name: str, host: str, pid: int, age_s: float = 0.0) -> Path:
    """A claim folder ``claims/name`` of process ``pid`` on ``host``, its heartbeat ``age_s`` seconds old."""
    path = claims / name
    path.mkdir(parents=True)
    (path / "owner.json").write_text(json.dumps({"host": host, "pid": pid, "claimed": time.time() - age_s}))
    os.utime(path, (time.time() - age_s, time.time() - age_s))
    return path


def ended_pid() -> int:
    """The pid of a process that has ended (on this host, nothing runs under it)."""
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


SLOW_PLAN = ["--set", "nodes=120", "--set", "initial_guess.state=hold", "--set", "initial_guess.duration_s=0.8",
             "--set", "solver.constr_mult_init_max=1000"]
"""Overrides that make the example plan a solve of several seconds (to interrupt it inside IPOPT)."""


def start_slow_plan(out: Path, *overrides: str) -> subprocess.Popen:
    """``fittsctl plan`` of :data:`SLOW_PLAN` into ``out``, returned once it is inside IPOPT (stderr piped)."""
    process = subprocess.Popen([sys.executable, "-m", "fittsctl", "plan", str(CONFIGS / "reach.yaml"), *SLOW_PLAN, *overrides,
                                "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / ".fittsctl.json").exists():
        time.sleep(0.05)
    time.sleep(2.0)  # inside IPOPT by now
    return process
