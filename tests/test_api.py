"""The notebook API: solve_plan and solve_mpc in memory, the same numbers as the run folders, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import fittsctl
from fittsctl.config import TaskConfig
from fittsctl.control.mpc import MpcResult
from fittsctl.ocp import problem as ocp
from fittsctl.ocp.plan import PlanResult
from fittsctl.runs.stages import run_mpc, run_plan
from tests.conftest import CONFIGS, parabola_peak


@pytest.fixture(scope="module")
def small_task() -> TaskConfig:
    return fittsctl.load_task(str(CONFIGS / "reach.yaml")).with_changes(nodes=20, **{"mpc.repeats": 2, "mpc.seed": 5})


@pytest.fixture(scope="module")
def small_plan(small_task: TaskConfig) -> PlanResult:
    return fittsctl.solve_plan(small_task)


def _files_under(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*"))


def _hand_by_hand(task: TaskConfig, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """docs/MODEL.md's p = (l1 cos q_s + l2 cos(q_s + q_e), l1 sin q_s + l2 sin(q_s + q_e)), its time derivative and
    H = dp/dx at each point, written out."""
    l1, l2 = task.model.skeleton.l1, task.model.skeleton.l2
    q_s, q_e, dq_s, dq_e = state.T
    c1, s1, c12, s12 = np.cos(q_s), np.sin(q_s), np.cos(q_s + q_e), np.sin(q_s + q_e)
    position = np.stack([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12], axis=1)
    velocity = np.stack(
        [-l1 * s1 * dq_s - l2 * s12 * (dq_s + dq_e), l1 * c1 * dq_s + l2 * c12 * (dq_s + dq_e)], axis=1
    )
    jacobian = np.zeros((state.shape[0], 2, 4))
    jacobian[:, 0, 0], jacobian[:, 0, 1] = -l1 * s1 - l2 * s12, -l2 * s12
    jacobian[:, 1, 0], jacobian[:, 1, 1] = l1 * c1 + l2 * c12, l2 * c12
    return position, velocity, jacobian


def test_solve_plan_writes_nothing_and_equals_the_stored_run(small_task, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = _files_under(tmp_path)
    result = fittsctl.solve_plan(small_task)
    assert _files_under(tmp_path) == before == []
    assert result.success and result.status == "Solve_Succeeded" and result.task == small_task

    run = run_plan(small_task, tmp_path / "run")
    with h5py.File(tmp_path / "run" / "result.h5") as stored:
        assert stored.attrs["duration"] == result.duration == run.result.duration
        solver = stored["solver"].attrs
        assert (solver["iterations"], solver["return_status"]) == (result.iterations, result.status)
        assert solver["objective"] == pytest.approx(result.objective, rel=1e-12)
        for name, ours in [
            ("time", result.time), ("state", result.state), ("activation", result.activation),
            ("covariance", result.covariance), ("hand/position", result.hand.position),
            ("hand/velocity", result.hand.velocity), ("hand/position_covariance", result.hand.position_covariance),
        ]:
            assert stored[name].shape == ours.shape
            np.testing.assert_allclose(stored[name][:], ours, rtol=0, atol=1e-9, err_msg=name)
    points = small_task.nodes + 1
    assert result.state.shape == (points, 4) and result.activation.shape == (points, 6)
    assert result.hand.position_covariance.shape == (points, 2, 2)


def test_the_plan_summary_is_the_cli_json_without_the_folder(small_task, small_plan, tmp_path):
    run = run_plan(small_task, tmp_path / "run")
    document = run.summary()
    assert list(document) == [*small_plan.summary(), "output", "kept"]
    for key in ("success", "status", "duration", "iterations", "objective"):
        assert small_plan.summary()[key] == document[key]
    assert small_plan.summary()["duration"] == small_plan.time[-1] == small_plan.duration


def test_hand_kinematics_are_the_forward_kinematics_of_the_planned_state(small_task, small_plan):
    nodes = [0, 5, small_task.nodes // 2, small_task.nodes]
    state = small_plan.state[nodes]
    position, velocity, jacobian = _hand_by_hand(small_task, state)
    np.testing.assert_allclose(small_plan.hand.position[nodes], position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(small_plan.hand.velocity[nodes], velocity, rtol=0, atol=1e-12)
    expected_covariance = jacobian @ small_plan.covariance[nodes] @ jacobian.transpose(0, 2, 1)
    np.testing.assert_allclose(small_plan.hand.position_covariance[nodes], expected_covariance, rtol=1e-9, atol=1e-18)
    assert np.allclose(small_plan.hand.position[0], small_task.start.hand, atol=1e-9)
    # the plan ends inside its target, at rest to within its velocity accuracy
    assert np.all(np.abs(small_plan.hand.position[-1] - small_task.target) < small_task.radius)


class _CountingProblem(ocp.ReachingProblem):
    built = 0

    def __init__(self, *args, **kwargs):
        type(self).built += 1
        super().__init__(*args, **kwargs)


def test_a_changed_task_is_solved_on_the_nlp_already_built(small_task, small_plan, monkeypatch):
    monkeypatch.setattr(ocp, "ReachingProblem", _CountingProblem)
    _CountingProblem.built = 0
    smaller = fittsctl.solve_plan(small_task.with_changes(radius=0.02))
    assert _CountingProblem.built == 0
    assert smaller.success and smaller.task.radius == 0.02
    assert smaller.duration > small_plan.duration  # a smaller target takes longer (Fitts' law)
    assert smaller.wall_time_s < smaller.build_time_s == small_plan.build_time_s

    capped = fittsctl.solve_plan(small_task.with_changes(**{"solver.max_iter": 3}))
    assert _CountingProblem.built == 1  # the solver settings are part of the NLP: a new one is built once
    assert not capped.success and capped.status == "Maximum_Iterations_Exceeded" and capped.iterations == 3


def test_solve_mpc_writes_nothing_and_equals_run_mpc_summary(small_task, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = fittsctl.solve_mpc(small_task)
    assert isinstance(result, MpcResult) and _files_under(tmp_path) == []
    run = run_mpc(small_task, tmp_path / "mpc")
    stored = json.loads((tmp_path / "mpc" / "summary.json").read_text())
    ours = result.summary()

    timings = {"build_time_s", "warm_build_time_s", "wall_time_s", "first_plan_solve_time_s", "replan_solve_time_s"}
    assert set(stored) - set(ours) == {"output"}
    for key in set(ours) - timings - {"per_repeat"}:
        assert ours[key] == stored[key], key
    assert [set(entry) - set(mine) for entry, mine in zip(stored["per_repeat"], ours["per_repeat"])] == [{"folder"}] * 2
    for entry, mine in zip(stored["per_repeat"], ours["per_repeat"]):
        assert {key: value for key, value in mine.items() if key not in timings} == {
            key: value for key, value in entry.items() if key not in timings | {"folder"}
        }
    assert (ours["repeats"], ours["seed"]) == (2, 5) and result.reached == [True, True] and result.success
    durations = [repeat.time[-1] for repeat in result.repeats]
    expected = {"mean": pytest.approx(np.mean(durations)), "std": pytest.approx(np.std(durations, ddof=1)), "n": 2}
    assert ours["duration"] == expected
    assert run.result.summary()["per_repeat"][0]["duration"] == ours["per_repeat"][0]["duration"]


def test_each_repeat_holds_its_execution_and_plans_as_stored(small_task, tmp_path):
    result = fittsctl.solve_mpc(small_task)
    run_mpc(small_task, tmp_path / "mpc")
    for repeat in result.repeats:
        with h5py.File(tmp_path / "mpc" / f"repeat-{repeat.repeat:03d}" / "result.h5") as stored:
            for name, ours in [("time", repeat.time), ("state", repeat.state), ("activation", repeat.activation),
                               ("noise", repeat.noise), ("hand/position", repeat.hand.position),
                               ("hand/velocity", repeat.hand.velocity)]:
                np.testing.assert_allclose(stored[name][:], ours, rtol=0, atol=1e-9, err_msg=name)
            assert len(stored["plans"]) == len(repeat.plans) == repeat.replans + 1
            for index, plan in enumerate(repeat.plans):
                group = stored["plans"][f"{index:03d}"]
                assert group.attrs["start_time"] == plan.start_time_s == plan.time[0]
                assert group.attrs["executed_intervals"] == plan.executed_intervals
                assert plan.time[-1] - plan.time[0] == pytest.approx(plan.duration)
                np.testing.assert_allclose(group["state"][:], plan.state, rtol=0, atol=1e-12)
                np.testing.assert_allclose(group["hand/position_covariance"][:], plan.hand.position_covariance, atol=1e-15)
        assert repeat.noise.shape == (repeat.time.size - 1, 6)
        position, velocity, _ = _hand_by_hand(small_task, repeat.state)
        np.testing.assert_allclose(repeat.hand.position, position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(repeat.hand.velocity, velocity, rtol=0, atol=1e-12)
        speed = np.linalg.norm(velocity, axis=1)
        assert (repeat.peak_speed, repeat.peak_speed_time_s) == pytest.approx(parabola_peak(repeat.time, speed))
        for plan in repeat.plans:
            plan_position, _, _ = _hand_by_hand(small_task, plan.state)
            np.testing.assert_allclose(plan.hand.position, plan_position, rtol=0, atol=1e-12)
        assert sum(plan.executed_intervals for plan in repeat.plans) == repeat.time.size - 1
