"""Trial ids and folders from arbitrary grid values (property-based): always a plain, capped name inside
the sweep folder, and a sweep over such values is listed or refused with one line, never a traceback."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.runs.outputs import subfolder
from fittsctl.runs.trials import MAX_TRIAL_ID_CHARS, trial_id
from tests.conftest import QUICK

scalars = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=40)
grid_values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=20), inner, max_size=4), max_leaves=12
)


@settings(max_examples=400, deadline=None, database=None)
@given(mode=st.sampled_from(["plan", "mpc"]), index=st.integers(0, 10**6),
       values=st.dictionaries(st.text(min_size=1, max_size=30), grid_values, min_size=1, max_size=4))
def test_a_trial_id_is_a_plain_capped_deterministic_name_inside_the_trials_folder(mode, index, values, tmp_path_factory):
    name = trial_id(mode, index, values)
    assert name == trial_id(mode, index, values)
    assert re.fullmatch(r"[A-Za-z0-9._+-]+", name) and len(name) <= MAX_TRIAL_ID_CHARS
    assert name.startswith(f"{mode}-{index:04d}-")
    trials = tmp_path_factory.getbasetemp() / "trials"
    assert subfolder(trials, name).resolve().parent == trials.resolve()


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["radius", "target", "solver.ipopt", "k_u", "initial_guess", "nodes", "mpc", "unknown"]),
       values=st.lists(grid_values | st.floats(0.001, 0.1), min_size=1, max_size=3))
def test_any_grid_is_listed_or_refused_with_one_line(key, values, tmp_path: Path):
    data = yaml.safe_load(QUICK.read_text())
    data["model"] = str(QUICK.parent / "model.yaml")
    data["base"].update(target=[0.0, 0.4], radius=0.03)
    data["grid"] = {key: values}
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(data))
    result = CliRunner().invoke(app, ["sweep", str(sweep), "--list", "--out", str(tmp_path / "out")])
    assert result.exit_code in (0, 2), result.output
    assert "Traceback" not in result.output
    if result.exit_code == 2:
        assert len(result.stderr.strip().splitlines()) == 1
    else:
        for line in result.stdout.split():
            assert re.fullmatch(r"[A-Za-z0-9._+-]+", line) and len(line) <= MAX_TRIAL_ID_CHARS


@pytest.mark.parametrize(
    "key, values, first, second",
    [
        ("nodes", [40, 40.0], "40", "40.0"),
        ("k_t", ["100", 100], '"100"', "100"),
        ("radius", [0.02, 0.020000000000001], "0.02", "0.020000000000001"),
        ("start.hand", [[0, 0.3], [0.0, 0.30]], "[0, 0.3]", "[0.0, 0.3]"),
        ("solver.ipopt", [{"bound_push": 1}, {"bound_push": 1.0}], '{"bound_push": 1}', '{"bound_push": 1.0}'),
    ],
)
def test_grid_values_that_are_one_value_once_read_are_refused(tmp_path: Path, key, values, first, second):
    data = yaml.safe_load(QUICK.read_text())
    data["model"] = str(QUICK.parent / "model.yaml")
    data["base"].update(target=[0.0, 0.45], radius=0.03)
    data["grid"] = {"target": [[0.0, 0.45], [0.0, 0.5]], key: values}
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(data))
    result = CliRunner().invoke(app, ["sweep", str(sweep), "--list"])
    assert result.exit_code == 2, result.output
    assert f"{sweep}: grid.{key}: {first} and {second} are one value once read" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_grid_values_that_differ_in_the_twelfth_digit_are_two_trials(tmp_path: Path):
    data = yaml.safe_load(QUICK.read_text())
    data["model"] = str(QUICK.parent / "model.yaml")
    data["base"].update(target=[0.0, 0.45])
    data["grid"] = {"radius": [0.02, 0.0200000000001], "planning.seed": [2**60, 2**60 + 1]}
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(data))
    result = CliRunner().invoke(app, ["sweep", str(sweep), "--list"])
    assert result.exit_code == 0 and len(result.stdout.split()) == len(data["modes"]) * 4, result.output
