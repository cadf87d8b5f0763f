"""Run folders: ``config.yaml`` (the resolved config) and ``result.h5``, both written atomically.

A file is written under a temporary name in its final folder, flushed to disk and renamed into
place, so an interrupted run never leaves a half-written file; a ``result.h5`` that exists is complete.
The layout is public and documented in ``docs/FORMAT.md``.
"""

from __future__ import annotations

import os
import platform
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import casadi as ca
import h5py
import numpy as np

from fittsctl import __version__
from fittsctl.config import ConfigError
from fittsctl.model import STATE_NAMES, STATE_UNITS

RESULT_FILE = "result.h5"
CONFIG_FILE = "config.yaml"
SUMMARY_FILE = "summary.json"
ERROR_FILE = "error.json"
REPEAT_PREFIX = "repeat-"
AXIS_NAMES = ("x", "y")


def _file_mode() -> int:
    """The mode an ordinary new file gets under this process's umask (mkstemp would make it 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


FILE_MODE = _file_mode()


def prepare_run_folder(path: Path, force: bool) -> None:
    """Create ``path`` for a new run; refuse a non-empty folder unless ``force``, which removes what an
    earlier run wrote there (result, config, summary, repeat folders, temporary files) and nothing else."""
    if path.exists() and not path.is_dir():
        raise ConfigError("--out", f"{path} exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        if not force:
            raise ConfigError("--out", f"{path} exists and is not empty; pass --force to overwrite it")
        clear_run_outputs(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError("--out", f"cannot create {path}: {error.strerror}") from None
    if not os.access(path, os.W_OK):
        raise ConfigError("--out", f"{path} is not writable")


def clear_run_outputs(path: Path) -> None:
    """Remove the files and repeat folders a fittsctl run writes in ``path``, so none of them outlives a rerun."""
    for entry in path.iterdir():
        if entry.is_dir() and entry.name.startswith(REPEAT_PREFIX):
            shutil.rmtree(entry)
        elif entry.name in (RESULT_FILE, CONFIG_FILE, SUMMARY_FILE, ERROR_FILE) or (
            entry.name.startswith(".") and entry.name.endswith(".tmp")
        ):
            entry.unlink()


@contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """A temporary path beside ``final``; renamed onto ``final`` only if the block succeeds."""
    handle, temporary = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(handle)
    temporary_path = Path(temporary)
    temporary_path.chmod(FILE_MODE)
    try:
        yield temporary_path
        with open(temporary_path, "rb+") as written:
            os.fsync(written.fileno())
        os.replace(temporary_path, final)
    finally:
        temporary_path.unlink(missing_ok=True)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(text)


def write_result(path: Path, fill: Callable[[h5py.File], None]) -> None:
    """Write ``result.h5`` at ``path`` atomically; ``fill`` writes the contents into the open file."""
    with atomic_path(path) as temporary:
        with h5py.File(temporary, "w", track_order=True) as result:
            fill(result)


def update_result(path: Path, change: Callable[[h5py.File], None]) -> None:
    """Change an existing ``result.h5`` atomically: a copy beside it is changed, then renamed over it."""
    with atomic_path(path) as temporary:
        shutil.copyfile(path, temporary)
        with h5py.File(temporary, "r+") as result:
            change(result)


def write_run_folder(folder: Path, config_text: str, attributes: dict, fill: Callable[[h5py.File], None]) -> None:
    """``config.yaml`` and ``result.h5`` of one run: provenance, ``attributes`` and the resolved config as
    root attributes, then ``fill`` writes the groups and datasets."""
    write_text_atomic(folder / CONFIG_FILE, config_text)

    def fill_result(result: h5py.File) -> None:
        result.attrs.update(provenance())
        result.attrs.update(attributes)
        result.attrs["config"] = config_text
        fill(result)

    write_result(folder / RESULT_FILE, fill_result)


def provenance() -> dict[str, str]:
    """Root attributes that say what made a file."""
    return {
        "fittsctl_version": __version__,
        "casadi_version": ca.__version__,
        "numpy_version": np.__version__,
        "h5py_version": h5py.__version__,
        "hdf5_version": h5py.version.hdf5_version,
        "python_version": platform.python_version(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def dimension_scale(group: h5py.Group, name: str, values, units: str | None = None) -> h5py.Dataset:
    data = np.asarray(values)
    if data.dtype.kind == "U":
        data = data.astype(h5py.string_dtype())
    scale = group.create_dataset(name, data=data)
    if units is not None:
        scale.attrs["units"] = units
    scale.make_scale(name)
    return scale


def write_dataset(group: h5py.Group, name: str, data, units: str, dims: list[h5py.Dataset], description: str):
    dataset = group.create_dataset(name, data=np.asarray(data, dtype=float))
    dataset.attrs["units"] = units
    dataset.attrs["description"] = description
    for axis, scale in enumerate(dims):
        dataset.dims[axis].attach_scale(scale)
    return dataset


def write_trajectory(
    group: h5py.Group,
    time: np.ndarray,
    state: np.ndarray,
    activation: np.ndarray,
    hand_position: np.ndarray,
    hand_velocity: np.ndarray,
    muscle_names: tuple[str, ...],
    covariance: np.ndarray | None = None,
    hand_position_covariance: np.ndarray | None = None,
) -> None:
    """The trajectory datasets of FORMAT.md into ``group``, each with units and named dimensions."""
    time_scale = dimension_scale(group, "time", time, "s")
    state_scale = dimension_scale(group, "state_variable", list(STATE_NAMES))
    muscle_scale = dimension_scale(group, "muscle", list(muscle_names))
    state_units = ", ".join(STATE_UNITS)
    write_dataset(group, "state", state, state_units, [time_scale, state_scale], "joint angles and velocities")
    write_dataset(group, "activation", activation, "1", [time_scale, muscle_scale], "muscle activations u")
    hand = group.create_group("hand")
    axis_scale = dimension_scale(hand, "axis", list(AXIS_NAMES))
    write_dataset(hand, "position", hand_position, "m", [time_scale, axis_scale], "hand position p(q)")
    write_dataset(hand, "velocity", hand_velocity, "m/s", [time_scale, axis_scale], "hand velocity J(q) dq")
    if covariance is not None:
        row, column = dimension_scale(group, "state_row", list(STATE_NAMES)), dimension_scale(group, "state_column", list(STATE_NAMES))
        write_dataset(
            group, "covariance", covariance, "rad^2, rad^2/s, (rad/s)^2 by entry",
            [time_scale, row, column], "state covariance P from the propagation",
        )
    if hand_position_covariance is not None:
        row, column = dimension_scale(hand, "axis_row", list(AXIS_NAMES)), dimension_scale(hand, "axis_column", list(AXIS_NAMES))
        write_dataset(
            hand, "position_covariance", hand_position_covariance, "m^2",
            [time_scale, row, column], "hand position covariance H P H^T",
        )


def is_complete(run_folder: Path) -> bool:
    """Whether ``run_folder`` holds a readable ``result.h5`` (atomic writes make existence nearly enough)."""
    try:
        with h5py.File(run_folder / RESULT_FILE, "r") as result:
            return "success" in result.attrs
    except (OSError, KeyError):
        return False


class RunFormatError(ValueError):
    """A file that is not a complete fittsctl ``result.h5``."""


@dataclass(frozen=True)
class Trajectory:
    """The trajectory datasets of one group of a ``result.h5`` (K nodes)."""

    time: np.ndarray
    state: np.ndarray
    activation: np.ndarray
    hand_position: np.ndarray
    hand_velocity: np.ndarray
    covariance: np.ndarray | None
    hand_position_covariance: np.ndarray | None
    attrs: dict


@dataclass(frozen=True)
class RunData:
    """One ``result.h5`` as arrays: the root trajectory (planned or executed) and, for mpc, its plans."""

    path: Path
    mode: str
    attrs: dict
    task: dict
    muscle_names: list[str]
    trajectory: Trajectory
    plans: list[Trajectory]
    check_noise: dict | None
    """The ``/check_noise`` group (its attributes and arrays) if ``fittsctl check-noise`` ran, else None."""


def _trajectory(group: h5py.Group) -> Trajectory:
    def optional(name: str):
        return group[name][:] if name in group else None

    return Trajectory(
        time=group["time"][:], state=group["state"][:], activation=group["activation"][:],
        hand_position=group["hand/position"][:], hand_velocity=group["hand/velocity"][:],
        covariance=optional("covariance"), hand_position_covariance=optional("hand/position_covariance"),
        attrs=dict(group.attrs),
    )


def load_run(path: Path, with_plans: bool = False) -> RunData:
    """Read ``path`` (a ``result.h5``); with ``with_plans`` also every plan of an mpc run."""
    try:
        with h5py.File(path, "r") as result:
            attrs = dict(result.attrs)
            if "fittsctl_version" not in attrs or "mode" not in attrs:
                raise RunFormatError(f"{path}: not a fittsctl result (no fittsctl_version/mode attributes)")
            plans = [_trajectory(result["plans"][name]) for name in sorted(result["plans"])] if with_plans and "plans" in result else []
            check = None
            if "check_noise" in result:
                group = result["check_noise"]
                check = {**group.attrs, **{name: group[name][:] for name in group}}
            return RunData(
                path=path, mode=str(attrs["mode"]), attrs=attrs, task=dict(result["task"].attrs),
                muscle_names=[name.decode() if isinstance(name, bytes) else str(name) for name in result["muscle"][:]],
                trajectory=_trajectory(result), plans=plans, check_noise=check,
            )
    except RunFormatError:
        raise
    except (OSError, KeyError, ValueError) as error:
        raise RunFormatError(f"{path}: corrupt or incomplete result.h5 ({type(error).__name__}: {error})") from None
