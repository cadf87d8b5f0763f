"""The ``sweep`` stage: the Cartesian product of a grid of task values, run as ordinary run folders.

Trials are enumerated in a fixed order (modes, then the grid's keys in file order, the last varying
fastest) with readable ids such as ``plan-0003-target_0_0.38-radius_0.03``. Each trial is one run
folder under ``DIR/trials/``; a complete one is skipped, so an interrupted sweep resumes where it
stopped. ``--shard I/N`` runs the trials with ``index % N == I``; shards share ``DIR`` without
sharing a result file (each rewrites ``sweep.yaml`` and ``index.csv`` atomically). Trials run in worker processes (CasADi/IPOPT are not thread-safe), each of which
builds its NLP once. ``DIR/index.csv`` is rebuilt from the run folders after every run.
"""

from __future__ import annotations

import copy
import csv
import io
import itertools
import json
import math
import os
import re
import shutil
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from fittsctl.config import SweepConfig, TaskConfig, apply_overrides, validate_trial
from fittsctl.errors import ConfigError
from fittsctl.mpc import run_mpc
from fittsctl.plan import run_plan
from fittsctl.storage import (
    MpcSummary,
    is_complete,
    mpc_run_complete,
    read_error,
    read_result_attributes,
    write_error,
    write_text_atomic,
)

TRIALS_DIR = "trials"
SWEEP_FILE = "sweep.yaml"
INDEX_FILE = "index.csv"
SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class Trial:
    """One grid point in one mode."""

    index: int
    trial_id: str
    mode: str
    values: dict[str, Any]
    """Grid key -> this trial's value."""
    task: TaskConfig = field(repr=False)


def _label(value: Any) -> str:
    if isinstance(value, dict):
        return "_".join(f"{key}_{_label(item)}" for key, item in value.items())
    if isinstance(value, (list, tuple)):
        return "_".join(_label(item) for item in value)
    if isinstance(value, float):
        return f"{value:g}"
    return re.sub(r"[^A-Za-z0-9.+-]", "_", str(value))


def trial_seed(sweep_seed: int, index: int) -> int:
    """The noise seed of trial ``index``: independent streams per trial, reproducible from the sweep seed."""
    return int(np.random.SeedSequence([sweep_seed, index]).generate_state(1)[0])


def enumerate_trials(sweep: SweepConfig, sweep_path: Path) -> list[Trial]:
    """Every trial of ``sweep``, validated: an invalid value is a :class:`ConfigError` naming the trial."""
    keys = list(sweep.grid)
    combinations = [dict(zip(keys, values)) for values in itertools.product(*(sweep.grid[key] for key in keys))]
    model = sweep.model.model_dump(mode="json")
    trials = []
    for mode in sweep.modes:
        for values in combinations:
            index = len(trials)
            trial_id = f"{mode}-{index:04d}-" + "-".join(f"{key}_{_label(value)}" for key, value in values.items())
            data = copy.deepcopy(sweep.base)
            data.update(name=trial_id, model=model, mpc={**sweep.mpc.model_dump(), "seed": trial_seed(sweep.mpc.seed, index)})
            apply_overrides(data, [(tuple(key.split(".")), copy.deepcopy(value)) for key, value in values.items()])
            trials.append(Trial(index, trial_id, mode, values, validate_trial(sweep_path, data, trial_id, keys)))
    return trials


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> ``(I, N)`` with ``0 <= I < N``."""
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not match or int(match[2]) < 1 or int(match[1]) >= int(match[2]):
        raise ConfigError("--shard", f"{text!r} is not I/N with 0 <= I < N")
    return int(match[1]), int(match[2])


def default_shard(environ: dict[str, str] = os.environ) -> tuple[int, int]:
    """The shard of a SLURM array task: its position ``(SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN) /
    SLURM_ARRAY_TASK_STEP`` among ``SLURM_ARRAY_TASK_COUNT`` tasks; without those variables the whole sweep."""
    if "SLURM_ARRAY_TASK_ID" not in environ or "SLURM_ARRAY_TASK_COUNT" not in environ:
        return 0, 1
    names = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_STEP")
    defaults = {"SLURM_ARRAY_TASK_MIN": "0", "SLURM_ARRAY_TASK_STEP": "1"}
    values = {name: environ.get(name, defaults.get(name, "")) for name in names}
    if not all(value.isdigit() for value in values.values()) or int(values["SLURM_ARRAY_TASK_STEP"]) < 1:
        shown = ", ".join(f"{name}={value!r}" for name, value in values.items())
        raise ConfigError("environment", f"SLURM array variables are not whole numbers: {shown}")
    offset = int(values["SLURM_ARRAY_TASK_ID"]) - int(values["SLURM_ARRAY_TASK_MIN"])
    index, count = offset // int(values["SLURM_ARRAY_TASK_STEP"]), int(values["SLURM_ARRAY_TASK_COUNT"])
    if offset % int(values["SLURM_ARRAY_TASK_STEP"]) or not 0 <= index < count:
        shown = ", ".join(f"{name}={value}" for name, value in values.items())
        raise ConfigError("environment", f"this SLURM array task is not one of {count} evenly spaced tasks ({shown}); pass --shard I/N")
    return index, count


def default_workers(environ: dict[str, str] = os.environ) -> int:
    """``SLURM_CPUS_PER_TASK`` when set, else the CPUs this process may run on."""
    if environ.get("SLURM_CPUS_PER_TASK", "").isdigit():
        return max(1, int(environ["SLURM_CPUS_PER_TASK"]))
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def select_shard(trials: list[Trial], shard: tuple[int, int]) -> list[Trial]:
    index, count = shard
    return [trial for trial in trials if trial.index % count == index]


def trial_folder(out_dir: Path, trial: Trial) -> Path:
    return out_dir / TRIALS_DIR / trial.trial_id


def trial_complete(folder: Path, trial: Trial) -> bool:
    """A plan trial is complete when its ``result.h5`` is; an mpc trial when its summary and every
    repeat's ``result.h5`` are."""
    if trial.mode == "plan":
        return is_complete(folder)
    return mpc_run_complete(folder, trial.task.mpc.first_repeat, trial.task.mpc.repeats)


@dataclass(frozen=True)
class TrialOutcome:
    trial_id: str
    success: bool
    status: str
    wall_time_s: float
    error: str | None = None


def run_trial(trial: Trial, folder: Path) -> TrialOutcome:
    """Run one trial into ``folder`` (replacing whatever incomplete run is there). Never raises: an
    exception becomes a recorded ``error.json`` and an outcome with ``error`` set."""
    started = time.perf_counter()
    if folder.exists():
        shutil.rmtree(folder)
    try:
        if trial.mode == "plan":
            run = run_plan(trial.task, folder)
            success, status = run.solution.success, run.solution.return_status
        else:
            run = run_mpc(trial.task, folder)
            success = run.reached
            status = f"{run.summary.reached}/{run.summary.repeats} reached"
        return TrialOutcome(trial.trial_id, success, status, time.perf_counter() - started)
    except Exception as error:  # noqa: BLE001 - a trial's failure must never end the sweep
        message = f"{type(error).__name__}: {error}".strip().splitlines()[0]
        folder.mkdir(parents=True, exist_ok=True)
        write_error(folder, trial.trial_id, message, traceback.format_exc())
        return TrialOutcome(trial.trial_id, False, "error", time.perf_counter() - started, message)


def prepare_sweep_folder(out_dir: Path, sweep: SweepConfig, trials: list[Trial], force: bool) -> None:
    """Create ``out_dir`` and write ``sweep.yaml``. A folder holding a different sweep is refused, or with
    ``force`` taken over: the trial folders that are not trials of the new sweep are removed."""
    resolved = sweep.to_yaml()
    existing = out_dir / SWEEP_FILE
    try:
        (out_dir / TRIALS_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError("--out", f"cannot create {out_dir}: {error.strerror}") from None
    if not os.access(out_dir, os.W_OK) or not os.access(out_dir / TRIALS_DIR, os.W_OK):
        raise ConfigError("--out", f"{out_dir} is not writable")
    if existing.is_file() and existing.read_text() != resolved:
        if not force:
            raise ConfigError("--out", f"{out_dir} holds a different sweep (its sweep.yaml differs); use another --out or --force")
        current = {trial.trial_id for trial in trials}
        for folder in (out_dir / TRIALS_DIR).iterdir():
            if folder.name not in current:
                shutil.rmtree(folder)
    if not existing.is_file() or existing.read_text() != resolved:
        write_text_atomic(existing, resolved)


@dataclass
class SweepRun:
    """What one ``run_sweep`` call did."""

    out_dir: Path
    total: int
    shard: tuple[int, int]
    selected: int
    skipped: int
    outcomes: list[TrialOutcome]
    failed_complete: int
    wall_time_s: float

    @property
    def failed(self) -> int:
        """Selected trials whose recorded result is a failure (run now or skipped as complete)."""
        return sum(not outcome.success for outcome in self.outcomes) + self.failed_complete

    def summary(self) -> dict:
        return {
            "out": str(self.out_dir),
            "index": str(self.out_dir / INDEX_FILE),
            "trials": self.total,
            "shard": f"{self.shard[0]}/{self.shard[1]}",
            "selected": self.selected,
            "skipped_complete": self.skipped,
            "ran": len(self.outcomes),
            "succeeded": sum(outcome.success for outcome in self.outcomes),
            "failed": self.failed,
            "errors": [{"trial_id": o.trial_id, "error": o.error} for o in self.outcomes if o.error],
            "wall_time_s": self.wall_time_s,
        }


def run_sweep(
    sweep: SweepConfig,
    trials: list[Trial],
    out_dir: Path,
    workers: int,
    shard: tuple[int, int] = (0, 1),
    force: bool = False,
    on_progress: Callable[[int, int, int], None] | None = None,
) -> SweepRun:
    """Run the shard's incomplete trials (all of them with ``force``) on ``workers`` processes.

    ``on_progress(done, failed, total)`` is called as trials finish. The index is rebuilt at the end,
    also after Ctrl-C (the interrupted trials are then simply incomplete).
    """
    started = time.perf_counter()
    prepare_sweep_folder(out_dir, sweep, trials, force)
    selected = select_shard(trials, shard)
    pending = [trial for trial in selected if force or not trial_complete(trial_folder(out_dir, trial), trial)]
    pending_ids = {trial.trial_id for trial in pending}
    complete = [trial for trial in selected if trial.trial_id not in pending_ids]
    failed_complete = sum(not _recorded_success(trial_folder(out_dir, trial), trial) for trial in complete)
    outcomes: list[TrialOutcome] = []

    def report(outcome: TrialOutcome) -> None:
        outcomes.append(outcome)
        if on_progress:
            on_progress(len(complete) + len(outcomes), failed_complete + sum(not o.success for o in outcomes), len(selected))

    if on_progress:
        on_progress(len(complete), failed_complete, len(selected))
    try:
        if workers <= 1 or len(pending) <= 1:
            for trial in pending:
                report(run_trial(trial, trial_folder(out_dir, trial)))
        else:
            _run_parallel(pending, out_dir, workers, report)
    finally:
        write_index(out_dir, trials)
    return SweepRun(out_dir, len(trials), shard, len(selected), len(complete), outcomes, failed_complete,
                    time.perf_counter() - started)


def _run_parallel(pending: list[Trial], out_dir: Path, workers: int, report: Callable[[TrialOutcome], None]) -> None:
    saved = {key: os.environ.get(key) for key in SINGLE_THREADED}
    os.environ.update(SINGLE_THREADED)  # inherited by the worker processes before they import numpy
    pool = ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=get_context("spawn"))
    try:
        futures = [pool.submit(run_trial, trial, trial_folder(out_dir, trial)) for trial in pending]
        for future in as_completed(futures):
            report(future.result())
        pool.shutdown()
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _recorded_success(folder: Path, trial: Trial) -> bool:
    if trial.mode == "plan":
        return read_result_attributes(folder).success
    return MpcSummary.read(folder).success


INDEX_COLUMNS = [
    "index", "trial_id", "mode", "state", "success", "status", "duration_s",
    "iterations", "solve_time_s", "wall_time_s", "repeats_reached", "path",
]


def _index_row(out_dir: Path, trial: Trial) -> dict:
    folder = trial_folder(out_dir, trial)
    row = {"index": trial.index, "trial_id": trial.trial_id, "mode": trial.mode, "path": str(folder.relative_to(out_dir))}
    row.update({key: json.dumps(value) if not isinstance(value, (int, float)) else value for key, value in trial.values.items()})
    if trial_complete(folder, trial):
        row["state"] = "complete"
        if trial.mode == "plan":
            result = read_result_attributes(folder)
            row.update(
                success=result.success, status=result.status, duration_s=result.duration,
                iterations=result.iterations, solve_time_s=result.solve_time_s, wall_time_s=result.wall_time_s,
            )
        else:
            summary = MpcSummary.read(folder)
            repeats = summary.per_repeat
            row.update(
                success=summary.success,
                status="; ".join(sorted({entry.status for entry in repeats})),
                duration_s=summary.duration["mean"] if summary.duration else math.nan,
                iterations=sum(entry.iterations for entry in repeats),
                solve_time_s=sum(entry.solve_time_s for entry in repeats),
                wall_time_s=summary.wall_time_s,
                repeats_reached=summary.reached,
            )
    elif (error := read_error(folder)) is not None:
        row.update(state="error", success=False, status=error)
    else:
        row["state"] = "missing"
    return row


def write_index(out_dir: Path, trials: list[Trial]) -> Path:
    """Rebuild ``index.csv`` from the run folders: one row per trial, complete or not."""
    grid_keys = list(trials[0].values) if trials else []
    columns = INDEX_COLUMNS[:3] + grid_keys + INDEX_COLUMNS[3:]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    for trial in trials:
        writer.writerow(_index_row(out_dir, trial))
    path = out_dir / INDEX_FILE
    write_text_atomic(path, buffer.getvalue())
    return path
