"""Loading, overriding and validating task and model configs; every bad input is one located error."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from fittsctl.config import TaskConfig, load_task
from fittsctl.errors import ConfigError
from tests.conftest import CONFIGS

MINIMAL = "model: {model}\nstart: {{hand: [0.0, 0.30]}}\ntarget: [0.0, 0.45]\nradius: 0.03\n"


def _task_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "task.yaml"
    path.write_text(text.format(model=CONFIGS / "model.yaml"))
    return path


def test_shipped_reach_config_is_the_paper_task(reach_task: TaskConfig):
    assert reach_task.target == (0.0, 0.45) and reach_task.radius == 0.03
    assert (reach_task.nodes, reach_task.k_u, reach_task.k_t) == (40, 1.0, 100.0)
    assert reach_task.motor_noise_std == 0.036 and reach_task.velocity_accuracy == 0.2
    assert reach_task.initial_covariance == (2e-4, 1e-4, 1e-7, 1e-7)
    assert reach_task.start_joints_rad == pytest.approx((0.4061, 2.1532), abs=1e-4)
    assert reach_task.model.muscles.max_isometric_force == pytest.approx([31.8 * f for f in (18, 14, 22, 12, 5, 10)])


def test_shipped_model_matches_the_published_parameters(reach_task: TaskConfig):
    published = yaml.safe_load((Path(__file__).parent / "data" / "model_parameters.yaml").read_text())
    published.pop("noise")
    assert reach_task.model.model_dump(mode="json", exclude={"description"}) == {
        key: value for key, value in published.items() if key != "description"
    }


def test_resolved_config_reproduces_the_task(tmp_path: Path, reach_task: TaskConfig):
    resolved = tmp_path / "config.yaml"
    resolved.write_text(reach_task.to_yaml())
    assert load_task(resolved) == reach_task


def test_dotted_overrides_reach_nested_keys_and_the_model(tmp_path: Path):
    task = load_task(
        _task_file(tmp_path, MINIMAL),
        overrides=["solver.max_iter=500", "radius=0.035", "model.skeleton.m1=1.5", "solver.ipopt.mu_strategy=adaptive"],
    )
    assert task.solver.max_iter == 500 and task.radius == 0.035
    assert task.model.skeleton.m1 == 1.5 and task.solver.ipopt == {"mu_strategy": "adaptive"}
    assert task.name == "task" and task.nodes == 40


def test_model_option_replaces_the_task_model(tmp_path: Path):
    model = yaml.safe_load((CONFIGS / "model.yaml").read_text())
    model["skeleton"]["l2"] = 0.35
    other = tmp_path / "longer-forearm.yaml"
    other.write_text(yaml.safe_dump(model))
    assert load_task(_task_file(tmp_path, MINIMAL), model_path=other).model.skeleton.l2 == 0.35


def test_joint_start(tmp_path: Path):
    text = MINIMAL.replace("{{hand: [0.0, 0.30]}}", "{{joints: [0.5, 2.0]}}")
    assert load_task(_task_file(tmp_path, text)).start_joints_rad == (0.5, 2.0)


BAD_TASKS = {
    "unknown key": (MINIMAL + "nodez: 40\n", "task.yaml:5: nodez: unknown key"),
    "wrong type": (MINIMAL.replace("0.03", "wide"), "task.yaml:4: radius: 'wide': Input should be a valid number"),
    "negative radius": (MINIMAL.replace("0.03", "-0.01"), "task.yaml:4: radius: -0.01: Input should be greater than 0"),
    "zero radius": (MINIMAL.replace("0.03", "0"), "radius: 0: Input should be greater than 0"),
    "missing key": (MINIMAL.replace("radius: 0.03\n", ""), "task.yaml: radius: required key is missing"),
    "out of reach": (MINIMAL.replace("[0.0, 0.45]", "[0.0, 0.70]"), "task.yaml:3: target: out of the arm's reach"),
    "start out of range": (
        MINIMAL.replace("{{hand: [0.0, 0.30]}}", "{{joints: [-0.2, 2.0]}}"),
        "task.yaml:2: start.joints: [-0.2, 2.0] is outside the joint range (0, pi)",
    ),
    "start hand needs negative shoulder": (
        MINIMAL.replace("[0.0, 0.30]", "[0.3, 0.05]"), "task.yaml:2: start.hand: (0.3, 0.05) m needs a shoulder angle"
    ),
    "two starts": (
        MINIMAL.replace("{{hand: [0.0, 0.30]}}", "{{hand: [0.0, 0.30], joints: [0.4, 2.1]}}"),
        "task.yaml:2: start: give exactly one of",
    ),
    "malformed yaml": (MINIMAL.replace("[0.0, 0.45]", "[0.0, 0.45"), "task.yaml:4: malformed YAML"),
    "not a mapping": ("- 1\n- 2\n", "task.yaml: must be a YAML mapping"),
    "missing model file": (MINIMAL.replace("{model}", "nowhere.yaml"), "task.yaml:1: model: "),
    "unknown linear solver": (MINIMAL + "solver: {{linear_solver: superlu}}\n", "task.yaml:5: solver.linear_solver: 'superlu'"),
    "too few nodes": (MINIMAL + "nodes: 1\n", "task.yaml:5: nodes: 1: Input should be greater than or equal to 2"),
    "unknown linearization": (MINIMAL + "noise_linearization: mean\n", "task.yaml:5: noise_linearization: 'mean'"),
}


@pytest.mark.parametrize("text, expected", BAD_TASKS.values(), ids=BAD_TASKS.keys())
def test_bad_task_is_one_located_error(tmp_path: Path, text: str, expected: str):
    with pytest.raises(ConfigError) as raised:
        load_task(_task_file(tmp_path, text))
    message = str(raised.value)
    assert expected in message and "\n" not in message


def test_missing_task_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="nothing.yaml: file not found"):
        load_task(tmp_path / "nothing.yaml")


def test_bad_model_value_names_the_model_file_and_line(tmp_path: Path):
    model = (CONFIGS / "model.yaml").read_text().replace("m2: 1.0", "m2: -1.0")
    (tmp_path / "model.yaml").write_text(model)
    line = next(i for i, text in enumerate(model.splitlines(), 1) if "m2: -1.0" in text)
    (tmp_path / "task.yaml").write_text(MINIMAL.format(model="model.yaml"))
    with pytest.raises(ConfigError, match=rf"model.yaml:{line}: skeleton.m2: -1.0: Input should be greater than 0"):
        load_task(tmp_path / "task.yaml")


@pytest.mark.parametrize(
    "override, expected",
    [
        ("solver.max_itr=3", "--set: solver.max_itr: no such key"),
        ("radius", "--set: 'radius' is not KEY=VALUE"),
        ("radius=-1", "--set: radius: -1: Input should be greater than 0"),
        ("target=[0, 0.9]", "--set: target: out of the arm's reach"),
        ("start.hand.x=1", "--set: start.hand.x: no such key"),
        ("model.skeleton.m9=1", "--set: model.skeleton.m9: no such key"),
    ],
)
def test_bad_override_is_one_error(tmp_path: Path, override: str, expected: str):
    with pytest.raises(ConfigError) as raised:
        load_task(_task_file(tmp_path, MINIMAL), overrides=[override])
    assert expected in str(raised.value)


def test_pi_bounds_are_exclusive_for_start_joints(tmp_path: Path):
    text = MINIMAL.replace("{{hand: [0.0, 0.30]}}", f"{{{{joints: [0.5, {math.pi}]}}}}")
    with pytest.raises(ConfigError, match="outside the joint range"):
        load_task(_task_file(tmp_path, text))
