"""The executed-system integrators and the noise sampler."""

from __future__ import annotations

import numpy as np
import pytest

from fittsctl.ocp import plan_parameters
from fittsctl.simulation import ArmSimulator, sample_motor_noise


@pytest.fixture(scope="module")
def plan(problem, reach_task):
    parameters = plan_parameters(reach_task)
    return problem.solve(parameters, problem.initial_guess(parameters, reach_task.initial_guess))


@pytest.mark.parametrize("integrator, tolerance", [("trapezoid", 1e-6), ("rk4", 5e-3)])
def test_noise_free_open_loop_execution_reproduces_the_plan(problem, plan, integrator, tolerance):
    """The trapezoid is the plan's own discretization (exact to solver tolerance); RK4 with substeps
    integrates the same activations more finely, so it differs by the plan's discretization error."""
    simulator = ArmSimulator(problem.model, integrator)
    dt = plan.duration / problem.intervals
    states = simulator.rollout(plan.state[:1], plan.activation, np.zeros((1, problem.intervals, 6)), dt)[0]
    assert np.max(np.abs(states[:, :2] - plan.state[:, :2])) < tolerance
    final_hand = np.array(problem.model.hand_position(states[-1])).ravel()
    assert np.linalg.norm(final_hand - np.array(problem.model.hand_position(plan.state[-1])).ravel()) < tolerance


def test_rollout_matches_single_steps(problem, plan):
    simulator = ArmSimulator(problem.model)
    dt = plan.duration / problem.intervals
    rng = np.random.default_rng(3)
    noise = sample_motor_noise(rng, 0.036, dt, (2, 5))
    starts = np.tile(plan.state[0], (2, 1))
    states = simulator.rollout(starts, plan.activation[:6], noise, dt)
    state = plan.state[0]
    for i in range(5):
        state = simulator.step(state, plan.activation[i], plan.activation[i + 1], noise[1, i], dt)
    np.testing.assert_allclose(states[1, -1], state, rtol=1e-12, atol=1e-12)
    assert not np.allclose(states[0, -1], states[1, -1])


def test_noise_has_the_discrete_variance():
    dt = 0.005
    noise = sample_motor_noise(np.random.default_rng(0), 0.036, dt, (20000,))
    assert noise.shape == (20000, 6)
    np.testing.assert_allclose(noise.var(axis=0), 0.036**2 / dt, rtol=0.05)
