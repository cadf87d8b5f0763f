"""The compile cache, and compiled plans against the virtual machine's."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
from pathlib import Path

import casadi as ca
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl import compilation, structure
from fittsctl.cli import app
from fittsctl.errors import ConfigError
from fittsctl.formulations import FORMULATIONS
from fittsctl.ocp import ReachingProblem, plan_parameters

runner = CliRunner()


def cubic() -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("cubic", [x], [ca.vertcat(x[0] ** 3 * x[1], ca.sin(x[2]))])


def compile_cubic():
    return compilation.compile_functions("cubic", cubic().serialize(), ["cubic"], lambda: [cubic()])


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv(compilation.CACHE_ENV, str(folder))
    return folder


def test_a_compiled_function_is_cached_and_equals_the_virtual_machine(cache):
    loaded, first = compile_cubic()
    built = []
    again, second = compilation.compile_functions("cubic", cubic().serialize(), ["cubic"], lambda: built.append(1))
    assert first.compiled and not second.compiled and first.file_name == second.file_name and not built
    assert [path.name for path in cache.iterdir()] == [first.file_name]  # no temporary file left behind
    point = np.array([0.3, -1.2, 2.0])
    for function in (loaded["cubic"], again["cubic"]):
        np.testing.assert_array_equal(np.array(function(point)), np.array(cubic()(point)))


def _compile_in_a_process(folder: str, barrier) -> str:
    import os

    os.environ[compilation.CACHE_ENV] = folder

    def build():
        if barrier is not None:
            barrier.wait(timeout=60)  # all three have missed the cache: they compile at the same time
        return [cubic()]

    loaded, record = compilation.compile_functions("cubic", cubic().serialize(), ["cubic"], build)
    return f"{record.file_name} {record.compiled} {float(loaded['cubic'](np.ones(3))[1]):.12f}"


def test_processes_that_compile_at_once_share_one_sound_library(cache):
    context = multiprocessing.get_context("spawn")
    with context.Manager() as manager, context.Pool(3) as pool:
        barrier = manager.Barrier(3)
        outcomes = pool.starmap(_compile_in_a_process, [(str(cache), barrier)] * 3)
    assert len(set(outcomes)) == 1 and outcomes[0].endswith(f"True {np.sin(1.0):.12f}")
    assert [path.name for path in cache.iterdir()] == [outcomes[0].split()[0]]


def _compile_again(folder: str) -> str:
    return _compile_in_a_process(folder, None)


def test_a_library_that_does_not_load_is_compiled_again(cache):
    _, first = compile_cubic()
    library = cache / first.file_name
    library.unlink()  # a new file, not the one this process has loaded
    library.write_bytes(b"truncated by a crash")
    with multiprocessing.get_context("spawn").Pool(1) as pool:  # a fresh process, which has loaded nothing
        outcome = pool.apply(_compile_again, (str(cache),))
    assert outcome == f"{first.file_name} True {np.sin(1.0):.12f}"


def test_the_jacobian_alone_is_compiled_with_the_limited_memory_hessian(arm, reach_task, cache):
    from fittsctl.structure import derivative_functions
    from fittsctl.transcription import TrapezoidalTranscription

    transcription = TrapezoidalTranscription(arm, 6, FORMULATIONS["open-loop"].for_task(arm, reach_task))
    evaluation = derivative_functions(transcription, reach_task.solver.model_copy(update={"hessian": "limited-memory"}))
    assert evaluation.compiled and set(evaluation.functions) == {"jac_g"}


def test_compiler_failure_is_a_compile_error(cache, monkeypatch):
    monkeypatch.setenv(compilation.FLAGS_ENV, "-no-such-flag-for-any-compiler")
    with pytest.raises(compilation.CompileError, match="failed"):
        compile_cubic()
    assert not list(cache.glob("*.so")) and not list(cache.glob(".compiling-*"))


def test_without_a_compiler_auto_runs_the_virtual_machine_and_always_is_refused(arm, reach_task, monkeypatch):
    monkeypatch.setattr(compilation, "compiler", lambda: None)
    formulation = FORMULATIONS["open-loop"].for_task(arm, reach_task)
    auto = ReachingProblem(arm, 6, reach_task.solver, formulation)
    assert not auto.evaluation.compiled and "no C compiler" in auto.evaluation.reason
    with pytest.raises(ConfigError, match=r"compile: always, but no C compiler"):
        ReachingProblem(arm, 6, reach_task.solver.model_copy(update={"compile": "always"}), formulation)


def test_cache_info_and_clear(cache):
    compile_cubic()
    info = runner.invoke(app, ["cache", "info", "--json"])
    assert info.exit_code == 0, info.output
    document = json.loads(info.output)
    assert document["folder"] == str(cache) and [entry["name"] for entry in document["libraries"]] == [
        path.name for path in cache.glob("*.so")
    ]
    assert document["total_bytes"] == sum(path.stat().st_size for path in cache.glob("*.so")) > 0
    cleared = runner.invoke(app, ["cache", "clear"])
    assert cleared.exit_code == 0 and "removed 1 libraries" in cleared.output
    assert not list(cache.glob("*.so"))


def solve_both_ways(arm, task, formulation: str):
    """The example reach solved on the virtual machine (``compile: never``) and compiled (``always``)."""
    solutions = {}
    for setting in ("never", "always"):
        solver = task.solver.model_copy(update={"compile": setting})
        problem = ReachingProblem(arm, task.intervals, solver, FORMULATIONS[formulation].for_task(arm, task))
        assert problem.evaluation.compiled == (setting == "always")
        parameters = plan_parameters(task)
        solutions[setting] = (problem, problem.solve(parameters, problem.initial_guess(parameters, task.initial_guess)))
    return solutions


def assert_same_plan(never, compiled):
    assert never.success and compiled.success
    assert abs(compiled.duration - never.duration) <= 1e-6 * never.duration
    assert abs(compiled.iterations - never.iterations) <= 2
    np.testing.assert_allclose(compiled.state, never.state, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(compiled.covariance, never.covariance, rtol=1e-4, atol=1e-12)


def test_compiled_open_loop_plan_equals_the_virtual_machines(arm, reach_task, tmp_path):
    solutions = solve_both_ways(arm, reach_task, "open-loop")
    assert_same_plan(solutions["never"][1], solutions["always"][1])
    problem, plan = solutions["always"]
    # a warm-started replan, as in MPC: the same on both paths too
    parameters = dataclasses.replace(plan_parameters(reach_task), start_state=plan.state[4], start_activation=plan.activation[4])
    replans = [p.solve(parameters, p.shifted_start(s, plan.time[4], parameters), warm=True) for p, s in solutions.values()]
    assert_same_plan(*replans)
    # the run records which path it took
    from fittsctl.storage import write_plan_group

    with h5py.File(tmp_path / "result.h5", "w") as result:
        write_plan_group(result, problem, plan)
    with h5py.File(tmp_path / "result.h5") as result:
        attributes = result["solver"].attrs
        assert attributes["evaluation"] == "compiled" and attributes["compiled_library"].endswith(".so")
        assert 0 < attributes["evaluation_time_s"] < attributes["solve_time_s"]


@pytest.mark.slow
def test_compiled_feedback_plan_equals_the_virtual_machines(arm, reach_task):
    task = reach_task.with_changes(formulation="feedback")
    solutions = solve_both_ways(arm, task, "feedback")
    assert_same_plan(solutions["never"][1], solutions["always"][1])
    np.testing.assert_allclose(solutions["always"][1].feedback.gain, solutions["never"][1].feedback.gain, rtol=1e-4, atol=1e-6)


def test_a_sweep_compiles_once_before_its_workers_start(cache, tmp_path):
    from fittsctl.config import load_sweep_config
    from fittsctl.sweep import run_sweep
    from fittsctl.trials import enumerate_trials

    from tests.conftest import CONFIGS, QUICK

    sweep_file = tmp_path / "fitts-quick.yaml"
    sweep_file.write_text(QUICK.read_text().replace("model: model.yaml", f"model: {CONFIGS / 'model.yaml'}")
                          .replace("nodes: 40", "nodes: 14"))  # an NLP no other test compiles
    sweep = load_sweep_config(sweep_file)
    run = run_sweep(sweep, enumerate_trials(sweep, sweep_file), tmp_path / "sweep", workers=2)
    assert run.failed == 0
    results = sorted((tmp_path / "sweep" / "trials").glob("plan-*/result.h5"))
    assert len(results) == 4 and len(list(cache.glob("*.so"))) == 1
    for path in results:
        with h5py.File(path) as result:
            # every worker loaded the library that the sweep compiled before starting them
            assert result["solver"].attrs["evaluation"] == "compiled" and result["solver"].attrs["compiled_cached"]
