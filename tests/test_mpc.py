"""Online MPC: real replans on the noisy arm, reproducibility, recorded failures and the run folder."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.control.mpc import ModelPredictiveController
from fittsctl.control.simulation import ArmSimulator
from fittsctl.errors import ConfigError
from fittsctl.runs.stages import run_mpc
from tests.conftest import CONFIGS

REACH = str(CONFIGS / "reach.yaml")


def _task(*overrides: str):
    return load_task(REACH, overrides=list(overrides))


def _inside_stop_region(model, task, state) -> bool:
    position = np.array(model.hand_position(state)).ravel()
    velocity = np.array(model.hand_velocity(state)).ravel()
    return bool(np.all(np.abs(position - task.target) < task.radius) and np.all(np.abs(velocity) < task.velocity_accuracy))


@pytest.fixture(scope="module")
def noisy_run(tmp_path_factory):
    return run_mpc(_task("mpc.repeats=3", "mpc.seed=7"), tmp_path_factory.mktemp("mpc") / "run")


def test_noise_free_mpc_needs_at_most_a_couple_of_replans(arm, problem):
    task = _task("motor_noise_std=0")
    execution = ModelPredictiveController(problem, task).execute(np.random.default_rng(0))
    assert execution.reached and execution.replans <= 2
    assert np.all(execution.noise == 0)
    assert _inside_stop_region(arm, task, execution.state[-1])


def test_noisy_reaches_end_in_the_stop_region_and_only_there(arm, noisy_run, problem):
    task = _task()
    for execution in noisy_run.executions:
        assert execution.reached and execution.status.startswith("reached")
        assert _inside_stop_region(arm, task, execution.state[-1])
        assert not any(_inside_stop_region(arm, task, state) for state in execution.state[:-1])
        assert all(record.solution.success for record in execution.plans)
        assert execution.duration == pytest.approx(execution.time[-1])


def test_stored_noise_has_the_discrete_variance(noisy_run):
    standardized = []
    for execution in noisy_run.executions:
        dt = np.diff(execution.time)
        standardized.append(execution.noise * np.sqrt(dt)[:, None] / 0.036)
    values = np.concatenate(standardized).ravel()
    assert len(values) > 300
    # variance 1 within about four standard errors of a variance estimate
    assert abs(values.var() - 1.0) < 4 * math.sqrt(2 / len(values))
    assert abs(values.mean()) < 4 / math.sqrt(len(values))


def test_executed_plans_respect_t_iter(noisy_run):
    for execution in noisy_run.executions:
        for record in execution.plans[:-1]:
            dt = record.solution.duration / 40
            assert record.executed_intervals == min(math.ceil(0.1 / dt - 1e-9), 40)


@pytest.mark.slow
def test_same_seed_is_bit_identical_and_repeats_differ(noisy_run, tmp_path: Path):
    again = run_mpc(_task("mpc.repeats=2", "mpc.seed=7"), tmp_path / "again")
    for first, second in zip(noisy_run.executions, again.executions):
        assert np.array_equal(first.state, second.state) and np.array_equal(first.noise, second.noise)
    one, two = noisy_run.executions[:2]
    assert not np.array_equal(one.noise[:5], two.noise[:5])
    other_seed = run_mpc(_task("mpc.repeats=1", "mpc.seed=8"), tmp_path / "other")
    assert not np.array_equal(other_seed.executions[0].noise[:5], one.noise[:5])


def test_repeat_folder_config_reproduces_that_repeat(noisy_run, tmp_path: Path):
    repeat_config = noisy_run.out_dir / "repeat-001" / "config.yaml"
    alone = run_mpc(load_task(repeat_config), tmp_path / "alone")
    assert [p.name for p in sorted(alone.out_dir.iterdir())] == [".fittsctl.json", "repeat-001", "summary.json"]
    assert np.array_equal(alone.executions[0].state, noisy_run.executions[1].state)


def test_reintegrating_the_stored_controls_and_noise_reproduces_the_stored_states(arm, noisy_run, problem):
    simulator = ArmSimulator(arm)
    with h5py.File(noisy_run.out_dir / "repeat-002" / "result.h5") as result:
        time, state = result["time"][:], result["state"][:]
        activation, noise = result["activation"][:], result["noise"][:]
    replayed = state[0]
    for i in range(len(time) - 1):
        replayed = simulator.step(replayed, activation[i], activation[i + 1], noise[i], time[i + 1] - time[i])
        np.testing.assert_allclose(replayed, state[i + 1], rtol=1e-9, atol=1e-9)


def test_run_folder_layout_and_summary(noisy_run):
    folder = noisy_run.out_dir
    assert sorted(p.name for p in folder.iterdir()) == [".fittsctl.json", "repeat-000", "repeat-001", "repeat-002", "summary.json"]
    summary = json.loads((folder / "summary.json").read_text())
    durations = [execution.duration for execution in noisy_run.executions]
    assert summary["reached"] == 3 and summary["duration"]["mean"] == pytest.approx(np.mean(durations))
    assert summary["duration"]["std"] == pytest.approx(np.std(durations, ddof=1))
    with h5py.File(folder / "repeat-000" / "result.h5") as result:
        attrs = result.attrs
        assert attrs["mode"] == "mpc" and attrs["reached"] and attrs["success"] and attrs["seed"] == 7
        assert attrs["replans"] == len(result["plans"]) - 1 == noisy_run.executions[0].replans
        steps = len(result["time"]) - 1
        assert result["noise"].shape == (steps, 6) and result["state"].shape == (steps + 1, 4)
        assert result["hand/position"].shape == (steps + 1, 2) and result["noise"].attrs["units"] == "1"
        second = result["plans/001"]
        assert second.attrs["start_time"] > 0 and second.attrs["return_status"] == "Solve_Succeeded"
        assert second["plan_time"][0] == pytest.approx(second.attrs["start_time"])
        assert second["covariance"].shape == (41, 4, 4) and second["solver"].attrs["iterations"] > 0
        # a replan starts from the executed state at its start time
        node = int(np.argmin(np.abs(result["time"][:] - second.attrs["start_time"])))
        np.testing.assert_allclose(second["state"][0], result["state"][node], atol=1e-12)


def test_long_reach_replans_and_converges(tmp_path: Path):
    run = run_mpc(_task("target=[0.1, 0.6]", "mpc.repeats=2"), tmp_path / "long")
    for execution in run.executions:
        assert execution.reached and execution.failed_replans == 0
        assert execution.replans >= 2 and len(execution.plans) >= 3
    assert max(execution.replans for execution in run.executions) >= 3


class _FailingReplans:
    """A plan NLP whose warm-started replans (with ``cold``, every solve after the first plan's) report failure,
    as IPOPT would after max_iter."""

    def __init__(self, problem, failures: int, cold: bool = False):
        self._problem, self.failures, self.cold, self.solves = problem, failures, cold, []

    def __getattr__(self, name):
        return getattr(self._problem, name)

    def solve(self, parameters, start, warm=False, ipopt=None):
        solution = self._problem.solve(parameters, start, warm, ipopt)
        self.solves.append(warm)
        if (warm or (self.cold and len(self.solves) > 1)) and self.failures > 0:
            self.failures -= 1
            return dataclasses.replace(solution, success=False, return_status="Maximum_Iterations_Exceeded")
        return solution


def test_failed_replan_continues_the_previous_plan(problem):
    task = _task("target=[0.1, 0.6]")
    controller = ModelPredictiveController(_FailingReplans(problem, failures=1), task)
    execution = controller.execute(np.random.default_rng(1))
    assert execution.failed_replans == 1 and not execution.plans[1].solution.success
    assert execution.plans[1].executed_intervals == 0
    first_chunk = math.ceil(0.1 / (execution.plans[0].solution.duration / 40) - 1e-9)
    assert execution.plans[0].executed_intervals > first_chunk
    assert execution.reached and "failed replan" in execution.status


def test_no_usable_plan_left_fails_the_run(problem, monkeypatch):
    """Every replan fails and the stop region is never entered: the first plan runs to its end, then the
    run fails with the reason recorded."""
    task = _task("mpc.replan_interval=0.05")
    controller = ModelPredictiveController(_FailingReplans(problem, failures=10**6, cold=True), task)
    monkeypatch.setattr(controller, "_in_stop_region", lambda state: False)
    execution = controller.execute(np.random.default_rng(1))
    assert not execution.reached and execution.status.startswith("no usable plan")
    assert execution.plans[0].executed_intervals == 40 and len(execution.time) == 41
    assert execution.failed_replans == execution.replans >= 2


def test_a_replan_that_fails_when_the_plan_has_ended_is_solved_once_more_cold(problem, monkeypatch):
    """Warm replans fail; mid-plan the plan goes on, and at its end the same guess is solved cold, recorded
    beside the failed warm solve, and executed."""
    task = _task("mpc.replan_interval=0.05", "mpc.max_replans=8")
    failing = _FailingReplans(problem, failures=10**6)
    controller = ModelPredictiveController(failing, task)
    monkeypatch.setattr(controller, "_in_stop_region", lambda state: False)
    execution = controller.execute(np.random.default_rng(1))
    assert not execution.reached and execution.replans <= 8
    assert execution.plans[0].executed_intervals == 40
    cold = [index for index, warm in enumerate(failing.solves) if not warm][1:]
    assert cold, failing.solves
    for index in cold:
        failed, retried = execution.plans[index - 1], execution.plans[index]
        assert not failed.solution.success and retried.solution.success
        assert failed.start_time_s == retried.start_time_s and retried.executed_intervals > 0
    assert all(not plan.solution.success for index, plan in enumerate(execution.plans[1:], 1) if index not in cold)


def test_not_reached_is_written_and_exits_3(tmp_path: Path):
    result = CliRunner().invoke(
        app,
        ["mpc", REACH, "--out", str(tmp_path), "--repeats", "1", "--set", "mpc.max_replans=0",
         "--set", "mpc.replan_interval=0.02", "--json"],
    )
    assert result.exit_code == 3, result.output
    summary = json.loads(result.stdout)
    assert summary["reached"] == 0 and "not reached after 0 replans" in summary["per_repeat"][0]["status"]
    with h5py.File(tmp_path / "repeat-000" / "result.h5") as written:
        assert not written.attrs["reached"] and not written.attrs["success"]


@pytest.mark.parametrize(
    "override, expected",
    [
        ("mpc.replan_interval=0", "--set: mpc.replan_interval: 0: Input should be greater than 0"),
        ("mpc.repeats=0", "--set: mpc.repeats: 0: Input should be greater than or equal to 1"),
        ("mpc.integrator=euler", "--set: mpc.integrator: 'euler'"),
        ("mpc.seed=-1", "--set: mpc.seed: -1"),
        ("mpc.horizon=3", "--set: mpc.horizon: unknown key"),
    ],
)
def test_bad_mpc_settings_are_one_line_and_exit_2(tmp_path: Path, override: str, expected: str):
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        _task(override)
    result = CliRunner().invoke(app, ["mpc", REACH, "--out", str(tmp_path / "x"), "--set", override])
    assert result.exit_code == 2 and expected in result.stderr and "Traceback" not in result.output


def test_cli_repeats_and_seed_options(tmp_path: Path):
    result = CliRunner().invoke(app, ["mpc", REACH, "--out", str(tmp_path), "--repeats", "1", "--seed", "5", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["repeats"] == 1 and summary["seed"] == 5 and summary["success"]
    assert CliRunner().invoke(app, ["mpc", REACH, "--out", str(tmp_path), "--repeats", "0"]).exit_code == 2


def test_integration_failure_of_the_executed_system_is_a_recorded_result(problem, monkeypatch):
    task = _task("mpc.repeats=1")
    controller = ModelPredictiveController(problem, task)
    calls = {"n": 0}
    real_step = controller.simulator.step

    def failing_step(*arguments):
        calls["n"] += 1
        if calls["n"] == 5:
            raise RuntimeError("Error in Function::call for 'trapezoid_newton'\nrootfinder did not converge")
        return real_step(*arguments)

    monkeypatch.setattr(controller.simulator, "step", failing_step)
    execution = controller.execute(np.random.default_rng(0))
    assert not execution.reached and execution.status.startswith("executed system: integration failed at t = ")
    assert "rootfinder did not converge" in execution.status and len(execution.time) == 5


@pytest.mark.slow
def test_replans_work_with_the_limited_memory_hessian(tmp_path: Path):
    """The warm-start solver reuses only the derivative functions the cold one has (no exact Hessian here)."""
    run = run_mpc(_task("solver.hessian=limited-memory", "mpc.repeats=1", "mpc.max_replans=1",
                        "mpc.replan_interval=0.05"), tmp_path / "lbfgs")
    execution = run.executions[0]
    assert len(execution.plans) >= 2 and execution.plans[1].solution.iterations > 0


def test_force_with_fewer_repeats_leaves_no_stale_repeat(tmp_path: Path):
    from fittsctl.analysis.fitting import read_records

    run_mpc(_task("mpc.repeats=2"), tmp_path / "run")
    run_mpc(_task("mpc.repeats=1"), tmp_path / "run", force=True)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [".fittsctl.json", "repeat-000", "summary.json"]
    records = read_records([tmp_path / "run"])
    assert len(records) == 1 and records[0].repeats == 1


def test_a_replan_interval_shorter_than_an_interval_still_executes_one_interval_per_plan(tmp_path: Path):
    task = _task("mpc.replan_interval=1e-300", "mpc.max_replans=3", "mpc.repeats=1")
    run = run_mpc(task, tmp_path / "run")
    assert [record.executed_intervals for record in run.executions[0].plans if record.solution.success][:3] == [1, 1, 1]


def test_a_repeat_whose_first_plan_is_infeasible_is_a_readable_recorded_failure(tmp_path: Path):
    """r = 1.2 cm at A = 15 cm is infeasible open loop: the repeat executes nothing (its start alone), is
    written as not reached, and every reader takes it as a failure rather than a corrupt file."""
    from fittsctl.analysis.dataset import load_run
    from fittsctl.analysis.fitting import read_records
    from fittsctl.runs.storage import read_run

    task = load_task(CONFIGS / "reach.yaml", None, ["radius=0.012", "mpc.repeats=1"])
    run = run_mpc(task, tmp_path / "mpc")
    assert not run.reached and run.summary.per_repeat[0].status.startswith("first plan failed")
    stored = read_run(tmp_path / "mpc" / "repeat-000", with_plans=True)
    assert stored.trajectory.time.shape == (1,) and not stored.attrs["reached"] and len(stored.plans) == 1
    (record,) = read_records([tmp_path / "mpc"])
    assert record.durations == [] and record.failure.startswith("not reached: first plan failed")
    row = load_run(tmp_path / "mpc")
    assert row.sizes["trial"] == 1 and not bool(row["success"].item()) and int(row["n_points"].item()) == 1


@pytest.mark.parametrize("estimator", ["true-state", "ekf"])
def test_mpc_of_the_feedback_formulation_is_refused_with_either_estimator(tmp_path: Path, estimator: str):
    result = CliRunner().invoke(app, ["mpc", REACH, "--out", str(tmp_path / "run"), "--set", "formulation=feedback",
                                      "--set", f"mpc.estimator={estimator}"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1 and "--set: formulation: feedback: MPC replans open-loop plans" in result.stderr
    assert not (tmp_path / "run").exists()
    feedback_file = tmp_path / "feedback.yaml"  # the same, written in the task file: the file is named
    feedback_file.write_text(Path(REACH).read_text().replace("model: model.yaml", f"model: {Path(REACH).parent / 'model.yaml'}")
                             + "formulation: feedback\n")
    from_file = CliRunner().invoke(app, ["mpc", str(feedback_file), "--out", str(tmp_path / "run"), "--set", f"mpc.estimator={estimator}"])
    assert from_file.exit_code == 2 and f"{feedback_file}: formulation: feedback: MPC replans" in from_file.stderr
    with pytest.raises(ConfigError, match="formulation: feedback: MPC replans open-loop plans"):
        run_mpc(_task("formulation=feedback", f"mpc.estimator={estimator}"), tmp_path / "api")
