"""A model as a folder of saved CasADi functions (``kind: casadi``, fittsctl/model_folder.py), written by a plain
CasADi script (examples/models/write_two_joint_model.py: 2 joints, 4 muscles, not the built-in arm): its plans
against the saved functions evaluated directly, its posture against the closed-form two-link inverse
kinematics, MPC, a sweep over one of its parameters with the fit, ``fittsctl model check`` and bad folders."""

from __future__ import annotations

import csv
import importlib.util
import math
import shutil
from pathlib import Path

import casadi as ca
import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.kinematics import two_link_inverse_kinematics
from fittsctl.models.arm import model_structure
from fittsctl.runs.stages import run_mpc, run_plan
from fittsctl.runs.storage import read_run
from tests.conftest import REPO

runner = CliRunner()
_spec = importlib.util.spec_from_file_location("write_two_joint_model", REPO / "examples" / "models" / "write_two_joint_model.py")
writer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(writer)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return writer.write(tmp_path_factory.mktemp("two-joint") / "arm").parent


def _task_file(folder: Path, path: Path, **changes) -> Path:
    task = {"name": "reach4", "model": str(folder / "model.yaml"), "start": {"hand": [0.0, 0.30]}, "target": [0.0, 0.45],
            "radius": 0.03, "nodes": 20, "solver": {"compile": "never"}, **changes}
    path.write_text(yaml.safe_dump(task))
    return path


@pytest.fixture(scope="module")
def plan_run(folder: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plan") / "run"
    assert run_plan(load_task(_task_file(folder, out.parent / "reach.yaml")), out).solution.success
    return out


def _saved(folder: Path, role: str):
    """The saved function of ``role`` loaded by CasADi alone, evaluated at its leading inputs and the example's
    parameter values by name."""
    function = ca.Function.load(str(folder / f"{role}.casadi"))

    def evaluate(*leading) -> np.ndarray:
        named = [writer.PARAMETERS[name] for name in function.name_in()[len(leading):]]
        return np.array(function(*leading, *named)).ravel()

    return evaluate


def test_the_start_posture_is_the_two_link_inverse_kinematics(folder: Path, tmp_path: Path):
    task = load_task(_task_file(folder, tmp_path / "reach.yaml"))
    parameters = writer.PARAMETERS
    expected = two_link_inverse_kinematics(parameters["l1"], parameters["l2"], (0.0, 0.30))
    np.testing.assert_allclose(task.start_joints_rad, expected, atol=1e-8)
    assert task.model.layout.muscle_names == tuple(writer.MUSCLES) and task.model.layout.n_states == 4


def test_the_plan_follows_the_saved_dynamics_and_ends_in_the_target(folder: Path, plan_run: Path):
    run = read_run(plan_run / "result.h5")
    plan = run.trajectory
    dynamics, hand = _saved(folder, "dynamics"), _saved(folder, "hand_position")
    dt = np.diff(plan.time)
    rates = np.array([dynamics(x, u) for x, u in zip(plan.state, plan.activation)])
    residual = plan.state[1:] - plan.state[:-1] - dt[:, None] / 2 * (rates[1:] + rates[:-1])
    assert np.max(np.abs(residual)) < 1e-6
    by_function = np.array([hand(x[:2]) for x in plan.state])
    np.testing.assert_allclose(plan.hand_position, by_function, atol=1e-12)
    assert math.dist(plan.hand_position[-1], (0.0, 0.45)) < 0.03
    with h5py.File(plan_run / "result.h5") as result:
        assert [name.decode() for name in result["muscle"][:]] == writer.MUSCLES


def test_mpc_reaches_the_target(folder: Path, tmp_path: Path):
    task = load_task(_task_file(folder, tmp_path / "reach.yaml", mpc={"repeats": 1}))
    assert run_mpc(task, tmp_path / "mpc").result.repeats[0].reached


def test_a_sweep_over_a_parameter_shares_one_nlp_and_each_trial_is_the_plan_of_its_value(folder: Path, tmp_path: Path):
    """2 targets x 2 values of ``model.parameters.m2``, planned and executed by MPC, then fitted; each plan equals
    the plan of a model folder whose model.yaml holds that value, and both values build the same NLP."""
    values = [1.0, 1.3]
    sweep = {"name": "m2", "model": str(folder / "model.yaml"), "modes": ["plan", "mpc"], "mpc": {"repeats": 1},
             "base": {"start": {"hand": [0.0, 0.30]}, "radius": 0.03, "nodes": 20, "solver": {"compile": "never"}},
             "grid": {"target": [[0.0, 0.40], [0.0, 0.50]], "model.parameters.m2": values}}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(sweep))
    result = runner.invoke(app, ["sweep", str(tmp_path / "sweep.yaml"), "--out", str(tmp_path / "out"), "-q"])
    assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["fit", str(tmp_path / "out"), "--out", str(tmp_path / "fit.json")]).exit_code == 0
    with (tmp_path / "out" / "index.csv").open() as index:
        rows = list(csv.DictReader(index))
    assert len(rows) == 8 and all(row["success"] == "True" for row in rows)
    swept = {float(row["model.parameters.m2"]): float(row["duration_s"]) for row in rows
             if row["mode"] == "plan" and float(row["target_y_m"]) == 0.40}
    structures = set()
    for value in values:
        copy = tmp_path / f"arm-{value}"
        shutil.copytree(folder, copy)
        model = yaml.safe_load((copy / "model.yaml").read_text())
        model["parameters"]["m2"] = value
        (copy / "model.yaml").write_text(yaml.safe_dump(model))
        task = load_task(_task_file(copy, tmp_path / f"reach-{value}.yaml", target=[0.0, 0.40]))
        structures.add(model_structure(task.model))
        assert run_plan(task, tmp_path / f"plan-{value}").solution.duration == pytest.approx(swept[value], rel=1e-9)
    assert len(structures) == 1
    assert swept[values[0]] != pytest.approx(swept[values[1]], rel=1e-6)  # the value reached the dynamics


def test_model_check_reports_the_model(folder: Path):
    result = runner.invoke(app, ["model", "check", str(folder)])
    assert result.exit_code == 0, result.output
    assert "shoulder_flexor, shoulder_extensor, elbow_flexor, elbow_extensor" in result.output
    assert "held at rest: yes" in result.output and "hand at q = 0: (0.63, 0) m" in result.output


def _broken_copy(folder: Path, tmp_path: Path, damage) -> Path:
    copy = tmp_path / "broken"
    shutil.copytree(folder, copy)
    damage(copy)
    return copy


def _save_wrong_size(copy: Path) -> None:
    x = ca.SX.sym("x", 3)
    ca.Function("dynamics", [x, ca.SX.sym("u", 4)], [x], ["x", "u"], ["xdot"]).save(str(copy / "dynamics.casadi"))


def _save_a_parameter_vector(copy: Path) -> None:
    x, u, p = ca.SX.sym("x", 4), ca.SX.sym("u", 4), ca.SX.sym("p", len(writer.PARAMETERS))
    ca.Function("dynamics", [x, u, p], [x * p[0]], ["x", "u", "p"], ["xdot"]).save(str(copy / "dynamics.casadi"))


def _change_the_recorded_hash(copy: Path) -> None:
    model = yaml.safe_load((copy / "model.yaml").read_text())
    model["function_sha256"] = {"dynamics": "0" * 64}
    (copy / "model.yaml").write_text(yaml.safe_dump(model))


@pytest.mark.parametrize("damage, expected", [
    (lambda copy: (copy / "hand_position.casadi").unlink(), "functions.hand_position: {folder}/hand_position.casadi: file not found"),
    (lambda copy: (copy / "dynamics.casadi").write_text("not a function"), "functions.dynamics: {folder}/dynamics.casadi: not a function saved"),
    (_save_wrong_size, "functions.dynamics: {folder}/dynamics.casadi: takes x (3 x 1), u (4 x 1); this model needs x (4 x 1), u (4 x 1), then"),
    (_save_a_parameter_vector, "functions.dynamics: {folder}/dynamics.casadi: input 'p' is no parameter of model.yaml"),
    (_change_the_recorded_hash, "function_sha256.dynamics: {folder}/dynamics.casadi has changed since the model was written"),
])
def test_a_folder_that_cannot_be_used_is_one_line_naming_the_file_and_exit_2(folder: Path, tmp_path: Path, damage, expected):
    copy = _broken_copy(folder, tmp_path, damage)
    for command in (["model", "check", str(copy)], ["plan", str(_task_file(copy, tmp_path / "reach.yaml")), "--out", str(tmp_path / "run")]):
        result = runner.invoke(app, command)
        assert result.exit_code == 2, result.output
        assert expected.format(folder=copy) in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "run").exists()


def test_without_segment_points_the_arm_is_not_drawn(folder: Path, tmp_path: Path):
    def drop_points(copy: Path) -> None:
        model = yaml.safe_load((copy / "model.yaml").read_text())
        del model["functions"]["segment_points"]
        (copy / "model.yaml").write_text(yaml.safe_dump(model))

    copy = _broken_copy(folder, tmp_path, drop_points)
    checked = runner.invoke(app, ["model", "check", str(copy)])
    assert checked.exit_code == 0 and "limit: no segment points" in checked.output
    run = tmp_path / "run"
    assert runner.invoke(app, ["plan", str(_task_file(copy, tmp_path / "reach.yaml")), "--out", str(run), "-q"]).exit_code == 0
    animated = runner.invoke(app, ["animate", str(run), "--out", str(tmp_path / "a.gif")])
    assert animated.exit_code == 2 and "its model has no segment points" in animated.stderr
    assert not (tmp_path / "a.gif").exists()


def test_noise_inside_the_dynamics_is_the_same_model_as_noise_on_the_controls(folder: Path, plan_run: Path, tmp_path: Path):
    """``motor_noise: in-dynamics``: f takes w itself; the same u (1 + w) written inside f plans the same reach,
    covariances included, as fittsctl's own wrapping."""
    def noise_inside(copy: Path) -> None:
        original = ca.Function.load(str(copy / "dynamics.casadi"))
        x, u, w = ca.SX.sym("x", 4), ca.SX.sym("u", 4), ca.SX.sym("w", 4)
        names = original.name_in()[2:]
        parameters = [ca.SX.sym(name) for name in names]
        ca.Function("dynamics", [x, u, w, *parameters], [original(x, u + u * w, *parameters)], ["x", "u", "w", *names],
                    ["xdot"]).save(str(copy / "dynamics.casadi"))
        model = yaml.safe_load((copy / "model.yaml").read_text())
        (copy / "model.yaml").write_text(yaml.safe_dump({**model, "motor_noise": "in-dynamics"}))

    copy = _broken_copy(folder, tmp_path, noise_inside)
    run = run_plan(load_task(_task_file(copy, tmp_path / "reach.yaml")), tmp_path / "run")
    reference = read_run(plan_run / "result.h5").trajectory
    np.testing.assert_allclose(run.solution.duration, reference.time[-1], rtol=1e-9)
    np.testing.assert_allclose(run.solution.covariance, reference.covariance, rtol=1e-6, atol=1e-12)
