"""The compile cache, and compiled plans against the virtual machine's."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import logging
import multiprocessing
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import casadi as ca
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.errors import ConfigError
from fittsctl.ocp import compilation, problem as ocp, structure
from fittsctl.ocp.formulations import FORMULATIONS
from fittsctl.ocp.problem import ReachingProblem, plan_parameters
from tests.conftest import CONFIGS, QUICK

runner = CliRunner()
REACH = str(CONFIGS / "reach.yaml")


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
    record = Path(first.file_name).with_suffix(".json").name
    assert sorted(path.name for path in cache.iterdir()) == [record, first.file_name]  # no temporary file left behind
    written = json.loads((cache / record).read_text())
    assert written["sha256"] == hashlib.sha256((cache / first.file_name).read_bytes()).hexdigest()
    assert written["bytes"] == (cache / first.file_name).stat().st_size and written["functions"] == ["cubic"]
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
    library = outcomes[0].split()[0]
    assert sorted(path.name for path in cache.iterdir()) == [Path(library).with_suffix(".json").name, library]
    compilation.verify_library(cache / library)  # the record holds the sha256 of the library published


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
    from fittsctl.ocp.structure import derivative_functions
    from fittsctl.ocp.transcription import TrapezoidalTranscription

    transcription = TrapezoidalTranscription(arm, 6, FORMULATIONS["open-loop"].for_task(arm, reach_task))
    evaluation = derivative_functions(transcription, reach_task.solver.model_copy(update={"hessian": "limited-memory"}))
    assert evaluation.compiled and set(evaluation.functions) == {"jac_g"}


def test_compiler_failure_is_a_compile_error(cache, monkeypatch):
    monkeypatch.setenv(compilation.FLAGS_ENV, "-O0 -march=no-such-cpu")  # allowed, but no compiler knows it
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
    assert not list(cache.glob("*.so")) and not list(cache.glob("*.json"))


def test_cache_info_says_what_each_library_is_for(arm, reach_task, cache):
    from fittsctl.ocp.structure import derivative_functions
    from fittsctl.ocp.transcription import TrapezoidalTranscription

    transcription = TrapezoidalTranscription(arm, 6, FORMULATIONS["open-loop"].for_task(arm, reach_task))
    evaluation = derivative_functions(transcription, reach_task.solver.model_copy(update={"compile": "always"}))
    library = cache / evaluation.library
    shutil.copy(library, cache / "plan-open-loop-n6-0123456789abcdef01234567.so")  # no record: not fittsctl's
    info = runner.invoke(app, ["cache", "info", "--json"])
    assert info.exit_code == 0, info.output
    entries = {entry["name"]: entry for entry in json.loads(info.stdout)["libraries"]}
    entry = entries[library.name]
    # the library serves every value of the model's parameters: its record names the model's kind, no values
    assert (entry["formulation"], entry["intervals"], entry["hessian"], entry["flags"], entry["model"], entry["model_sha256"]) == (
        "open-loop", 6, "exact", ["-O0"], "arm26", None)
    assert entry["sha256"] == hashlib.sha256(library.read_bytes()).hexdigest() and entry["bytes"] == library.stat().st_size
    assert entry["created"].endswith("+00:00")
    assert entries["plan-open-loop-n6-0123456789abcdef01234567.so"]["about"] == compilation.UNKNOWN_LIBRARY
    plain = runner.invoke(app, ["cache", "info"])
    assert plain.exit_code == 0
    lines = plain.stdout.splitlines()
    described = lines[lines.index(f"  {library.name}  {library.stat().st_size / 1e6:.1f} MB") + 1]
    assert described == (f"      open-loop (noise linearization {reach_task.noise_linearization}), N = 6, model arm26, exact Hessian, "
                         f"-O0, created {entry['created'][:16].replace('T', ' ')} UTC")
    assert f"      {compilation.UNKNOWN_LIBRARY}" in lines


def _tamper(path: Path) -> None:
    """Replace ``path`` by a copy with one byte changed (a new file: this process may have loaded the old one)."""
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.unlink()
    path.write_bytes(bytes(data))


def test_a_library_that_does_not_match_its_recorded_sha256_is_compiled_again(cache):
    _, first = compile_cubic()
    _tamper(cache / first.file_name)
    with pytest.raises(compilation.CompileError, match="does not match the sha256"):
        compilation.verify_library(cache / first.file_name)
    with multiprocessing.get_context("spawn").Pool(1) as pool:  # a fresh process, which has loaded nothing
        outcome = pool.apply(_compile_again, (str(cache),))
    assert outcome == f"{first.file_name} True {np.sin(1.0):.12f}"
    compilation.verify_library(cache / first.file_name)


def test_compile_choice_by_expected_solves(monkeypatch):
    monkeypatch.delenv(compilation.BACKGROUND_ENV, raising=False)
    choice = compilation.compile_choice
    assert choice("auto", 1, 75) == compilation.IN_BACKGROUND and choice("auto", 75, 75) == compilation.COMPILE_FIRST
    assert choice("always", 1, 75) == compilation.COMPILE_FIRST and choice("never", 10**6, 75) == compilation.NOT_COMPILED
    monkeypatch.setenv(compilation.BACKGROUND_ENV, "0")
    assert choice("auto", 1, 75) == compilation.COMPILE_FIRST


def test_the_solves_a_run_expects(reach_task, new_process):
    feedback = reach_task.with_changes(formulation="feedback")
    assert ocp.expected_solves(reach_task) == 1 and ocp.expected_solves(feedback) == 2
    assert ocp.expected_solves(reach_task.with_changes(planning={"starts": 20})) == 20
    # three repeats of the first plan and ceil(0.3 s / 0.1 s) = 3 replans
    assert ocp.expected_solves(reach_task, "mpc") == 3 * (1 + 3)
    solves = ocp.expect_solves([(feedback, "plan")] * 3)
    open_loop_key = ocp._problem_key(reach_task)
    assert solves[ocp._problem_key(feedback)][1] == 6 and solves[open_loop_key][1] == 3  # the open-loop first guesses
    assert ocp._expected[open_loop_key] == 3  # registered with this process, for problem_for


def slow_compiler(folder: Path, release: Path) -> Path:
    """A C compiler that compiles only once ``release`` exists (at most a minute later): ``gcc`` behind a gate.
    It creates ``release``'s sibling ``compiling`` when it starts."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    script = folder / "gated-cc"
    script.write_text(f"""#!/bin/sh
case "$1" in --version|-dumpmachine) exec {gcc} "$@";; esac
touch "{release.parent / 'compiling'}"
i=0
while [ ! -e "{release}" ] && [ $i -lt 6000 ]; do sleep 0.01; i=$((i + 1)); done
exec {gcc} "$@"
""")
    script.chmod(0o755)
    return script


@pytest.fixture
def gated_compiler(tmp_path, monkeypatch) -> Path:
    """``$CC`` is :func:`slow_compiler`; returns the file whose creation lets it compile."""
    release = tmp_path / "release"
    monkeypatch.setenv("CC", str(slow_compiler(tmp_path, release)))
    compilation.compiler.cache_clear()
    yield release
    compilation.compiler.cache_clear()


@pytest.fixture
def new_process(monkeypatch):
    """This process as a new one: no NLP built, no solves expected; a function that forgets them again."""
    def forget():
        monkeypatch.setattr(ocp, "_problems", {})
        monkeypatch.setattr(ocp, "_expected", {})
    forget()
    return forget


class _OnMessage(logging.Handler):
    """Calls ``action`` on the first notice of logger ``fittsctl`` that contains ``text``."""

    def __init__(self, text: str, action):
        super().__init__()
        self.text, self.action, self.messages = text, action, []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())
        if self.text in record.getMessage() and self.action is not None:
            action, self.action = self.action, None
            action()


@pytest.fixture
def on_message():
    """Install an :class:`_OnMessage` on logger ``fittsctl``, which then passes its notices (INFO)."""
    logger = logging.getLogger("fittsctl")
    level = logger.level
    logger.setLevel(logging.INFO)
    handlers = []

    def install(text: str, action=None) -> _OnMessage:
        handler = _OnMessage(text, action)
        logger.addHandler(handler)
        handlers.append(handler)
        return handler

    yield install
    for handler in handlers:
        logger.removeHandler(handler)
    logger.setLevel(level)


def test_a_foreground_compile_says_every_interval_how_long_it_has_taken(cache, tmp_path, monkeypatch, gated_compiler,
                                                                       new_process, on_message):
    monkeypatch.setattr(compilation, "NOTICE_EVERY_S", 0.01)
    on_message("elapsed", gated_compiler.touch)  # the compiler runs until the first repeated notice
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "run"), "--set", "nodes=6", "--set", "solver.compile=always"])
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert f"compiling plan-open-loop-n6's derivatives to C (once; cached in {cache})" in lines
    repeated = rf"compiling plan-open-loop-n6's derivatives to C: \d+s elapsed \(once; cached in {re.escape(str(cache))}\)"
    assert any(re.fullmatch(repeated, line) for line in lines), lines
    assert not any("half a minute" in line for line in lines)


def _wait_for_background_compiles() -> list[int]:
    """Wait for the background compiles this process started to end; their exit codes."""
    codes = [process.wait(timeout=600) for process in compilation._background]
    compilation._background.clear()
    return codes


def _solver_attributes(folder: Path) -> dict:
    with h5py.File(folder / "result.h5") as result:
        return dict(result["solver"].attrs) | {"duration": float(result.attrs["duration"])}


def test_a_one_off_plan_solves_while_its_library_compiles_in_the_background(cache, tmp_path, monkeypatch, gated_compiler,
                                                                           new_process):
    monkeypatch.setenv(compilation.BACKGROUND_ENV, "1")
    plan = ["plan", REACH, "--set", "nodes=6", "--json", "--out"]
    first = runner.invoke(app, [*plan, str(tmp_path / "first")])
    assert first.exit_code == 0, first.output
    assert json.loads(first.stdout)["success"]
    assert "compile to C in the background" in first.stderr and "compiling plan-open-loop" not in first.stderr
    attributes = _solver_attributes(tmp_path / "first")
    assert attributes["evaluation"] == "virtual machine" and attributes["compiled_library"] == ""
    started = re.search(r"compiling in the background for later runs \(started in process (\d+)\)", attributes["evaluation_reason"])
    assert started and attributes["evaluation_reason"].startswith("one-off run (1 solve expected, compiling first repays from 75)")
    assert not list(cache.glob("*.so"))  # the compiler waits for the gate

    new_process()
    second = runner.invoke(app, [*plan, str(tmp_path / "second")])  # while the first one's compile is under way
    assert second.exit_code == 0, second.output
    assert f"(under way in process {started[1]})" in _solver_attributes(tmp_path / "second")["evaluation_reason"]
    assert len(compilation._background) == 1  # no second compile of the same library

    gated_compiler.touch()
    assert _wait_for_background_compiles() == [0]
    assert not list(cache.glob(".compiling-*"))
    [library] = cache.glob("plan-open-loop-n6-*.so")
    compilation.verify_library(library)

    new_process()
    third = runner.invoke(app, [*plan, str(tmp_path / "third")])
    assert third.exit_code == 0, third.output
    compiled = _solver_attributes(tmp_path / "third")
    assert compiled["evaluation"] == "compiled" and compiled["compiled_cached"] and compiled["compiled_library"] == library.name
    # the same functions, compiled: the same optimum
    assert abs(compiled["duration"] - attributes["duration"]) <= 1e-6 * attributes["duration"]
    assert abs(int(compiled["iterations"]) - int(attributes["iterations"])) <= 2


def test_a_process_on_the_virtual_machine_loads_the_library_once_its_background_compile_publishes_it(
        cache, monkeypatch, gated_compiler, new_process, reach_task):
    monkeypatch.setenv(compilation.BACKGROUND_ENV, "1")
    task = reach_task.with_changes(nodes=6)
    first = ocp.problem_for(task, 1)
    assert not first.evaluation.compiled and first.evaluation.background.startswith("started in process")
    assert ocp.problem_for(task, 1) is first  # nothing published yet: the same problem
    gated_compiler.touch()
    assert _wait_for_background_compiles() == [0]
    loaded = ocp.problem_for(task, 1)  # a notebook's next solve
    assert loaded is not first and loaded.evaluation.compiled and loaded.evaluation.cached
    assert ocp.problem_for(task, 1) is loaded


@pytest.fixture
def failing_compiler(tmp_path, monkeypatch) -> None:
    """``$CC`` answers ``--version`` as gcc does but fails on every compile, saying why."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    script = tmp_path / "failing-cc"
    script.write_text(f"""#!/bin/sh
case "$1" in --version|-dumpmachine) exec {gcc} "$@";; esac
echo "code.c:1: error: no room for this" >&2
exit 1
""")
    script.chmod(0o755)
    monkeypatch.setenv("CC", str(script))
    compilation.compiler.cache_clear()
    yield
    compilation.compiler.cache_clear()


def test_a_failed_background_compile_is_said_once_and_not_started_again(cache, tmp_path, monkeypatch, failing_compiler,
                                                                        new_process):
    monkeypatch.setenv(compilation.BACKGROUND_ENV, "1")
    plan = ["plan", REACH, "--set", "nodes=6", "--json", "--out"]
    first = runner.invoke(app, [*plan, str(tmp_path / "first")])
    assert first.exit_code == 0, first.output
    assert _wait_for_background_compiles() == [1]
    [note] = cache.glob("plan-open-loop-n6-*.failed")
    assert not list(cache.glob("*.so")) and not list(cache.glob(".compiling-*"))

    new_process()
    compilation._noted.clear()
    second = runner.invoke(app, [*plan, str(tmp_path / "second")])
    assert second.exit_code == 0 and json.loads(second.stdout)["success"]
    assert not compilation._background  # the same compile is not started again
    said = [line for line in second.stderr.splitlines() if "background compile" in line]
    assert len(said) == 1 and "was not started: it failed" in said[0] and "error: no room for this" in said[0]
    assert "not started: it failed" in _solver_attributes(tmp_path / "second")["evaluation_reason"]

    # cache clear removes what fittsctl wrote there, the failure note included, and nothing else
    (cache / "notes.json").write_text("{}")
    (cache / "someone-elses.so").write_bytes(b"")
    assert runner.invoke(app, ["cache", "clear"]).exit_code == 0
    assert not note.exists() and (cache / "notes.json").exists() and (cache / "someone-elses.so").exists()


def _start_cubic_in_background() -> tuple[int, Path]:
    loaded, record = compilation.compile_functions("cubic", cubic().serialize(), ["cubic"], lambda: [cubic()], in_background=True)
    assert loaded is None
    pid = int(re.fullmatch(r"started in process (\d+)", record.background)[1])
    [folder] = compilation.cache_folder().glob(".compiling-cubic-*")
    return pid, folder


@pytest.mark.parametrize("ending", ["killed", "terminated", "past its limit"])
def test_a_background_compile_that_ends_early_leaves_no_library(cache, monkeypatch, gated_compiler, ending):
    if ending == "past its limit":
        monkeypatch.setattr(compilation, "BACKGROUND_LIMIT_S", 1.0)
    pid, folder = _start_cubic_in_background()
    assert json.loads((folder / compilation.OWNER_FILE).read_text())["pid"] == pid
    process = compilation._background[0]
    started = gated_compiler.parent / "compiling"
    for _ in range(6000):  # until the process runs its compiler (it has set its signal handlers)
        if started.exists() or process.poll() is not None:
            break
        compilation.time.sleep(0.01)
    if ending == "killed":
        process.send_signal(signal.SIGKILL)  # as by the OOM killer: nothing of its own runs
    elif ending == "terminated":
        process.send_signal(signal.SIGTERM)
    assert _wait_for_background_compiles() != [0]
    assert not list(cache.glob("*.so"))
    assert folder.exists() == (ending == "killed")  # otherwise the process removed its folder itself
    gated_compiler.touch()
    loaded, record = compile_cubic()  # the next compile of the library removes the folder of the dead process
    assert record.compiled and not folder.exists() and float(loaded["cubic"](np.ones(3))[1]) == pytest.approx(np.sin(1.0))


def test_a_compile_under_way_in_a_live_process_is_waited_for_and_a_dead_ones_folder_removed(cache, monkeypatch, on_message):
    _, first = compile_cubic()
    library = cache / first.file_name
    library.unlink()
    compilation.library_record_path(library).unlink()
    dead = subprocess.Popen(["true"])
    dead.wait()
    owner = subprocess.Popen(["sleep", "120"])
    folders = {}
    for name, pid in (("dead", dead.pid), ("live", owner.pid)):
        folders[name] = cache / f".compiling-{library.stem}-{name}"
        folders[name].mkdir()
        compilation._write_owner(folders[name], pid, compilation.time.time() + 600)

    def owner_dies():
        owner.kill()
        owner.wait()

    monkeypatch.setattr(compilation, "WAIT_POLL_S", 0.01)
    waiting = on_message(f"waiting for the compile of cubic's derivatives under way in process {owner.pid}", owner_dies)
    try:
        _, record = compile_cubic()
    finally:
        owner_dies() if owner.poll() is None else None
    assert waiting.action is None  # it waited, until the owner died without a library
    assert record.compiled and not folders["dead"].exists() and not folders["live"].exists()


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
    from fittsctl.runs.storage import write_plan_group

    with h5py.File(tmp_path / "result.h5", "w") as result:
        write_plan_group(result, arm, problem, plan)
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
    from fittsctl.runs.sweep import run_sweep
    from fittsctl.runs.trials import enumerate_trials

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


def test_a_sweep_compiles_first_only_when_its_solves_repay_it(cache, monkeypatch, reach_task, gated_compiler,
                                                              new_process, on_message):
    monkeypatch.setenv(compilation.BACKGROUND_ENV, "1")
    task = reach_task.with_changes(nodes=7)  # an NLP no other test compiles
    ocp.compile_ahead([(task, "plan")] * 4)  # 4 solves, under the open-loop plan's 75: in the background
    assert len(compilation._background) == 1 and not list(cache.glob("*.so"))
    # 75 more: compiled first, which waits for the compile under way (let through once it waits) and loads it
    waiting = on_message("waiting for the compile of plan-open-loop-n7's derivatives under way", gated_compiler.touch)
    ocp.compile_ahead([(task, "plan")] * 75)
    assert waiting.action is None and not any(message.startswith("compiling") for message in waiting.messages)
    assert _wait_for_background_compiles() == [0] and len(list(cache.glob("plan-open-loop-n7-*.so"))) == 1
    assert ocp.problem_for(task, 1).evaluation.compiled  # a trial of the sweep in this process loads it


# --- FITTSCTL_CFLAGS: optimization and target flags only ------------------------------------------------------


@pytest.mark.parametrize(("value", "flags"), [
    ("-O3 -march=native -funroll-loops", ["-O3", "-march=native", "-funroll-loops"]),
    ("-Ofast  -mtune=generic -mcpu=cortex-a72 -fomit-frame-pointer", ["-Ofast", "-mtune=generic", "-mcpu=cortex-a72", "-fomit-frame-pointer"]),
    ("'-Os' -g0 -fno-math-errno -ffast-math", ["-Os", "-g0", "-fno-math-errno", "-ffast-math"]),
    ("-Og -march=x86-64-v3", ["-Og", "-march=x86-64-v3"]),
    ("   ", ["-O1"]),
])
def test_allowed_cflags_are_taken(monkeypatch, value, flags):
    monkeypatch.setenv(compilation.FLAGS_ENV, value)
    assert compilation.compiler_flags() == flags


@pytest.mark.parametrize(("value", "refused"), [
    ("-O2 -fprofile-use=profile.gcda", "'-fprofile-use=profile.gcda' is not allowed"),
    ("-march=native -o elsewhere.so", "'-o' is not allowed"),
    ("-O1 -Wl,--version-script=v.map", "'-Wl,--version-script=v.map' is not allowed"),
    ("-O2 -include extra.h", "'-include' is not allowed"),
    ("-O4", "'-O4' is not allowed"),
    ("-march=$(id)", "'-march=$(id)' is not allowed"),
    ("-mtune='a b'", "'-mtune=a b' is not allowed"),
    ("-O1 'unterminated", "does not split into flags (no closing quotation)"),
    ("-O2 -march=native\\", "does not split into flags (no escaped character)"),
])
def test_other_cflags_are_refused_naming_the_variable_and_the_flag(monkeypatch, value, refused):
    monkeypatch.setenv(compilation.FLAGS_ENV, value)
    with pytest.raises(ConfigError) as raised:
        compilation.compiler_flags()
    message = str(raised.value)
    assert message.startswith("FITTSCTL_CFLAGS: ") and refused in message and "\n" not in message
    assert "does not split" in refused or "allowed: -O0 -O1 -O2 -O3 -Os -Og -Ofast, -march=X" in message


@pytest.mark.parametrize(("setting", "background", "value", "refused"), [
    ("auto", "0", "-O1 -fplugin=./evil.so", "'-fplugin=./evil.so' is not allowed"),
    ("auto", "1", "-O0 -Wl,-Map=map.txt", "'-Wl,-Map=map.txt' is not allowed"),
    ("always", "0", "-O2 'x", "does not split into flags"),
])
def test_bad_cflags_end_a_run_as_bad_input_and_compile_nothing(cache, tmp_path, monkeypatch, new_process, setting,
                                                               background, value, refused):
    monkeypatch.setenv(compilation.BACKGROUND_ENV, background)
    monkeypatch.setenv(compilation.FLAGS_ENV, value)
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "run"), "--set", "nodes=6",
                                 "--set", f"solver.compile={setting}"])
    assert result.exit_code == 2, result.output
    [error] = [line for line in result.stderr.splitlines() if "error" in line]
    assert error.startswith("fittsctl: error: FITTSCTL_CFLAGS: ") and refused in error
    assert "Traceback" not in result.output and "virtual machine" not in result.output
    assert not compilation._background and not list(cache.glob("*.so"))
    info = runner.invoke(app, ["cache", "info"])
    assert info.exit_code == 2 and "fittsctl: error: FITTSCTL_CFLAGS: " in info.stderr


def test_bad_cflags_refuse_a_sweep_before_its_folder_is_made(cache, tmp_path, monkeypatch):
    monkeypatch.setenv(compilation.FLAGS_ENV, "-O1 -fplugin=/elsewhere/plugin.so")
    result = runner.invoke(app, ["sweep", str(QUICK), "--out", str(tmp_path / "sweep"), "--workers", "1"])
    assert result.exit_code == 2 and "FITTSCTL_CFLAGS: '-fplugin=/elsewhere/plugin.so' is not allowed" in result.stderr
    assert not (tmp_path / "sweep").exists() and not list(cache.glob("*.so"))


# --- a full cache disk ----------------------------------------------------------------------------------------


@pytest.fixture
def full_disk_compiler(tmp_path, monkeypatch):
    """``$CC`` answers ``--version`` as gcc does and fails every compile as gcc's linker does on a full disk (or
    quota); returns a function that sets which."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    script = tmp_path / "full-disk-cc"

    def says(text: str) -> None:
        script.write_text(f"""#!/bin/sh
case "$1" in --version|-dumpmachine) exec {gcc} "$@";; esac
echo "ld: final link failed: {text}" >&2
echo "collect2: error: ld returned 1 exit status" >&2
exit 1
""")
        script.chmod(0o755)

    says("No space left on device")
    monkeypatch.setenv("CC", str(script))
    compilation.compiler.cache_clear()
    yield says
    compilation.compiler.cache_clear()


@pytest.mark.parametrize(("text", "detail"), [("No space left on device", ""), ("Disk quota exceeded", " (disk quota exceeded)")])
def test_a_full_cache_disk_is_said_as_such(cache, tmp_path, new_process, full_disk_compiler, text, detail):
    full_disk_compiler(text)
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "always"), "--set", "nodes=6",
                                 "--set", "solver.compile=always"])
    assert result.exit_code == 2, result.output
    assert f"always, but no space left in the cache folder {cache}{detail}" in result.stderr
    assert "ld returned" not in result.output and "failed on the generated code" not in result.output
    new_process()
    compilation._noted.clear()
    auto = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "auto"), "--set", "nodes=6"])
    assert auto.exit_code == 0, auto.output  # auto solves on the virtual machine, saying why once
    assert f"fittsctl: no space left in the cache folder {cache}{detail}: the NLP runs in CasADi's virtual machine" in auto.stderr
    assert not list(cache.glob("*.so")) and not list(cache.glob(".compiling-*"))


def test_a_record_that_cannot_be_written_on_a_full_disk_leaves_no_library(cache, monkeypatch):
    replace = compilation.os.replace

    def full_disk(source, destination):
        if Path(destination).name.startswith("cubic-full-") and str(destination).endswith(compilation.RECORD_SUFFIX):
            raise OSError(errno.ENOSPC, "No space left on device")
        replace(source, destination)

    monkeypatch.setattr(compilation.os, "replace", full_disk)
    with pytest.raises(compilation.CompileError, match=rf"^no space left in the cache folder {re.escape(str(cache))}$"):
        compilation.compile_functions("cubic-full", "a key", ["cubic"], lambda: [cubic()])
    assert list(cache.iterdir()) == []  # not a library without its record, not a compile folder


# --- cached libraries are loaded only once verified against their record ---------------------------------------


def other_cubic() -> ca.Function:
    """A function of the same name and signature as :func:`cubic` with other values: another key's library."""
    x = ca.SX.sym("x", 3)
    return ca.Function("cubic", [x], [ca.vertcat(x[0] + x[1], ca.cos(x[2]))])


def _compiled(name: str, key: str, build=lambda: [cubic()]):
    loaded, record = compilation.compile_functions(name, key, ["cubic"], build)
    return loaded["cubic"], record


def _value(function) -> float:
    return float(function(np.array([0.5, 2.0, 1.0]))[0])


def _plant(cache: Path, name: str, key: str, how: str) -> Path:
    """Put at the library name of (``name``, ``key``) a file fittsctl did not compile there, in a way ``how``;
    nothing of that name has been loaded by this process. Returns the library path."""
    library, _ = compilation.library_location(name, key)
    _, other = _compiled(f"{name}-other", f"another key of {name}", lambda: [other_cubic()])
    other = cache / other.file_name
    if how == "another key's library, no record":
        shutil.copy(other, library)
    elif how == "a copy of its own library, no record":  # compiled in a fresh process: a sound library, but unrecorded
        with multiprocessing.get_context("spawn").Pool(1) as pool:
            pool.apply(_compile_named, (str(cache), name, key))
        compilation.library_record_path(library).unlink()
    elif how == "another key's library and record":
        shutil.copy(other, library)
        shutil.copy(compilation.library_record_path(other), compilation.library_record_path(library))
    elif how == "another key's library, its record edited to name it":
        shutil.copy(other, library)
        record = json.loads(compilation.library_record_path(other).read_text())
        compilation.library_record_path(library).write_text(json.dumps({**record, "library": library.name}))
    elif how == "a symbolic link to a sound library and its record":
        library.symlink_to(other)
        record = json.loads(compilation.library_record_path(other).read_text())
        compilation.library_record_path(library).write_text(json.dumps({**record, "library": library.name}))
    elif how == "garbage bytes":
        library.write_bytes(b"\x7fELF not really")
    return library


def _compile_named(folder: str, name: str, key: str) -> None:
    import os

    os.environ[compilation.CACHE_ENV] = folder
    _compiled(name, key)


@pytest.mark.parametrize(("how", "why"), [
    ("another key's library, no record", "no record of it beside it"),
    ("a copy of its own library, no record", "no record of it beside it"),
    ("garbage bytes", "no record of it beside it"),
    ("another key's library and record", "its record names another library"),
    ("another key's library, its record edited to name it", "its record was written for another key"),
    ("a symbolic link to a sound library and its record", "a symbolic link"),
])
def test_a_library_fittsctl_did_not_compile_there_is_never_loaded(cache, on_message, how, why):
    name = f"cubic-{hashlib.sha256(how.encode()).hexdigest()[:8]}"  # a library this process has never loaded
    library = _plant(cache, name, "the key", how)
    target = library.resolve() if library.is_symlink() else None
    target_bytes = target.read_bytes() if target else None
    notices = on_message("not loading")
    function, record = _compiled(name, "the key")
    assert record.compiled and _value(function) == pytest.approx(0.5 ** 3 * 2.0)  # not other_cubic's 2.5
    [notice] = [message for message in notices.messages if "not loading" in message]
    assert notice.startswith(f"fittsctl: not loading the cached {library.name}: {why}") and notice.endswith("; compiling it again")
    assert not library.is_symlink()
    compilation.verify_library(library, compilation.library_location(name, "the key")[1])
    assert json.loads(compilation.library_record_path(library).read_text())["sha256"] == hashlib.sha256(library.read_bytes()).hexdigest()
    if target:
        assert target.read_bytes() == target_bytes  # the link was replaced, not written through


TRUNCATED_LOAD = """
import sys
import casadi as ca
from fittsctl.ocp import compilation
x = ca.SX.sym("x", 3)
cubic = ca.Function("cubic", [x], [ca.vertcat(x[0] ** 3 * x[1], ca.sin(x[2]))])
if sys.argv[1] == "load":
    ca.external("cubic", sys.argv[2])
else:
    loaded, record = compilation.compile_functions("cubic-cut", "the key", ["cubic"], lambda: [cubic])
    print(record.compiled, float(loaded["cubic"]([0.5, 2.0, 1.0])[0]))
"""


@pytest.mark.parametrize("recorded", [False, True])
def test_a_truncated_library_is_compiled_again_rather_than_crash_the_process(cache, recorded):
    _, first = _compiled("cubic-cut", "the key")
    library = cache / first.file_name
    data = library.read_bytes()
    library.unlink()
    library.write_bytes(data[: len(data) // 2])  # as a crash or a full disk left it
    if not recorded:
        compilation.library_record_path(library).unlink()
    run = [sys.executable, "-c", TRUNCATED_LOAD]
    crash = subprocess.run([*run, "load", str(library)], capture_output=True, timeout=120)
    assert crash.returncode != 0  # loading it unchecked: SIGBUS, or an error at best
    outcome = subprocess.run([*run, "compile"], capture_output=True, text=True, timeout=120)
    assert outcome.returncode == 0, outcome.stderr
    assert outcome.stdout.split() == ["True", "0.25"]
    assert f"not loading the cached {library.name}: " in outcome.stderr
    assert ("truncated" if recorded else "no record of it") in outcome.stderr


def test_a_library_published_first_by_another_process_is_kept_once_it_verifies(cache, monkeypatch, on_message):
    _, first = _compiled("cubic-race", "the key")
    library = cache / first.file_name
    theirs = library.read_bytes(), compilation.library_record_path(library).read_text()
    library.unlink()
    compilation.library_record_path(library).unlink()
    link = compilation.os.link
    at_work = cache / f"{compilation.COMPILING_PREFIX}{library.stem}-theirs"
    their_inode = []

    def they_publish_first(source, destination):
        if Path(destination) == library:  # their library is linked; their record follows 0.3 s later
            at_work.mkdir()
            library.write_bytes(theirs[0])
            their_inode.append(library.stat().st_ino)

            def record():
                compilation.library_record_path(library).write_text(theirs[1])
                at_work.rmdir()

            threading.Timer(0.3, record).start()
        link(source, destination)

    monkeypatch.setattr(compilation.os, "link", they_publish_first)
    notices = on_message("replacing")
    _, record = _compiled("cubic-race", "the key")
    assert record.compiled and [library.stat().st_ino] == their_inode  # theirs is kept, not replaced by ours
    assert compilation.library_record_path(library).read_text() == theirs[1]  # theirs, not rewritten
    assert not [message for message in notices.messages if "replacing" in message]
    compilation.verify_library(library)


def test_a_foreign_library_found_when_publishing_is_replaced_and_the_record_is_of_the_file_built(cache, monkeypatch, on_message):
    _, other = _compiled("cubic-foreign-other", "another key", lambda: [other_cubic()])
    foreign = (cache / other.file_name).read_bytes()  # a sound library, of other code
    library, _ = compilation.library_location("cubic-foreign", "the key")
    link = compilation.os.link

    def foreign_first(source, destination):
        if Path(destination) == library:
            library.write_bytes(foreign)
        link(source, destination)

    monkeypatch.setattr(compilation.os, "link", foreign_first)
    notices = on_message("replacing")
    function, record = _compiled("cubic-foreign", "the key")
    assert record.compiled and _value(function) == pytest.approx(0.5 ** 3 * 2.0)
    assert library.read_bytes() != foreign
    assert json.loads(compilation.library_record_path(library).read_text())["sha256"] == hashlib.sha256(library.read_bytes()).hexdigest()
    assert [message for message in notices.messages if "replacing" in message] == [
        f"fittsctl: replacing the cached {library.name}: no record of it beside it (fittsctl did not compile it, or its record is gone)"]


def test_verifying_a_library_checks_its_record_key_and_bytes(cache):
    _, first = _compiled("cubic-verify", "the key")
    library = cache / first.file_name
    _, digest = compilation.library_location("cubic-verify", "the key")
    compilation.verify_library(library, digest)
    with pytest.raises(compilation.UnverifiedLibrary, match="its record was written for another key"):
        compilation.verify_library(library, "0" * 64)
    record = json.loads(compilation.library_record_path(library).read_text())
    assert record["key_sha256"] == digest and record["bytes"] == library.stat().st_size
    fifo = cache / f"cubic-fifo-{'0' * 24}.so"
    os.mkfifo(fifo)
    with pytest.raises(compilation.UnverifiedLibrary, match="not a regular file"):
        compilation.verify_library(fifo)


# --- cache clear removes only what fittsctl recorded as its own -----------------------------------------------


@pytest.mark.parametrize("linked_folder", [False, True])
def test_cache_clear_removes_only_what_fittsctl_recorded_as_its_own(tmp_path, monkeypatch, linked_folder):
    real = tmp_path / "real-cache"
    real.mkdir()
    folder = tmp_path / "linked-cache" if linked_folder else real
    if linked_folder:
        folder.symlink_to(real, target_is_directory=True)
    monkeypatch.setenv(compilation.CACHE_ENV, str(folder))
    _, ours = _compiled("cubic-clear", "the key")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "kept.so").write_bytes(b"someone's library")
    hexes = iter(f"{i:024x}" for i in range(1, 100))

    def own_name(stem: str, suffix: str) -> str:
        return f"{stem}-{next(hexes)}{suffix}"

    unrecorded = own_name("plan-open-loop-n9", ".so")  # fittsctl's name pattern, no record: not fittsctl's
    (real / unrecorded).write_bytes(b"\x7fELF")
    misrecorded = own_name("plan-feedback-n9", ".so")  # a record beside it that names another library
    (real / misrecorded).write_bytes(b"\x7fELF")
    (real / misrecorded).with_suffix(".json").write_text(json.dumps({"library": "plan-feedback-n8.so"}))
    symlinked = own_name("plan-open-loop-n3", ".so")  # a link, even with a record that names it
    (real / symlinked).symlink_to(outside / "kept.so")
    (real / symlinked).with_suffix(".json").write_text(json.dumps({"library": symlinked}))
    behind_link = own_name("plan-open-loop-n4", ".so")  # a regular file whose record is a link
    (real / behind_link).write_bytes(b"\x7fELF")
    (outside / "record.json").write_text(json.dumps({"library": behind_link}))
    (real / behind_link).with_suffix(".json").symlink_to(outside / "record.json")
    orphan_record = own_name("plan-open-loop-n5", ".json")  # a record of fittsctl's whose library is gone
    (real / orphan_record).write_text(json.dumps({"library": orphan_record.replace(".json", ".so")}))
    note = own_name("plan-open-loop-n6", ".failed")
    (real / note).write_text(json.dumps({"error": "gcc failed", "time": 1.0}))
    not_a_note = own_name("plan-open-loop-n7", ".failed")
    (real / not_a_note).write_text("keep me")
    (real / "README.txt").write_text("my notes")
    (real / "mine").mkdir()
    (real / f"{compilation.COMPILING_PREFIX}link").symlink_to(outside, target_is_directory=True)
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = real / f"{compilation.COMPILING_PREFIX}cubic-stale"
    stale.mkdir()
    compilation._write_owner(stale, dead.pid, compilation.time.time() + 600)
    live = real / f"{compilation.COMPILING_PREFIX}cubic-live"
    live.mkdir()
    compilation._write_owner(live, os.getpid(), compilation.time.time() + 600)

    cleared = runner.invoke(app, ["cache", "clear"])
    assert cleared.exit_code == 0, cleared.output
    left = sorted([unrecorded, misrecorded, misrecorded.replace(".so", ".json"), symlinked, behind_link,
                   behind_link.replace(".so", ".json"), not_a_note, "README.txt", "mine", f"{compilation.COMPILING_PREFIX}link"])
    assert sorted(path.name for path in real.iterdir()) == sorted([*left, live.name])
    assert cleared.stdout.splitlines() == [
        f"removed 1 libraries from {folder}",
        f"left {len(left)} files fittsctl did not write: {', '.join(left[:5])} ...",
    ]
    assert ours.file_name not in cleared.stdout
    assert (outside / "kept.so").read_bytes() == b"someone's library" and (outside / "record.json").exists()
    assert folder.is_symlink() == linked_folder and real.is_dir()


def test_cache_clear_names_what_it_left_only_when_it_left_something(cache):
    compile_cubic()
    (cache / "only.txt").write_text("x")
    cleared = runner.invoke(app, ["cache", "clear"])
    assert cleared.stdout.splitlines() == [f"removed 1 libraries from {cache}", "left 1 file fittsctl did not write: only.txt"]
    (cache / "only.txt").unlink()
    again = runner.invoke(app, ["cache", "clear"])
    assert again.exit_code == 0 and again.stdout.splitlines() == [f"removed 0 libraries from {cache}"]


# --- a compile ended by the death of its process --------------------------------------------------------------


KILLED_COMPILE = """
import casadi as ca
from fittsctl.ocp import compilation
x = ca.SX.sym("x", 3)
cubic = ca.Function("cubic", [x], [ca.vertcat(x[0] ** 3 * x[1], ca.sin(x[2]))])
compilation.compile_functions("cubic-killed", "the key", ["cubic"], lambda: [cubic])
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_a_compiler_dies_with_the_process_killed_during_its_compile_and_its_folder_goes_next_time(cache, tmp_path, monkeypatch):
    gcc = shutil.which("gcc") or shutil.which("cc")
    pids, release = tmp_path / "pids", tmp_path / "release"
    script = tmp_path / "forking-cc"  # a compiler whose child does the work, as gcc's cc1 does
    script.write_text(f"""#!/bin/sh
case "$1" in --version|-dumpmachine) exec {gcc} "$@";; esac
( while [ ! -e "{release}" ]; do sleep 0.01; done; exec {gcc} "$@" ) &
echo $$ $! > "{pids}"
wait $!
""")
    script.chmod(0o755)
    monkeypatch.setenv("CC", str(script))
    compilation.compiler.cache_clear()
    process = subprocess.Popen([sys.executable, "-c", KILLED_COMPILE])
    try:
        for _ in range(3000):
            if pids.exists() and len(pids.read_text().split()) == 2 or process.poll() is not None:
                break
            compilation.time.sleep(0.01)
        compiler_pids = [int(pid) for pid in pids.read_text().split()]
        [folder] = cache.glob(".compiling-cubic-killed-*")
        process.kill()  # as by the OOM killer: nothing of its own runs
        process.wait()
        for _ in range(500):
            if not any(compilation._alive(pid) for pid in compiler_pids):
                break
            compilation.time.sleep(0.01)
        assert not any(compilation._alive(pid) for pid in compiler_pids)  # neither gcc nor its cc1
        assert folder.exists() and not list(cache.glob("*.so"))
        release.touch()
        function, record = _compiled("cubic-killed", "the key")
        assert record.compiled and not folder.exists() and _value(function) == pytest.approx(0.25)
    finally:
        release.touch()
        compilation.compiler.cache_clear()


@pytest.mark.parametrize("owner", ["dead", "reused"])
def test_the_background_path_removes_the_compile_folder_of_an_owner_that_is_gone(cache, monkeypatch, owner):
    monkeypatch.setenv(compilation.BACKGROUND_ENV, "1")
    library, _ = compilation.library_location("cubic-gone", "the key")
    cache.mkdir()
    folder = cache / f".compiling-{library.stem}-gone"
    folder.mkdir()
    if owner == "dead":
        dead = subprocess.Popen(["true"])
        dead.wait()
        compilation._write_owner(folder, dead.pid, compilation.time.time() + 600)
    else:  # the owner's process id now given to a live process started later (this one's start time differs)
        (folder / compilation.OWNER_FILE).write_text(json.dumps({
            "host": compilation.socket.gethostname(), "pid": os.getpid(), "started": "1", "deadline": compilation.time.time() + 600}))
    loaded, record = compilation.compile_functions("cubic-gone", "the key", ["cubic"], lambda: [cubic()], in_background=True)
    assert loaded is None and record.background.startswith("started in process")
    assert not folder.exists()
    assert _wait_for_background_compiles() == [0] and library.exists()
