"""The shared transcription: its fixed layout, named parameters, packing, and a formulation of a test's own."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from fittsctl.models.arm import parameter_names
from fittsctl.ocp.problem import ReachingProblem, plan_parameters
from fittsctl.ocp.transcription import Formulation, TrapezoidalTranscription
from tests.conftest import CONFIGS


def test_layout_is_trajectory_then_formulation_then_duration(problem):
    nlp = problem.transcription
    assert list(nlp.variable_slices) == ["state", "activation", "covariance", "duration"]
    assert list(nlp.constraint_slices) == [
        "dynamics", "covariance", "start_rest", "end_rest", "target", "position_variance", "velocity_variance",
    ]
    points, intervals = nlp.points, nlp.intervals
    sizes = {name: block.stop - block.start for name, block in nlp.variable_slices.items()}
    assert sizes == {"state": 4 * points, "activation": 6 * points, "covariance": 10 * intervals, "duration": 1}
    assert nlp.constraint_slices["velocity_variance"].stop == nlp.n_constraints == nlp.nlp["g"].numel()


def test_parameters_are_packed_by_name(problem, reach_task):
    parameters = plan_parameters(reach_task)
    vector = problem.transcription.parameter_vector(parameters)
    covariance = parameters.initial_covariance
    expected = np.concatenate([
        parameters.model_parameters, parameters.target,
        [parameters.radius, parameters.velocity_accuracy, parameters.motor_noise_std],
        covariance[np.triu_indices(4)], [parameters.k_u, parameters.k_t],
    ])
    np.testing.assert_array_equal(vector, expected)
    assert vector.size == problem.transcription.nlp["p"].numel()
    # the model's parameters are the numbers of the model YAML, named by their keys
    model_file = yaml.safe_load((CONFIGS / "model.yaml").read_text())
    names = parameter_names(reach_task.model)
    assert vector[names.index("skeleton.m2")] == model_file["skeleton"]["m2"]
    assert vector[names.index("muscles.moment_arm.rows.3.1")] == model_file["muscles"]["moment_arm"]["rows"][3][1]
    assert vector[names.index("muscles.passive_force_length.kpe")] == model_file["muscles"]["passive_force_length"]["kpe"]
    assert len(names) == len(parameters.model_parameters) == 84


def test_pack_and_unpack_are_inverse_with_the_covariance_scaling(problem):
    nlp = problem.transcription
    decision = np.random.default_rng(1).normal(size=nlp.n_variables)
    values = nlp.unpack(decision)
    np.testing.assert_allclose(nlp.pack(values), decision, rtol=1e-15)
    # physical covariance entries are D_r D_c times the NLP's variables (P = D S D)
    scale = np.asarray(problem.settings.covariance_scale)
    rows, columns = np.triu_indices(4)
    raw = decision[nlp.variable_slices["covariance"]].reshape(nlp.intervals, 10)
    np.testing.assert_allclose(values["covariance"], raw * scale[rows] * scale[columns], rtol=1e-15)


class _Deterministic(Formulation):
    """A formulation of the test's own: no noise at all, plus one extra variable tied to T by a terminal
    constraint and an effort term that is zero at the optimum."""

    name = "deterministic"

    @classmethod
    def for_task(cls, model, task):
        return cls()

    @classmethod
    def task_key(cls, task):
        return cls.name

    def declare(self, nlp: TrapezoidalTranscription) -> None:
        half_duration = nlp.variable("half_duration", 1, 1, lower=0.0, upper=10.0, scale=0.1)
        offset = nlp.parameter("offset", 1, lambda parameters: 0.0)
        nlp.terminal_constraint("half_duration", 2 * half_duration - nlp.duration - offset)
        nlp.add_effort((2 * half_duration - nlp.duration) ** 2)

    def guess(self, nlp, trajectory, parameters):
        return {"half_duration": trajectory.duration / 2}

    def covariance(self, nlp, values, parameters):
        return np.zeros((nlp.points, 4, 4))


def test_a_new_formulation_needs_no_change_to_the_transcription(arm, reach_task, problem):
    deterministic = ReachingProblem(arm, reach_task.intervals, reach_task.solver, _Deterministic())
    parameters = plan_parameters(reach_task)
    plan = deterministic.solve(parameters, deterministic.initial_guess(parameters, reach_task.initial_guess))
    assert plan.success
    assert plan.formulation_values["half_duration"][0, 0] == pytest.approx(plan.duration / 2, rel=1e-8)
    np.testing.assert_allclose(np.array(arm.hand_position(plan.state[-1])).ravel(), reach_task.target, atol=1e-6)
    stochastic = problem.solve(parameters, problem.initial_guess(parameters, reach_task.initial_guess))
    # the same cost without the end-point variance bounds: never worse, and here strictly better
    assert plan.objective < stochastic.objective - 1e-3


def test_a_name_declared_twice_is_refused(arm, reach_task):
    class Twice(_Deterministic):
        def declare(self, nlp):
            nlp.parameter("target", 2, lambda parameters: parameters.target)

    with pytest.raises(ValueError, match="parameter 'target' declared twice"):
        ReachingProblem(arm, reach_task.intervals, reach_task.solver, Twice())
