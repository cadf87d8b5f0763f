"""arm26-activation: the activation dynamics against De Groote et al. (2016) by hand, the arm26 skeleton under
them, and real plans whose activations follow the excitations."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from fittsctl.analysis.noise_check import check_noise
from fittsctl.config import load_task
from fittsctl.models.arm import ArmModel
from fittsctl.models.muscles import activation_rate
from fittsctl.runs.stages import run_mpc, run_plan
from fittsctl.runs.storage import read_run
from tests.conftest import CONFIGS

REACH_ACTIVATION = CONFIGS / "reach-activation.yaml"
TAU_A, TAU_D = 0.015, 0.06


@pytest.fixture(scope="module")
def activation_task():
    return load_task(REACH_ACTIVATION, overrides=["nodes=20", "solver.compile=never"])


def _rate_by_hand(excitation: float, activation: float, smoothing: float) -> float:
    """De Groote et al. (2016), eqs. 1-2, written out."""
    switch = 0.5 * math.tanh(smoothing * (excitation - activation)) + 0.5
    return (switch / (TAU_A * (0.5 + 1.5 * activation)) + (1 - switch) * (0.5 + 1.5 * activation) / TAU_D) * (excitation - activation)


@pytest.mark.parametrize("smoothing", [0.1, 10.0])
@pytest.mark.parametrize("excitation, activation", [(0.8, 0.1), (0.05, 0.7), (0.3, 0.3), (1.0, 0.001)])
def test_activation_rate_is_de_groote_2016(smoothing, excitation, activation):
    dynamics = {"activation_time_constant_s": TAU_A, "deactivation_time_constant_s": TAU_D, "smoothing": smoothing}
    rate = float(activation_rate(dynamics, ca.DM(excitation), ca.DM(activation)))
    assert rate == pytest.approx(_rate_by_hand(excitation, activation, smoothing), rel=1e-12)


def test_the_skeleton_moves_under_the_activation_states_not_the_excitations(activation_task, reach_task):
    """With the activations equal to arm26's commands, the accelerations are arm26's whatever the excitation;
    the noise reaches the activations' rates only."""
    model, paper_arm = ArmModel.build(activation_task.model), ArmModel.build(reach_task.model)
    assert model.layout.n_states == 10 and model.layout.control == "excitation"
    q, activation = np.array([0.6, 1.7, 0.3, -0.2]), np.array([0.3, 0.1, 0.5, 0.2, 0.4, 0.05])
    expected = np.array(paper_arm.dynamics(q, activation, np.zeros(6))).ravel()
    for excitation, noise in ((np.full(6, 0.9), np.zeros(6)), (np.full(6, 0.01), np.full(6, 0.3))):
        xdot = np.array(model.dynamics(np.r_[q, activation], excitation, noise)).ravel()
        np.testing.assert_allclose(xdot[:4], expected, rtol=1e-13)
        by_hand = [_rate_by_hand(e * (1 + w), a, 0.1) for e, w, a in zip(excitation, noise, activation)]
        np.testing.assert_allclose(xdot[4:], by_hand, rtol=1e-12)


@pytest.fixture(scope="module")
def activation_plan(activation_task, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("activation") / "plan"
    assert run_plan(activation_task, folder).solution.success
    return folder


def test_plan_starts_and_ends_at_rest_with_activations_that_follow_the_excitations(activation_plan):
    run = read_run(activation_plan / "result.h5")
    plan = run.trajectory
    assert plan.state.shape[1] == 10
    activations, excitations = plan.state[:, 4:], plan.activation
    # at rest at both ends: the activation equals the excitation (da/dt = 0) and is no first-guess value
    np.testing.assert_allclose(activations[0], excitations[0], atol=1e-6)
    np.testing.assert_allclose(activations[-1], excitations[-1], atol=1e-6)
    assert np.all(activations >= 0.001 - 1e-9) and np.all(activations <= 1 + 1e-9)
    # the activations lag: each interval's change is bounded by the fastest rate of the dynamics
    dt = np.diff(plan.time)[:, None]
    assert np.all(np.abs(np.diff(activations, axis=0)) <= dt / TAU_A * 1.01)
    with_names = run.config.model.layout.state_names
    assert with_names[4:] == tuple(f"{name}_activation" for name in run.muscle_names)


def test_check_noise_agrees_with_the_propagation(activation_plan):
    check = check_noise(activation_plan, samples=4000, seed=2)
    assert np.all(np.abs(check.relative_error) < 0.05), check.relative_error


def test_mpc_reaches_the_target(activation_task, tmp_path):
    executed = run_mpc(activation_task.with_changes(mpc={"repeats": 1}), tmp_path / "mpc")
    assert executed.result.repeats[0].reached


def test_feedback_plan_converges_and_its_closed_loop_monte_carlo_agrees(tmp_path):
    """The example reach's feedback plan (N = 40) converges from the open-loop optimum within the first solve's
    gain box (without it IPOPT runs 300-3000 iterations); its gains act on the excitations, and the closed
    loop with the activation states, simulated, has the predicted end-point std."""
    feedback = load_task(REACH_ACTIVATION, overrides=["formulation=feedback", "solver.compile=never", "solver.max_iter=300"])
    executed = run_plan(feedback, tmp_path / "feedback")
    assert executed.solution.success and executed.solution.iterations < 100
    assert executed.solution.first_guess.source == "open-loop optimum"
    run = read_run(tmp_path / "feedback" / "result.h5")
    assert run.feedback.gain.shape[1:] == (6, 4) and 0.01 < np.abs(run.feedback.gain).max() < 1
    check = check_noise(tmp_path / "feedback", samples=2000, seed=3)
    assert np.all(np.abs(check.relative_error) < 0.05), check.relative_error
