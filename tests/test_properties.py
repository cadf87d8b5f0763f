"""Property-based tests of the readers: any config file, any ``--set``, gives a valid config or one ConfigError line;
any edit of a valid ``result.h5`` gives its RunData or one RunFormatError line.

Random YAML documents (random nested mappings, lists and scalars rendered by ``yaml.safe_dump``, and the
shipped configs with random values put at random keys), random bytes and random text are fed as task,
model and sweep files; valid results are edited at random (datasets and attributes replaced, links made
soft, external or repeated, data moved to other files); never may any other exception, or a message of
more than one line, come out.
"""

from __future__ import annotations

import copy
import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir
from typer.testing import CliRunner

from fittsctl.analysis.noise_check import check_noise, store_noise_check
from fittsctl.cli import app
from fittsctl.config import load_sweep_config, load_task
from fittsctl.errors import ConfigError, RunFormatError
from fittsctl.runs.stages import run_mpc, run_plan
from fittsctl.runs.storage import RunData, read_run
from tests.conftest import CONFIGS, QUICK

# generated cases by the thousand: seconds each, so run with the long tests
pytestmark = pytest.mark.slow

set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "fittsctl-hypothesis")  # its caches, not in the repository
EXAMPLES = settings(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
"""Shared settings: no deadline (a first call builds caches), no example database."""


def examples(count: int) -> settings:
    """The shared settings with ``count`` examples (sized so that each test runs in at most about 30 s)."""
    return settings(EXAMPLES, max_examples=count)


REACH = yaml.safe_load((CONFIGS / "reach.yaml").read_text()) | {"model": str(CONFIGS / "model.yaml")}
MODEL = yaml.safe_load((CONFIGS / "model.yaml").read_text())
SWEEP = yaml.safe_load(QUICK.read_text()) | {"model": str(CONFIGS / "model.yaml"), "mpc": {"repeats": 1}}
DELETE = object()
"""A mutation's value that removes the key instead."""

SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=12),
    st.sampled_from([0, 1, 2, -1, 0.03, 0.45, 1e-300, 1e300, 2**31, 2**63, 2**64, "plan", "mpc", "mumps", ""]),
)
KEYS = st.one_of(st.text(max_size=10), st.integers(), st.booleans(), st.none(), st.floats(allow_nan=False))
VALUES = st.recursive(
    SCALARS, lambda children: st.lists(children, max_size=4) | st.dictionaries(KEYS, children, max_size=4), max_leaves=12
)
"""Any value ``yaml.safe_dump`` can write."""
YAML_SYNTAX = st.text(alphabet="{}[]:,-?&*!|>'\"%@`#<=~.\\ \t\n\r abcxyz019eE+_\x00\x85\u2028\ufeff", max_size=80)
"""Text close to YAML syntax: flow collections, anchors, tags, indentation, odd line breaks, a NUL."""
RAW_BYTES = st.binary(max_size=200) | st.sampled_from([b"\xef\xbb\xbf", b"\xff\xfe", b"a: \x80\n", b"\x00" * 10])


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path of mapping keys in ``data`` (not into lists)."""
    found = []
    if isinstance(data, dict):
        for key, value in data.items():
            found.append(prefix + (key,))
            found += _paths(value, prefix + (key,))
    return found


def _mutated(base: dict, extra_paths: list[tuple]) -> st.SearchStrategy[dict]:
    """``base`` with random values put at (or removed from) random existing and made-up key paths."""
    paths = st.sampled_from(_paths(base) + extra_paths) | st.lists(KEYS, min_size=1, max_size=3).map(tuple)
    changes = st.lists(st.tuples(paths, VALUES | st.just(DELETE)), min_size=1, max_size=3)
    return changes.map(lambda pairs: _applied(base, pairs))


def _applied(base: dict, changes: list[tuple[tuple, Any]]) -> dict:
    """A copy of ``base`` with each ``(path, value)`` set (sections made as needed), or removed for DELETE."""
    data = copy.deepcopy(base)
    for path, value in changes:
        section = data
        for part in path[:-1]:
            if not isinstance(section.get(part), dict):
                section[part] = {}
            section = section[part]
        if value is DELETE:
            section.pop(path[-1], None)
        else:
            section[path[-1]] = value
    return data


def _dumped(data: Any) -> bytes:
    """``data`` as the bytes of a YAML file."""
    return yaml.safe_dump(data, allow_unicode=True).encode()


TASK_FILES = st.one_of(
    _mutated(REACH, [("solver", "ipopt", "mu_strategy"), ("mpc", "first_repeat"), ("start", "joints")]).map(_dumped),
    VALUES.map(_dumped), YAML_SYNTAX.map(str.encode), st.text(max_size=200).map(str.encode), RAW_BYTES,
)
MODEL_FILES = st.one_of(_mutated(MODEL, []).map(_dumped), VALUES.map(_dumped), YAML_SYNTAX.map(str.encode), RAW_BYTES)
SWEEP_FILES = st.one_of(
    _mutated(SWEEP, [("grid", "solver.max_iter"), ("grid", "nodes"), ("base", "radius"), ("mpc", "seed")]).map(_dumped),
    VALUES.map(_dumped), YAML_SYNTAX.map(str.encode), RAW_BYTES,
)
TASK_KEYS = sorted({".".join(map(str, path)) for path in _paths(REACH) + [("model",) + path for path in _paths(MODEL)]})
OVERRIDE_VALUES = VALUES.map(lambda value: yaml.safe_dump(value, default_flow_style=True)) | YAML_SYNTAX | st.text(max_size=20)
TASK_KEY_OVERRIDES = st.builds(lambda key, value: f"{key}={value}", st.sampled_from(TASK_KEYS), OVERRIDE_VALUES)
"""``KEY=VALUE`` with a real key (nested ones and the model's included) and any value."""
ANY_OVERRIDES = st.builds(lambda key, value: f"{key}={value}", st.text(max_size=12), OVERRIDE_VALUES) | st.text(max_size=30)
OVERRIDE_LISTS = st.lists(TASK_KEY_OVERRIDES, min_size=1, max_size=2) | st.lists(ANY_OVERRIDES | TASK_KEY_OVERRIDES, min_size=1, max_size=3)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("properties")


def _valid_or_one_line_error(load: Callable[[], Any]) -> Any:
    """What ``load()`` returns, or None after a ConfigError of one line; any other exception fails the test."""
    try:
        return load()
    except ConfigError as error:
        message = str(error)
        assert len(message.splitlines()) == 1 and "\n" not in message, message
        return None


@examples(600)
@given(task=TASK_FILES)
def test_any_task_file(folder: Path, task: bytes):
    path = folder / "task.yaml"
    path.write_bytes(task)
    config = _valid_or_one_line_error(lambda: load_task(path))
    if config is not None:  # a valid task resolves to a config file that reads back as the same task
        path.write_text(config.to_yaml())
        assert load_task(path) == config


@examples(400)
@given(model=MODEL_FILES)
def test_any_model_file(folder: Path, model: bytes):
    (folder / "model.yaml").write_bytes(model)
    task = folder / "task-with-model.yaml"
    task.write_text(yaml.safe_dump(REACH | {"model": "model.yaml"}))
    _valid_or_one_line_error(lambda: load_task(task))
    _valid_or_one_line_error(lambda: load_task(CONFIGS / "reach.yaml", model_path=folder / "model.yaml"))


@examples(500)
@given(sweep=SWEEP_FILES)
def test_any_sweep_file(folder: Path, sweep: bytes):
    path = folder / "sweep.yaml"
    path.write_bytes(sweep)
    _valid_or_one_line_error(lambda: load_sweep_config(path))


@examples(800)
@given(overrides=OVERRIDE_LISTS)
def test_any_override(overrides: list[str]):
    _valid_or_one_line_error(lambda: load_task(CONFIGS / "reach.yaml", overrides=overrides))


@examples(250)
@given(sweep=SWEEP_FILES)
def test_any_sweep_file_through_the_cli(folder: Path, sweep: bytes):
    path = folder / "cli-sweep.yaml"
    path.write_bytes(sweep)
    result = CliRunner().invoke(app, ["sweep", str(path), "--list", "--out", str(folder / "out")])
    assert result.exit_code in (0, 2), (result.exit_code, result.exception, result.output)
    assert "Traceback" not in result.output
    if result.exit_code == 2:
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr


# --- the result.h5 reader --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def valid_results(tmp_path_factory) -> dict[str, Path]:
    """Two valid results, made once: a plan with two starts and a noise check, and an MPC repeat with the EKF
    (between them every group the reader reads)."""
    folder = tmp_path_factory.mktemp("valid-results")
    plan = folder / "plan"
    run_plan(load_task(CONFIGS / "reach.yaml", None, ["nodes=12", "planning.starts=2"]), plan)
    store_noise_check(plan, check_noise(plan, samples=20, seed=0))
    run_mpc(load_task(CONFIGS / "reach.yaml", None, ["nodes=12", "mpc.repeats=1", "mpc.estimator=ekf"]), folder / "mpc")
    return {"plan": plan / "result.h5", "mpc": folder / "mpc" / "repeat-000" / "result.h5"}


def _links(result: h5py.File) -> list[str]:
    """The path of every link in ``result``, parents before children."""
    found: list[str] = []
    result.visit_links(found.append)
    return found


OTHER_DTYPES = [
    np.int64, np.int8, np.bool_, np.float32, np.complex128, np.dtype("S4"), h5py.string_dtype(), np.dtype("(2,)f8"),
    np.dtype([("a", "f8"), ("b", "i4")]), h5py.enum_dtype({"a": 0, "b": 1}, basetype="i1"), h5py.vlen_dtype(np.float64),
    np.dtype("V8"),
]
"""Element types to replace a dataset's with: numbers of other kinds, strings, arrays, compounds, enums, vlen, opaque."""
SHAPES = st.one_of(
    st.lists(st.integers(0, 50), max_size=3).map(tuple),
    st.tuples(st.sampled_from([10**6 + 1, 10**7, 10**11, 2**40]), st.sampled_from([(), (2,), (4,), (4, 4), (6, 4)])).map(
        lambda pair: (pair[0], *pair[1])),
)
"""Shapes to declare: small ones of any rank, and huge first dimensions (declared, chunked, nothing written)."""
ATTRIBUTE_NAMES = ["mode", "config", "fittsctl_version", "success", "status", "duration", "reached", "end_error",
                   "selected", "start_state", "target", "initial_covariance", "start_time", "samples", "description"]
ATTRIBUTE_VALUES = st.one_of(
    st.integers(-2**63, 2**63 - 1), st.floats(), st.text(max_size=30), st.binary(max_size=10).map(np.bytes_), st.booleans(),
    st.sampled_from(["plan", "mpc", "", "name: x\n", "{a: [", "plan\n", "*x"]),
    st.tuples(st.lists(st.integers(0, 5), max_size=3), st.sampled_from([float, int, bool])).map(
        lambda pair: np.zeros(pair[0], dtype=pair[1])),
    st.just(h5py.Empty("f8")), st.just(np.zeros((), dtype=[("a", "f8")])), st.just(np.zeros(100_000)),
    st.just(np.array(["a", "b"], dtype=h5py.string_dtype())),
)
"""Attribute values of wrong types and shapes (and some right ones), among them an empty and a compound one."""


def _data(dtype, shape: tuple) -> np.ndarray:
    """Values of ``dtype`` and ``shape`` to write."""
    if h5py.check_string_dtype(np.dtype(dtype)) is not None:
        return np.full(shape, "1.0", dtype=object)
    if h5py.check_vlen_dtype(np.dtype(dtype)) is not None:
        data = np.empty(shape, dtype=object)
        for index in np.ndindex(*shape):
            data[index] = np.arange(2.0)
        return data
    return np.zeros(shape, dtype=dtype)


def _new_dataset(parent: h5py.Group, name: str, dtype, shape: tuple, write: bool) -> None:
    """A dataset ``name`` of ``dtype`` and ``shape`` in ``parent``, its values written unless ``write`` is false or it
    is huge."""
    if math.prod(shape) > 10**5 or not write:  # declared only: chunked where huge, nothing written
        chunks = tuple(min(max(length, 1), 1024) for length in shape) or None
        parent.create_dataset(name, shape=shape, dtype=dtype, chunks=chunks if math.prod(shape) > 10**5 else None)
    else:
        parent.create_dataset(name, data=_data(dtype, shape), dtype=dtype)


def _mutate(result: h5py.File, folder: Path, links: list[str], draw: Callable) -> str:
    """One random hostile edit of ``result`` at one of ``links`` (``draw``: hypothesis' interactive draw); returns its kind."""
    path = draw(st.sampled_from(links))
    parent_path, _, name = path.rpartition("/")
    parent = result[parent_path or "/"]
    if not isinstance(parent, h5py.Group):
        return "edit impossible"
    old = parent.get(name)
    shape = old.shape if isinstance(old, h5py.Dataset) and old.shape is not None else (3,)
    kind = draw(st.sampled_from(["delete", "dtype", "shape", "declared only", "soft link", "soft link loop", "external link",
                                 "group", "named datatype", "hard link", "external storage", "virtual", "attribute", "config"]))
    if kind == "config":  # another stored config: any task file, or this one with a key added
        added = st.builds(lambda key, value: str(result.attrs["config"]) + _dumped({key: value}).decode(), KEYS, VALUES)
        result.attrs["config"] = draw(TASK_FILES.map(lambda raw: raw.decode("utf-8", "replace")) | added)
        return kind
    if kind == "attribute":
        target = old if old is not None and draw(st.booleans()) else result
        attribute = draw(st.sampled_from(ATTRIBUTE_NAMES + list(target.attrs)))
        if draw(st.integers(0, 5)) == 0:
            target.attrs.pop(attribute, None)
        else:
            target.attrs[attribute] = draw(ATTRIBUTE_VALUES)
        return kind
    if name in parent:
        del parent[name]
    if kind == "dtype":
        _new_dataset(parent, name, draw(st.sampled_from(OTHER_DTYPES)), shape, write=True)
    elif kind == "shape":
        _new_dataset(parent, name, float, draw(SHAPES), write=True)
    elif kind == "declared only":
        _new_dataset(parent, name, float, shape, write=False)
    elif kind == "soft link":
        parent[name] = h5py.SoftLink(draw(st.sampled_from([*links, path, "/nowhere", "/" + name])))
    elif kind == "soft link loop":
        parent[name] = h5py.SoftLink(path + "_loop")
        result[path + "_loop"] = h5py.SoftLink(path)
    elif kind == "external link":
        target_file = draw(st.sampled_from(["other.h5", "text.txt", "missing.h5"]))
        parent[name] = h5py.ExternalLink(str(folder / target_file), draw(st.sampled_from([path, "/", "/nowhere"])))
    elif kind == "group":
        parent.create_group(name)
    elif kind == "named datatype":
        parent[name] = np.dtype("f8")
    elif kind == "hard link":
        parent[name] = result[draw(st.sampled_from([link for link in links if link != path] or ["/"]))]
    elif kind == "external storage":
        raw = folder / draw(st.sampled_from(["raw.bin", "short.bin"]))
        parent.create_dataset(name, shape=shape, dtype=float, external=[(str(raw), 0, h5py.h5f.UNLIMITED)])
    elif kind == "virtual":
        layout = h5py.VirtualLayout(shape=shape, dtype=float)
        layout[...] = h5py.VirtualSource(str(folder / draw(st.sampled_from(["other.h5", "missing.h5"]))), path, shape=shape)
        parent.create_virtual_dataset(name, layout)
    return kind


@examples(900)
@given(data=st.data())
def test_any_mutated_result(folder: Path, valid_results: dict[str, Path], data):
    """A valid result.h5 with up to three hostile edits (another dtype or shape, deleted, a soft or external link, a
    loop, a group, a second hard link, external or virtual storage, a declared-only size, attributes of wrong types,
    another stored config) reads as a RunData or raises one line of RunFormatError naming the file: never any other
    exception."""
    mode = data.draw(st.sampled_from(sorted(valid_results)))
    path = folder / "result.h5"
    shutil.copy(valid_results[mode], path)
    shutil.copy(valid_results[mode], folder / "other.h5")
    (folder / "text.txt").write_text("plain text, not HDF5\n")
    (folder / "raw.bin").write_bytes(bytes(8 * 50 * 16 * 16))
    (folder / "short.bin").write_bytes(bytes(8))
    with h5py.File(path, "r+") as result:
        links = _links(result)
        for _ in range(data.draw(st.integers(1, 3))):
            try:
                event(_mutate(result, folder, links, data.draw))
            except (KeyError, ValueError, TypeError, OSError, RuntimeError):
                event("edit impossible")  # on a part an earlier edit removed or made unreachable
    try:
        run = read_run(path, with_plans=True, with_starts=True)
    except RunFormatError as error:
        message = str(error)
        assert "\n" not in message and message.startswith(f"{path}: "), message
        event("refused")
    else:
        assert isinstance(run, RunData)
        event("read")
