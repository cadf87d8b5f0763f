"""The feedback plan (fittsctl/ocp/formulations/feedback.py) against independent references: the open-loop plan
it reduces to at K = 0, a numpy re-propagation of the closed-loop covariance with finite-difference
Jacobians, the expected-effort cost recomputed from the stored run, the prototype of
the issue (an independent implementation on the example reach) and a target too small for the open-loop plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import TaskConfig
from fittsctl.models.arm import ArmModel
from fittsctl.ocp.formulations.feedback import FeedbackFormulation
from fittsctl.ocp.formulations.open_loop import OpenLoopFormulation
from fittsctl.ocp.plan import solve_plan
from fittsctl.ocp.problem import ipopt_options, plan_parameters, problem_for, solve_first_plan
from fittsctl.ocp.transcription import TrapezoidalTranscription
from fittsctl.runs.stages import run_plan
from fittsctl.runs.storage import read_run
from tests.conftest import CONFIGS

runner = CliRunner()
REACH = str(CONFIGS / "reach.yaml")
TIGHT = {"solver.tol": 1e-10, "solver.dual_inf_tol": 1e-10, "solver.constr_viol_tol": 1e-12}
# The independent prototype (docs/MODEL.md, reference/feedback_plan_reference.json) on the example reach, at IPOPT's
# acceptable level: an upper bound on the optimal cost.
PROTOTYPE_DURATION_S, PROTOTYPE_OBJECTIVE = 0.16593, 21.9733


@pytest.fixture(scope="session")
def feedback_run(reach_task: TaskConfig, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("feedback") / "run"
    run_plan(reach_task.with_changes(formulation="feedback"), folder)
    return folder


def _jacobian(function, point: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central finite differences of ``function`` (numpy in, numpy out) at ``point``."""
    columns = []
    for k in range(point.size):
        offset = np.zeros_like(point)
        offset[k] = step
        columns.append((function(point + offset) - function(point - offset)) / (2 * step))
    return np.column_stack(columns)


def _closed_loop(arm: ArmModel, state: np.ndarray, activation: np.ndarray, gain: np.ndarray):
    """``(A_cl, C_cl, S)`` at one point by finite differences of the model's plain functions."""
    def rate(x, u, w):
        return np.array(arm.dynamics(x, u, w)).ravel()

    zero = np.zeros(6)
    a = _jacobian(lambda x: rate(x, activation, zero), state)
    b = _jacobian(lambda u: rate(state, u, zero), activation)
    c = _jacobian(lambda w: rate(state, activation, w), zero)
    s = _jacobian(lambda x: np.concatenate([np.array(arm.hand_position(x)).ravel(), np.array(arm.hand_velocity(x)).ravel()]), state)
    return a + b @ gain @ s, np.hstack([c, b @ gain]), s


def _sensing_variance(task: TaskConfig, dt: float) -> np.ndarray:
    position, velocity = task.sensing.position_std, task.sensing.velocity_std
    return np.array([position**2, position**2, velocity**2, velocity**2]) / dt


def test_zero_gains_reproduce_the_open_loop_plan(reach_task: TaskConfig):
    open_loop = solve_plan(reach_task.with_changes(**TIGHT))
    zero = solve_plan(reach_task.with_changes(formulation="feedback", **{"feedback.gains": "zero"}, **TIGHT))
    assert open_loop.success and zero.success
    assert zero.duration == pytest.approx(open_loop.duration, rel=1e-6)
    assert zero.objective == pytest.approx(open_loop.objective, rel=1e-6)
    np.testing.assert_allclose(zero.state, open_loop.state, rtol=0, atol=1e-6)
    np.testing.assert_allclose(zero.activation, open_loop.activation, rtol=0, atol=1e-6)
    scale = np.abs(open_loop.covariance).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(zero.covariance / scale, open_loop.covariance / scale, rtol=0, atol=1e-6)
    assert np.all(zero.feedback.gain == 0) and np.all(zero.feedback.command_std == 0)


def test_the_example_reach_is_faster_with_feedback_than_the_prototype_found(feedback_run: Path):
    run = read_run(feedback_run)
    assert run.solver["success"] and run.solver["formulation"] == "feedback" and run.attrs["formulation"] == "feedback"
    assert run.solver["first_guess"] == "open-loop optimum"
    assert run.attrs["duration"] == pytest.approx(PROTOTYPE_DURATION_S, rel=2e-3)
    assert run.solver["objective"] <= PROTOTYPE_OBJECTIVE * (1 + 1e-4)
    assert 0.1 < np.abs(run.feedback.gain).max() < 10  # the prototype's largest gain: 0.75


def test_closed_loop_covariance_against_an_independent_propagation(feedback_run: Path, arm: ArmModel):
    run = read_run(feedback_run)
    task, trajectory, gains = run.config, run.trajectory, run.feedback.gain
    dt = trajectory.time[-1] / (len(trajectory.time) - 1)
    noise_variance = np.concatenate([np.full(6, task.motor_noise_std**2 / dt), _sensing_variance(task, dt)])
    terms = [_closed_loop(arm, x, u, k) for x, u, k in zip(trajectory.state, trajectory.activation, gains)]
    covariance = np.diag(task.initial_covariance)
    identity = np.eye(4)
    for i in range(len(trajectory.time) - 1):
        (a_start, c_start, _), (a_end, c_end, _) = terms[i], terms[i + 1]
        to_next = np.linalg.inv(identity - dt / 2 * a_end)
        start_map, noise_map = identity + dt / 2 * a_start, dt / 2 * (c_start + c_end)
        covariance = to_next @ (start_map @ covariance @ start_map.T + noise_map @ np.diag(noise_variance) @ noise_map.T) @ to_next.T
        stored = trajectory.covariance[i + 1]
        np.testing.assert_allclose(covariance, stored, rtol=0, atol=1e-5 * np.abs(stored).max())


def test_stored_objective_is_the_expected_effort_cost(feedback_run: Path, arm: ArmModel):
    run = read_run(feedback_run)
    task, trajectory = run.config, run.trajectory
    dt = trajectory.time[-1] / (len(trajectory.time) - 1)
    expected_effort = 0.0
    for x, u, gain, covariance in zip(trajectory.state, trajectory.activation, run.feedback.gain, trajectory.covariance):
        _, _, sensed = _closed_loop(arm, x, u, gain)
        sensed_covariance = sensed @ covariance @ sensed.T + np.diag(_sensing_variance(task, dt))
        expected_effort += u @ u + np.trace(gain @ sensed_covariance @ gain.T)
    cost = task.k_u * 1e3 * expected_effort / 2 * dt + task.k_t * trajectory.time[-1]
    assert run.solver["objective"] == pytest.approx(cost, rel=1e-7)
    # docs/MODEL.md's smooth margin: u -/+ c (sqrt(var + eps^2) - eps) within [0.001, 1], eps = 1e-3
    room = task.feedback.excitation_margin * (np.sqrt(run.feedback.command_std**2 + 1e-6) - 1e-3)
    assert np.all(trajectory.activation - room >= 0.001 - 1e-7) and np.all(trajectory.activation + room <= 1 + 1e-7)
    assert np.min(trajectory.activation - room - 0.001) < 2e-5  # the margin binds somewhere (to the barrier's slack)
    np.testing.assert_allclose(run.feedback.sensed_mean[:, :2], trajectory.hand_position, atol=1e-12)


def test_a_target_too_small_open_loop_is_reached_with_feedback(reach_task: TaskConfig):
    small = reach_task.with_changes(radius=0.010)
    assert not solve_plan(small).success
    plan = solve_plan(small.with_changes(formulation="feedback"))
    assert plan.success, plan.status
    assert plan.first_guess.source == "feedback plan at a larger radius" and plan.first_guess.radius_m == pytest.approx(0.02)
    end_std = np.sqrt(np.diag(plan.hand.position_covariance[-1]))
    assert np.all(end_std <= 0.010 / 2 * (1 + 1e-6))


@pytest.mark.parametrize(
    "command, expected",
    [
        (["plan", REACH, "--set", "sensing.position_std=-1.0e-4"], "sensing.position_std: -0.0001: Input should be greater than or equal to 0"),
        (["plan", REACH, "--set", "formulation=feedback", "--set", "sensing.delay_s=0.05"], "sensing.delay_s: 0.05: a sensory delay"),
        (["plan", REACH, "--set", "formulation=closed"], "formulation: 'closed': Input should be 'open-loop' or 'feedback'"),
        (["plan", REACH, "--set", "formulation=feedback", "--set", "noise_linearization=seed"], "the feedback plan linearizes at w = 0"),
        (["mpc", REACH, "--set", "formulation=feedback"], "formulation: feedback: MPC replans open-loop plans"),
    ],
)
def test_bad_feedback_input_is_one_line_and_exit_2(tmp_path: Path, command: list[str], expected: str):
    result = runner.invoke(app, [*command, "--out", str(tmp_path / "run")])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.stderr.splitlines() if not line.startswith("note: ")]  # a deprecated name's note, once per process
    assert expected in result.stderr and len(errors) == 1, result.stderr
    assert not (tmp_path / "run").exists()


def test_a_sweep_cannot_run_feedback_plans_by_mpc(tmp_path: Path):
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(
        f"model: {CONFIGS / 'model.yaml'}\nmodes: [plan, mpc]\nbase: {{start: {{hand: [0.0, 0.3]}}}}\n"
        "grid: {target: [[0.0, 0.45]], radius: [0.03], formulation: [open-loop, feedback]}\n"
    )
    result = runner.invoke(app, ["sweep", str(sweep), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert "grid.formulation: MPC replans open-loop plans" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_the_feedback_plan_starts_from_least_squares_multipliers_unless_the_task_says_otherwise(reach_task: TaskConfig):
    def initial_multiplier_bound(task: TaskConfig, formulation) -> float:
        return ipopt_options(task.solver, formulation)["ipopt"]["constr_mult_init_max"]

    assert reach_task.solver.constr_mult_init_max is None
    assert initial_multiplier_bound(reach_task, OpenLoopFormulation) == 0.0
    assert initial_multiplier_bound(reach_task, FeedbackFormulation) == 1000.0
    for setting in (0.0, 50.0):
        chosen = reach_task.with_changes(solver={"constr_mult_init_max": setting})
        assert initial_multiplier_bound(chosen, OpenLoopFormulation) == initial_multiplier_bound(chosen, FeedbackFormulation) == setting
    by_ipopt = reach_task.with_changes(solver={"constr_mult_init_max": 50.0, "ipopt": {"constr_mult_init_max": 7.0}})
    assert initial_multiplier_bound(by_ipopt, FeedbackFormulation) == 7.0


def test_the_first_solve_box_bounds_only_the_gains_and_never_loosens_them(reach_task: TaskConfig, arm: ArmModel):
    for gains, expected in (("free", 0.5), ("zero", 0.0)):
        task = reach_task.with_changes(formulation="feedback", nodes=6, feedback={"gains": gains})
        nlp = TrapezoidalTranscription(arm, task.nodes, FeedbackFormulation.for_task(arm, task))
        parameters = plan_parameters(task)
        free_bounds, boxed_bounds = nlp.bounds(parameters), nlp.bounds(parameters, {"gain": 0.5})
        gain = nlp.variable_slices["gain"]
        for free, boxed in zip(free_bounds[:2], boxed_bounds[:2]):
            np.testing.assert_array_equal(np.delete(boxed, np.r_[gain]), np.delete(free, np.r_[gain]))
        for free, boxed in zip(free_bounds[2:], boxed_bounds[2:]):
            np.testing.assert_array_equal(boxed, free)
        np.testing.assert_array_equal(boxed_bounds[0][gain], -expected)
        np.testing.assert_array_equal(boxed_bounds[1][gain], expected)


def test_an_optimum_that_reaches_the_first_solve_box_is_solved_again_without_it(reach_task: TaskConfig, monkeypatch):
    """The example reach's gains reach 0.13; within |K| <= 0.02 the first solve ends at the box, and the plan
    solved again from there is the unbounded optimum (the prototype's)."""
    task = reach_task.with_changes(formulation="feedback")
    problem = problem_for(task)
    monkeypatch.setattr(problem.formulation, "first_solve_box", {"gain": 0.02})
    plan = solve_first_plan(task, problem, plan_parameters(task))
    assert plan.success and plan.first_guess.source == "feedback plan with bounded gain"
    assert plan.first_guess.iterations > 0 and np.abs(plan.feedback.gain).max() > 0.05
    assert plan.duration == pytest.approx(PROTOTYPE_DURATION_S, abs=1e-4)
