"""The trials of a sweep: the grid's Cartesian product, validated, with safe ids, seeds and shards.

Trials are enumerated in a fixed order (modes, then the grid's keys in file order, the last varying
fastest) with readable ids such as ``plan-0003-target_0_0.38-radius_0.03``. An id is built from a safe
character set and capped in length (a hash of the full label keeps a shortened one unique and
deterministic), so no grid value can make a path outside the sweep folder.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fittsctl.config import SweepConfig, TaskConfig, apply_overrides, validate_trial
from fittsctl.errors import ConfigError
from fittsctl.runs.outputs import CSV_SIGNIFICANT_DIGITS

MAX_TRIALS = 100_000
"""Trials a sweep may have (modes x grid points): more is refused before anything is enumerated."""
MAX_TRIAL_ID_CHARS = 160
"""Longest trial id (a folder name; file systems allow 255 bytes)."""
_UNSAFE = re.compile(r"[^A-Za-z0-9.+-]")
_WHOLE_NUMBER = re.compile(r"[0-9]{1,9}")
"""An ASCII whole number of at most 9 digits (``str.isdigit`` also takes other scripts' digits)."""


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
    """A grid value as id text: only ``[A-Za-z0-9.+-_]``."""
    if isinstance(value, dict):
        return "_".join(f"{_label(key)}_{_label(item)}" for key, item in value.items())
    if isinstance(value, (list, tuple)):
        return "_".join(_label(item) for item in value)
    if isinstance(value, float):
        return f"{value:g}"
    return _UNSAFE.sub("_", str(value))


def trial_id(mode: str, index: int, values: dict[str, Any]) -> str:
    """``MODE-INDEX-KEY_VALUE-...``; capped at :data:`MAX_TRIAL_ID_CHARS` with a hash of the whole label."""
    label = "-".join(f"{_label(key)}_{_label(value)}" for key, value in values.items())
    text = f"{_label(mode)}-{index:04d}-{label}"
    if len(text) <= MAX_TRIAL_ID_CHARS:
        return text
    digest = hashlib.sha256(text.encode()).hexdigest()[:10]
    return f"{text[:MAX_TRIAL_ID_CHARS - len(digest) - 1]}-{digest}"


def trial_seed(sweep_seed: int, index: int) -> int:
    """The noise seed of trial ``index``: independent streams per trial, reproducible from the sweep seed."""
    return int(np.random.SeedSequence([sweep_seed, index]).generate_state(1)[0])


def enumerate_trials(sweep: SweepConfig, sweep_path: Path) -> list[Trial]:
    """Every trial of ``sweep``, validated: an invalid value is a :class:`ConfigError` naming the trial.
    A sweep of more than :data:`MAX_TRIALS` trials is refused before any is made."""
    keys = list(sweep.grid)
    count = len(sweep.modes) * math.prod(len(sweep.grid[key]) for key in keys)
    if count > MAX_TRIALS:
        raise ConfigError(sweep_path, f"{count} trials ({len(sweep.modes)} modes x the grid); at most {MAX_TRIALS}", key="grid")
    combinations = [dict(zip(keys, values)) for values in itertools.product(*(sweep.grid[key] for key in keys))]
    # the validated model is shared by every trial, unless the grid varies one of its numbers
    model = sweep.model.model_dump(mode="json") if any(key.split(".")[0] == "model" for key in keys) else sweep.model
    trials = []
    for mode in sweep.modes:
        for values in combinations:
            index = len(trials)
            name = trial_id(mode, index, values)
            data = copy.deepcopy(sweep.base)
            data.update(name=name, model=copy.deepcopy(model) if isinstance(model, dict) else model,
                        mpc=sweep.mpc.model_copy(update={"seed": trial_seed(sweep.mpc.seed, index)}))
            apply_overrides(data, [(tuple(key.split(".")), copy.deepcopy(value)) for key, value in values.items()])
            trials.append(Trial(index, name, mode, values, _with_planning_seed(validate_trial(sweep_path, data, name, keys), index)))
    _refuse_equal_values(trials, keys, sweep_path)
    return trials


def _refuse_equal_values(trials: list[Trial], keys: list[str], sweep_path: Path) -> None:
    """Refuse two values of a grid key that differ as written but are one value once validated and rounded to
    the :data:`~fittsctl.runs.outputs.CSV_SIGNIFICANT_DIGITS` digits the outputs keep (``1``, ``1.0`` and ``"1"``;
    ``0.030000000000000001`` and ``0.03``; ``[0, 0.40]`` and ``[0.0, 0.4]``): their trials would be one task
    under two ids, and one point counted twice by a fit."""
    for key in keys:
        written: dict[str, str] = {}
        for trial in trials:
            validated = repr(_rounded(_field(trial.task, key)))
            text = json.dumps(trial.values[key], default=str)
            first = written.setdefault(validated, text)
            if first != text:
                raise ConfigError(sweep_path, f"{first} and {text} are one value once read ({validated}); give each value once",
                                  key=f"grid.{key}")


def _rounded(value: Any) -> Any:
    """``value`` with every number as a float rounded to :data:`~fittsctl.runs.outputs.CSV_SIGNIFICANT_DIGITS` significant
    digits (an IPOPT option given as ``1`` and as ``1.0`` is one setting)."""
    if isinstance(value, float):
        rounded = float(f"{value:.{CSV_SIGNIFICANT_DIGITS}g}")
        return int(rounded) if rounded.is_integer() and abs(rounded) < 2**53 else rounded
    if isinstance(value, (list, tuple)):
        return tuple(_rounded(item) for item in value)
    if isinstance(value, dict):
        return {name: _rounded(item) for name, item in value.items()}
    return value


def _field(task: TaskConfig, key: str) -> Any:
    """The validated value of the dotted task key ``key``."""
    value: Any = task
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else getattr(value, part)
    return value.model_dump() if hasattr(value, "model_dump") else value


def _with_planning_seed(task: TaskConfig, index: int) -> TaskConfig:
    """Trial ``index``'s random first guesses come from a seed derived from ``planning.seed`` and the index,
    as its MPC noise does (a single guess, ``starts: 1``, draws nothing and keeps ``planning.seed`` as given)."""
    if task.planning.starts == 1:
        return task
    return task.model_copy(update={"planning": task.planning.model_copy(update={"seed": trial_seed(task.planning.seed, index)})})


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> ``(I, N)`` with ``0 <= I < N``."""
    match = re.fullmatch(r"\s*([0-9]{1,9})\s*/\s*([0-9]{1,9})\s*", text)
    if not match or int(match[2]) < 1 or int(match[1]) >= int(match[2]):
        raise ConfigError("--shard", f"{text!r} is not I/N with 0 <= I < N")
    return int(match[1]), int(match[2])


def default_shard(environ: dict[str, str] = os.environ) -> tuple[int, int]:
    """The shard of a SLURM array task: its position ``(SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN) /
    SLURM_ARRAY_TASK_STEP`` among ``SLURM_ARRAY_TASK_COUNT`` tasks; without those variables the whole sweep."""
    present = [name for name in ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT") if name in environ]
    if not present:
        return 0, 1
    if len(present) == 1:
        missing = "SLURM_ARRAY_TASK_COUNT" if present == ["SLURM_ARRAY_TASK_ID"] else "SLURM_ARRAY_TASK_ID"
        raise ConfigError("environment", f"{present[0]} is set but {missing} is not; pass --shard I/N")
    names = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_STEP")
    defaults = {"SLURM_ARRAY_TASK_MIN": "0", "SLURM_ARRAY_TASK_STEP": "1"}
    values = {name: environ.get(name, defaults.get(name, "")) for name in names}
    if not all(_WHOLE_NUMBER.fullmatch(value) for value in values.values()) or int(values["SLURM_ARRAY_TASK_STEP"]) < 1:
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
    if _WHOLE_NUMBER.fullmatch(environ.get("SLURM_CPUS_PER_TASK", "")):
        return max(1, int(environ["SLURM_CPUS_PER_TASK"]))
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def select_shard(trials: list[Trial], shard: tuple[int, int]) -> list[Trial]:
    index, count = shard
    return [trial for trial in trials if trial.index % count == index]
