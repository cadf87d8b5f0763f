"""Property-based tests of the config readers: any file, any ``--set``, gives a valid config or one ConfigError line.

Random YAML documents (random nested mappings, lists and scalars rendered by ``yaml.safe_dump``, and the
shipped configs with random values put at random keys), random bytes and random text are fed as task,
model and sweep files; never may any other exception, or a message of more than one line, come out.
"""

from __future__ import annotations

import copy
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_sweep_config, load_task
from fittsctl.errors import ConfigError
from tests.conftest import CONFIGS, QUICK

# generated cases by the thousand: seconds each, so run with the long tests
pytestmark = pytest.mark.slow

set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "fittsctl-hypothesis")  # its caches, not in the repository
EXAMPLES = settings(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
"""Shared settings: no deadline (a first call builds caches), no example database."""


def examples(count: int) -> settings:
    """The shared settings with ``count`` examples (sized so that this file runs in about 30 s)."""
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
