"""Real solves of the plan NLP on the paper's tasks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fittsctl.config import SolverSettings
from fittsctl.control.simulation import ArmSimulator
from fittsctl.ocp.covariance import CovariancePropagation
from fittsctl.ocp.formulations import OpenLoopFormulation
from fittsctl.ocp.problem import ReachingProblem, plan_parameters, problem_for
from fittsctl.ocp.transcription import ACTIVATION_MAX, ACTIVATION_MIN


@pytest.fixture(scope="module")
def paper_plan(problem, reach_task):
    parameters = plan_parameters(reach_task)
    return parameters, problem.solve(parameters, problem.initial_guess(parameters, reach_task.initial_guess))


def test_plan_converges_to_a_feasible_reach(arm, paper_plan, problem):
    parameters, plan = paper_plan
    assert plan.success and plan.return_status == "Solve_Succeeded"
    assert 0.1 < plan.duration < 0.6
    arm = arm
    final = plan.state[-1]
    np.testing.assert_allclose(np.array(arm.hand_position(final)).ravel(), parameters.target, atol=1e-6)
    np.testing.assert_allclose(np.array(arm.hand_velocity(final)).ravel(), 0.0, atol=1e-6)
    np.testing.assert_allclose(plan.state[0], parameters.start_state, atol=1e-12)
    np.testing.assert_allclose(np.array(arm.dynamics(plan.state[0], plan.activation[0], np.zeros(6))).ravel(), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.array(arm.dynamics(final, plan.activation[-1], np.zeros(6))).ravel(), 0.0, atol=1e-6)
    assert np.all(plan.activation >= ACTIVATION_MIN - 1e-8) and np.all(plan.activation <= ACTIVATION_MAX + 1e-8)
    assert np.all(plan.state[:, :2] >= -1e-8) and np.all(plan.state[:, :2] <= np.pi + 1e-8)
    np.testing.assert_allclose(plan.time, np.linspace(0, plan.duration, len(plan.time)))


def test_end_point_variance_bounds_hold_for_the_independently_propagated_covariance(arm, paper_plan, problem):
    parameters, plan = paper_plan
    propagated = problem.formulation.propagation.propagate(
        plan.state, plan.activation, plan.duration, parameters.initial_covariance, parameters.motor_noise_std,
        parameters.model_parameters,
    )
    # the NLP's covariance variables satisfy the explicit recursion
    np.testing.assert_allclose(plan.covariance, propagated, rtol=1e-4, atol=1e-12)
    arm, final = arm, plan.state[-1]
    position_jacobian = np.array(arm.hand_position_jacobian(final))
    velocity_jacobian = np.array(arm.hand_velocity_jacobian(final))
    position_variance = np.diag(position_jacobian @ propagated[-1] @ position_jacobian.T)
    velocity_variance = np.diag(velocity_jacobian @ propagated[-1] @ velocity_jacobian.T)
    assert np.all(position_variance <= (parameters.radius / 2) ** 2 * (1 + 1e-4))
    assert np.all(velocity_variance <= (parameters.velocity_accuracy / 2) ** 2 * (1 + 1e-4))
    # on this task the accuracy constraint is what limits the speed: one bound is active
    assert max(position_variance.max() / (parameters.radius / 2) ** 2,
               velocity_variance.max() / (parameters.velocity_accuracy / 2) ** 2) > 0.999


def test_planned_states_are_the_noise_free_trapezoid_integration(arm, paper_plan, problem):
    _, plan = paper_plan
    simulator = ArmSimulator(arm)
    dt = plan.duration / problem.intervals
    state = plan.state[0]
    for i in range(problem.intervals):
        state = simulator.step(state, plan.activation[i], plan.activation[i + 1], np.zeros(6), dt)
    np.testing.assert_allclose(state, plan.state[-1], atol=1e-6)


def test_one_nlp_serves_tasks_with_different_parameters(problem, reach_task):
    """Re-solving with other parameters needs no rebuild, and the parameters really change the answer."""
    base = plan_parameters(reach_task)
    far = dataclasses.replace(base, target=np.array([0.0, 0.60]))
    durations = {}
    for radius in (0.03, 0.04):
        parameters = dataclasses.replace(far, radius=radius)
        plan = problem.solve(parameters, problem.initial_guess(parameters, reach_task.initial_guess))
        assert plan.success
        durations[radius] = plan.duration
    # a smaller target takes longer (speed-accuracy trade-off); measured 0.329 s vs 0.283 s
    assert durations[0.03] > durations[0.04] + 0.02


def test_warm_start_from_the_solution_converges_at_once(paper_plan, problem):
    parameters, plan = paper_plan
    again = problem.solve(parameters, plan.warm_start)
    assert again.success and again.duration == pytest.approx(plan.duration, rel=1e-6)


def test_hitting_the_iteration_limit_is_a_recorded_failure(arm, reach_task):
    settings = SolverSettings(max_iter=3)
    problem = ReachingProblem(arm, reach_task.intervals, settings, OpenLoopFormulation(arm, reach_task.noise_linearization, settings.covariance_scale))
    parameters = plan_parameters(reach_task)
    plan = problem.solve(parameters, problem.initial_guess(parameters, reach_task.initial_guess))
    assert not plan.success and plan.return_status == "Maximum_Iterations_Exceeded" and plan.iterations == 3


def test_the_paper_code_noise_linearization_is_consistent_and_different(arm, reach_task):
    """With the paper's MATLAB code's linearization point the NLP's covariances still follow the explicit recursion built
    the same way, and they differ from the w = 0 propagation of the same trajectory."""
    formulation = OpenLoopFormulation(arm, "paper-code", reach_task.solver.covariance_scale)
    problem = ReachingProblem(arm, reach_task.intervals, reach_task.solver, formulation)
    parameters = plan_parameters(reach_task)
    plan = problem.solve(parameters, problem.initial_guess(parameters, reach_task.initial_guess))
    assert plan.success
    arguments = (plan.state, plan.activation, plan.duration, parameters.initial_covariance, parameters.motor_noise_std,
                 parameters.model_parameters)
    np.testing.assert_allclose(plan.covariance, problem.formulation.propagation.propagate(*arguments), rtol=1e-4, atol=1e-12)
    at_zero = CovariancePropagation.build(arm, "zero").propagate(*arguments)
    assert np.max(np.abs(at_zero[-1] - plan.covariance[-1]) / np.abs(plan.covariance[-1]).max()) > 1e-3


def test_one_nlp_serves_every_value_of_the_model_and_a_new_zero_is_another(reach_task):
    """The model's non-zero numbers are NLP parameters: a changed mass or muscle force is the same problem; its
    zeros are structure (the muscles that do not cross a joint): one made non-zero is another problem."""
    problem = problem_for(reach_task)
    heavier = reach_task.with_changes(**{"model.skeleton.m2": 1.1, "model.muscles.max_isometric_force": [600, 500, 800, 800, 400, 550]})
    assert problem_for(heavier) is problem
    rows = [list(row) for row in reach_task.model.muscles.moment_arm.rows]
    assert rows[0][0] == 0.0  # the brachialis does not cross the shoulder
    rows[0][0] = 0.01
    crossing = reach_task.with_changes(**{"model.muscles.moment_arm.rows": rows})
    assert problem_for(crossing, expected_solves=1) is not problem  # built on the virtual machine: no compile here
    assert problem.transcription.parameter_vector(plan_parameters(heavier))[1] == 1.1  # skeleton.m2, after m1
