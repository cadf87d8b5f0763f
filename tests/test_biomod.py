"""``fittsctl model import-biomod`` (fittsctl/models/biomod.py): examples/models/arm2d.bioMod imported and planned,
the plan checked against biorbd's own forward dynamics and marker evaluated directly (not through the saved
files). These need the ``biorbd`` extra, which CI installs in a second environment (``make test-biorbd``);
without it only the install hint is tested."""

from __future__ import annotations

import hashlib
import importlib.util
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.runs.stages import run_plan
from fittsctl.runs.storage import read_run
from tests.conftest import REPO

runner = CliRunner()
ARM2D = REPO / "examples" / "models" / "arm2d.bioMod"
IMPORTED = REPO / "examples" / "models" / "arm2d"
"""The import of ARM2D, in the repository so that examples/models/reach-biomod.yaml runs without biorbd."""
HAS_BIORBD = importlib.util.find_spec("biorbd_casadi") is not None
needs_biorbd = pytest.mark.skipif(not HAS_BIORBD, reason="the biorbd extra is not installed (make test-biorbd installs it)")


@pytest.mark.skipif(HAS_BIORBD, reason="biorbd is installed here")
def test_without_the_extra_the_import_says_how_to_install_it(tmp_path: Path):
    result = runner.invoke(app, ["model", "import-biomod", str(ARM2D), "--hand-marker", "hand", "--out", str(tmp_path / "arm")])
    assert result.exit_code == 2 and 'pip install "fittsctl[biorbd]"' in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "arm").exists()


def test_the_imported_example_plans_without_biorbd(tmp_path: Path):
    """The folder biorbd-casadi's CasADi (3.8.1) saved loads and plans on this environment's CasADi."""
    task = load_task(REPO / "examples" / "models" / "reach-biomod.yaml", overrides=["nodes=20", "solver.compile=never"])
    assert task.model.layout.n_muscles == 6 and task.model.source.sha256 == hashlib.sha256(ARM2D.read_bytes()).hexdigest()
    assert run_plan(task, tmp_path / "run").solution.success
    plan = read_run(tmp_path / "run" / "result.h5").trajectory
    hand = ca.Function.load(str(IMPORTED / "hand_position.casadi"))
    np.testing.assert_allclose(plan.hand_position, [np.array(hand(x[:2])).ravel() for x in plan.state], atol=1e-12)
    assert math.dist(plan.hand_position[-1], (0.0, 0.45)) < 0.03


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("biomod") / "arm2d"
    result = runner.invoke(app, ["model", "import-biomod", str(ARM2D), "--hand-marker", "hand", "--out", str(folder)])
    assert result.exit_code == 0, result.output
    return folder


@needs_biorbd
def test_the_imported_folder_has_the_files_names_and_ranges(imported: Path):
    model = yaml.safe_load((imported / "model.yaml").read_text())
    assert model["muscles"]["names"] == ["brachialis", "lateral_triceps", "anterior_deltoid", "posterior_deltoid",
                                         "biceps_short", "triceps_long"]
    assert model["joints"]["names"] == ["upper_arm", "forearm"] and model["joints"]["upper_rad"] == pytest.approx([3.1416, 3.1416])
    assert set(model["function_sha256"]) == {"dynamics", "hand_position", "segment_points"}
    assert runner.invoke(app, ["model", "check", str(imported)]).exit_code == 0
    # the folder in the repository is this import of this file
    assert yaml.safe_load((IMPORTED / "model.yaml").read_text()) == model


@needs_biorbd
def test_a_plan_of_the_imported_arm_follows_biorbds_own_dynamics(imported: Path, tmp_path: Path):
    import biorbd_casadi as biorbd

    task = {"name": "reach-biomod", "model": str(imported / "model.yaml"), "start": {"hand": [0.0, 0.30]}, "target": [0.0, 0.45],
            "radius": 0.03, "nodes": 20, "solver": {"compile": "never"}}
    (tmp_path / "reach.yaml").write_text(yaml.safe_dump(task))
    assert run_plan(load_task(tmp_path / "reach.yaml"), tmp_path / "run").solution.success
    plan = read_run(tmp_path / "run" / "result.h5").trajectory

    model = biorbd.Model(str(ARM2D))
    q, qdot, activation = ca.MX.sym("q", 2), ca.MX.sym("qdot", 2), ca.MX.sym("a", 6)
    states = model.stateSet()
    for index in range(6):
        states[index].setActivation(activation[index])
    acceleration = model.ForwardDynamics(q, qdot, model.muscularJointTorque(states, q, qdot).to_mx()).to_mx()
    forward = ca.Function("forward", [q, qdot, activation], [acceleration])
    marker = ca.Function("marker", [q], [model.marker(q, 0).to_mx()])
    rates = np.array([np.r_[x[2:], np.array(forward(x[:2], x[2:], u)).ravel()] for x, u in zip(plan.state, plan.activation)])
    dt = np.diff(plan.time)[:, None]
    residual = plan.state[1:] - plan.state[:-1] - dt / 2 * (rates[1:] + rates[:-1])
    assert np.max(np.abs(residual)) < 1e-6
    end = np.array(marker(plan.state[-1, :2])).ravel()
    assert math.dist(end[:2], (0.0, 0.45)) < 0.03 and abs(end[2]) < 1e-12
    np.testing.assert_allclose(plan.hand_position[-1], end[:2], atol=1e-12)


@needs_biorbd
@pytest.mark.parametrize("arguments, expected", [
    (["--hand-marker", "wrist"], "--hand-marker: 'wrist' is no marker of"),
    (["--hand-marker", "hand", "--control", "fast"], "Invalid value for '--control'"),
])
def test_bad_import_arguments_are_one_line_and_exit_2(tmp_path: Path, arguments: list[str], expected: str):
    result = runner.invoke(app, ["model", "import-biomod", str(ARM2D), *arguments, "--out", str(tmp_path / "arm")])
    assert result.exit_code == 2 and expected in result.stderr and not (tmp_path / "arm").exists()


@needs_biorbd
def test_an_arm_that_leaves_the_plane_is_refused(tmp_path: Path):
    tilted = tmp_path / "tilted.bioMod"
    tilted.write_text(ARM2D.read_text().replace("    rotations z\n    rangesQ 0 3.1416\n    mass 1.0", "    rotations y\n    rangesQ 0 3.1416\n    mass 1.0", 1))
    result = runner.invoke(app, ["model", "import-biomod", str(tilted), "--hand-marker", "hand", "--out", str(tmp_path / "arm")])
    assert result.exit_code == 2 and "is not a planar arm" in result.stderr, result.output


@needs_biorbd
def test_excitation_controls_and_joint_damping_are_biorbds_activation_dynamics_and_a_parameter(tmp_path: Path):
    """With ``--control excitation`` the activations are states whose rates are biorbd's ``activationDot``; with
    ``--joint-damping`` the torques lose ``d dq``, d a parameter of the folder (checked against biorbd directly)."""
    import biorbd_casadi as biorbd

    folder = tmp_path / "arm"
    result = runner.invoke(app, ["model", "import-biomod", str(ARM2D), "--hand-marker", "hand", "--out", str(folder),
                                 "--control", "excitation", "--joint-damping", "0.05"])
    assert result.exit_code == 0, result.output
    model = yaml.safe_load((folder / "model.yaml").read_text())
    assert model["control"] == "excitation" and model["parameters"] == {"joint_damping": 0.05}
    assert model["internal_states"]["names"][0] == "brachialis_activation"
    dynamics = ca.Function.load(str(folder / "dynamics.casadi"))
    rng = np.random.default_rng(4)
    q, qdot, activation, excitation = rng.uniform(0.5, 2.0, 2), rng.normal(0, 1, 2), rng.uniform(0.05, 0.9, 6), rng.uniform(0.05, 0.9, 6)
    saved = np.array(dynamics(np.r_[q, qdot, activation], excitation, 0.05)).ravel()

    arm = biorbd.Model(str(ARM2D))
    states = arm.stateSet()
    for index in range(6):
        states[index].setActivation(float(activation[index]))
        states[index].setExcitation(float(excitation[index]))
    torque = np.array(ca.evalf(arm.muscularJointTorque(states, q, qdot).to_mx())).ravel() - 0.05 * qdot
    acceleration = np.array(ca.evalf(arm.ForwardDynamics(q, qdot, torque).to_mx())).ravel()
    rates = np.array(ca.evalf(arm.activationDot(states).to_mx())).ravel()
    np.testing.assert_allclose(saved, np.r_[qdot, acceleration, rates], rtol=1e-10, atol=1e-10)
    assert runner.invoke(app, ["model", "check", str(folder)]).exit_code == 0


@needs_biorbd
def test_force_replaces_a_model_folder_but_never_a_folder_of_other_files(imported: Path, tmp_path: Path):
    kept = tmp_path / "mine"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    arguments = ["model", "import-biomod", str(ARM2D), "--hand-marker", "hand", "--force", "--out"]
    refused = runner.invoke(app, [*arguments, str(kept)])
    assert refused.exit_code == 2 and "holds files an import does not write (notes.txt)" in refused.stderr
    assert [entry.name for entry in kept.iterdir()] == ["notes.txt"]
    replaced = tmp_path / "arm"
    assert runner.invoke(app, [*arguments[:-2], "--out", str(replaced)]).exit_code == 0
    (replaced / "dynamics.casadi").write_text("damaged")
    assert runner.invoke(app, [*arguments, str(replaced)]).exit_code == 0
    assert (replaced / "dynamics.casadi").read_bytes() == (imported / "dynamics.casadi").read_bytes()
    assert sorted(entry.name for entry in tmp_path.iterdir()) == ["arm", "mine"]  # no temporary left
