"""IPOPT's multipliers of the end-point accuracy bounds: zero when a bound is inactive, positive when active,
complementary to the slack, equal to the cost's sensitivity to the bound, and stored in every plan's ``/solver``.

The bounds as written (``fittsctl.ocp.formulations.open_loop``) are ``c_k = var_k / (b/2)^2 - 1 <= 0`` per hand axis
k, with ``b`` the radius (position) or the velocity accuracy (velocity). By the envelope theorem the optimal cost
``f*`` changes with ``b`` as the Lagrangian ``f + sum_k lam_k c_k`` does: ``d f*/d b = sum_k lam_k d c_k/d b =
-(2/b) sum_k lam_k usage_k^2`` with ``usage_k = sqrt(var_k) / (b/2)``, so a relative change ``eps`` of ``b``
changes ``f*`` by ``-2 eps sum_k lam_k usage_k^2`` to first order. The solves use a tight tolerance so that an
inactive multiplier (an interior-point value of about barrier parameter / slack) is far below 1e-6.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from fittsctl.config import TaskConfig, load_task
from fittsctl.models.arm import ArmModel
from fittsctl.ocp.problem import plan_parameters, problem_for
from fittsctl.ocp.transcription import PlanSolution
from fittsctl.runs.stages import run_mpc, run_plan
from tests.conftest import CONFIGS

REACH = CONFIGS / "reach.yaml"
SMALL = ["nodes=20"]
TIGHT = ["solver.tol=1e-8", "solver.dual_inf_tol=1e-8"]
SHORT_WIDE = ["target=[0.0, 0.38]", "radius=0.04"]
"""A short reach with a large target: its position bound is inactive (std well below r/2)."""
ZERO = 1e-6
EPS = 1e-3


def _task(*overrides: str) -> TaskConfig:
    return load_task(REACH, None, [*SMALL, *overrides])


def _solve(task: TaskConfig) -> PlanSolution:
    problem = problem_for(task)
    parameters = plan_parameters(task)
    solution = problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess))
    assert solution.success, solution.return_status
    return solution


@dataclass(frozen=True)
class Usage:
    """End-point std / (bound / 2) per axis, from the solution's final state and covariance."""

    position: np.ndarray
    velocity: np.ndarray


def _usage(task: TaskConfig, solution: PlanSolution) -> Usage:
    model = ArmModel.build(task.model)
    final_state, final_covariance = solution.state[-1], solution.covariance[-1]
    position_jacobian = np.array(model.hand_position_jacobian(final_state))
    velocity_jacobian = np.array(model.hand_velocity_jacobian(final_state))
    position_std = np.sqrt(np.diag(position_jacobian @ final_covariance @ position_jacobian.T))
    velocity_std = np.sqrt(np.diag(velocity_jacobian @ final_covariance @ velocity_jacobian.T))
    return Usage(position_std / (task.radius / 2), velocity_std / (task.velocity_accuracy / 2))


@pytest.fixture(scope="module")
def inactive():
    task = _task(*TIGHT, *SHORT_WIDE)
    return task, _solve(task)


@pytest.fixture(scope="module")
def active():
    task = _task(*TIGHT)
    return task, _solve(task)


def test_an_inactive_position_bound_has_zero_multipliers(inactive):
    task, solution = inactive
    usage = _usage(task, solution)
    assert np.all(usage.position < 0.9), usage.position
    multipliers = solution.terminal_multipliers["position_variance"]
    assert multipliers.shape == (2,)
    assert np.all(np.abs(multipliers) < ZERO), multipliers


def test_an_active_position_bound_has_a_positive_multiplier(active):
    task, solution = active
    usage = _usage(task, solution)
    assert usage.position[0] == pytest.approx(1.0, abs=1e-6)  # x std at r/2 = 15.00 mm
    assert usage.position[1] < 0.9
    multipliers = solution.terminal_multipliers["position_variance"]
    assert multipliers[0] > ZERO
    assert abs(multipliers[1]) < ZERO


@pytest.mark.parametrize("overrides", [[], SHORT_WIDE], ids=["active", "inactive"])
@pytest.mark.parametrize("tolerance", [[], TIGHT], ids=["shipped-tol", "tight-tol"])
def test_multipliers_are_nonnegative_and_complementary_to_the_slack(overrides, tolerance):
    task = _task(*tolerance, *overrides)
    solution = _solve(task)
    usage = _usage(task, solution)
    compl_inf_tol = 1e-4  # IPOPT's default bound on the complementarity of the returned point
    for name, used in (("position_variance", usage.position), ("velocity_variance", usage.velocity)):
        multipliers = solution.terminal_multipliers[name]
        constraint = used**2 - 1
        assert np.all(constraint <= 1e-6), (name, constraint)
        assert np.all(multipliers >= -ZERO), (name, multipliers)
        assert np.all(np.abs(multipliers * constraint) < compl_inf_tol), (name, multipliers * constraint)


def _predicted_change(multipliers: np.ndarray, usage: np.ndarray) -> float:
    """First-order change of the optimal cost when the bound grows by the factor 1 + EPS (module docstring)."""
    return -2 * EPS * float(np.sum(multipliers * usage**2))


@pytest.mark.parametrize("bound, constraint, attribute", [
    ("radius", "position_variance", "position"),
    ("velocity_accuracy", "velocity_variance", "velocity"),
])
def test_the_multiplier_is_the_sensitivity_of_the_cost_to_the_bound(active, bound, constraint, attribute):
    task, solution = active
    multipliers = solution.terminal_multipliers[constraint]
    predicted = _predicted_change(multipliers, getattr(_usage(task, solution), attribute))
    relaxed = _solve(_task(*TIGHT, f"{bound}={getattr(task, bound) * (1 + EPS)!r}"))
    measured = relaxed.objective - solution.objective
    assert measured < 0 and predicted < 0
    assert measured == pytest.approx(predicted, rel=0.05)


def test_an_inactive_bound_does_not_change_the_cost(inactive):
    task, solution = inactive
    multipliers = solution.terminal_multipliers["position_variance"]
    predicted = _predicted_change(multipliers, _usage(task, solution).position)
    relaxed = _solve(_task(*TIGHT, *SHORT_WIDE[:1], f"radius={task.radius * (1 + EPS)!r}"))
    measured = relaxed.objective - solution.objective
    assert abs(measured) < 1e-8 * solution.objective
    assert abs(predicted) < 1e-8 * solution.objective


def _bound_attributes(solver: h5py.Group) -> dict[str, np.ndarray]:
    return {name: np.asarray(solver.attrs[name]) for name in ("position_bound_multiplier", "velocity_bound_multiplier")}


def test_a_plan_stores_the_multipliers_in_solver(tmp_path: Path):
    task = _task()
    run = run_plan(task, tmp_path / "plan")
    with h5py.File(tmp_path / "plan" / "result.h5") as result:
        stored = _bound_attributes(result["solver"])
    assert {name: value.shape for name, value in stored.items()} == {
        "position_bound_multiplier": (2,), "velocity_bound_multiplier": (2,),
    }
    np.testing.assert_array_equal(stored["position_bound_multiplier"], run.solution.terminal_multipliers["position_variance"])
    np.testing.assert_array_equal(stored["velocity_bound_multiplier"], run.solution.terminal_multipliers["velocity_variance"])
    assert stored["position_bound_multiplier"][0] > ZERO  # the example reach's x bound is active


def test_every_mpc_plan_stores_the_multipliers_in_solver(tmp_path: Path):
    task = _task("mpc.repeats=1")
    run = run_mpc(task, tmp_path / "mpc")
    offline = _solve(task)
    with h5py.File(tmp_path / "mpc" / "repeat-000" / "result.h5") as result:
        plans = [_bound_attributes(result["plans"][name]["solver"]) for name in sorted(result["plans"])]
    assert len(plans) == len(run.executions[0].plans) >= 2
    for stored in plans:
        for value in stored.values():
            assert value.shape == (2,)
            assert np.all(np.isfinite(value))
    # the first MPC plan is the offline plan's solve: same multipliers
    np.testing.assert_allclose(plans[0]["position_bound_multiplier"], offline.terminal_multipliers["position_variance"], rtol=1e-9)
    for stored, record in zip(plans, run.executions[0].plans):
        np.testing.assert_array_equal(stored["position_bound_multiplier"], record.solution.terminal_multipliers["position_variance"])
