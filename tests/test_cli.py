"""The command line, in process (CliRunner) and as a real subprocess."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import get_args

import h5py
import pytest
import yaml
from typer.core import TyperOption
from typer.main import get_command
from typer.testing import CliRunner

from fittsctl import __version__, config
from fittsctl.cli import app
from fittsctl.config import load_sweep_config, load_task
from tests.conftest import CONFIGS, start_slow_plan

runner = CliRunner()
click_option_type = TyperOption
REACH = str(CONFIGS / "reach.yaml")


def test_version_and_help():
    assert runner.invoke(app, ["--version"]).output.strip() == f"fittsctl {__version__}"
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0 and "plan" in result.output
    assert "--set" in runner.invoke(app, ["plan", "--help"]).output


def test_plan_json_is_one_document_and_the_folder_reproduces(tmp_path: Path):
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "a"), "--json", "--set", "solver.print_level=5"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["success"] and summary["status"] == "Solve_Succeeded" and summary["iterations"] > 0
    assert Path(summary["output"]) == tmp_path / "a" / "result.h5"
    printed = runner.invoke(app, ["config", REACH, "--set", "solver.print_level=5"]).stdout
    assert printed == (tmp_path / "a" / "config.yaml").read_text()  # fittsctl config shows what the run holds
    again = runner.invoke(app, ["plan", str(tmp_path / "a" / "config.yaml"), "--out", str(tmp_path / "b"), "--json"])
    assert again.exit_code == 0
    assert json.loads(again.stdout)["duration"] == pytest.approx(summary["duration"], rel=1e-9)


def test_solver_failure_is_written_and_exits_3(tmp_path: Path):
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path), "--set", "solver.max_iter=2", "--json"])
    assert result.exit_code == 3
    assert json.loads(result.stdout)["status"] == "Maximum_Iterations_Exceeded"
    with h5py.File(tmp_path / "result.h5") as written:
        assert not written.attrs["success"] and written.attrs["status"] == "Maximum_Iterations_Exceeded"


@pytest.mark.parametrize(
    "arguments, expected",
    [
        (["--set", "radius=0"], "--set: radius: 0: Input should be greater than 0"),
        (["--set", "solver.nope=1"], "--set: solver.nope: unknown key"),
        (["--set", "target=[0.0, 0.8]"], "out of the arm's reach"),
        (["--set", "solver.linear_solver=ma57"], "solver: linear_solver: IPOPT rejected the options"),
        (["--set", "solver.ipopt.no_such_option=1"], "No such IPOPT option: no_such_option"),
        (["--model", "missing-model.yaml"], "missing-model.yaml: file not found"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, arguments, expected):
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "run"), *arguments])
    assert result.exit_code == 2, result.output
    error_lines = [line for line in result.stderr.splitlines() if line.startswith("fittsctl: error:")]
    assert len(error_lines) == 1 and expected in error_lines[0]
    assert "Traceback" not in result.output


def test_existing_out_needs_force(tmp_path: Path):
    (tmp_path / "notes.txt").write_text("keep me")
    result = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path)])
    assert result.exit_code == 2 and "pass --force" in result.stderr
    assert (tmp_path / "notes.txt").read_text() == "keep me" and not (tmp_path / "result.h5").exists()


def test_subprocess_plan_and_malformed_yaml(tmp_path: Path):
    command = [sys.executable, "-m", "fittsctl", "plan", REACH, "--out", str(tmp_path / "run"), "--json"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["success"] is True
    broken = tmp_path / "broken.yaml"
    broken.write_text("target: [0.0, 0.45\n")
    done = subprocess.run([sys.executable, "-m", "fittsctl", "plan", str(broken)], capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().count("\n") == 0 and "broken.yaml:2: malformed YAML" in done.stderr


def _error_lines(result) -> list[str]:
    """The ``fittsctl: error:`` lines of a run, checked to be the whole of stderr and to come with exit 2."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and result.stdout == ""
    return result.stderr.splitlines()


TASK_TEXT = (CONFIGS / "reach.yaml").read_text().replace("model: model.yaml", f"model: {CONFIGS / 'model.yaml'}")
QUICK_TEXT = (CONFIGS / "fitts-quick.yaml").read_text().replace("model: model.yaml", f"model: {CONFIGS / 'model.yaml'}")


def _line(text: str, start: str) -> int:
    return next(number for number, line in enumerate(text.splitlines(), 1) if line.startswith(start))


@pytest.mark.parametrize("kind, old, new, message", [
    ("task", "radius:", "raduis:", "raduis: unknown key (did you mean radius?)"),  # radius is then missing too
    ("task", "solver:", "solvr:", "solvr: unknown key (did you mean solver?)"),
    ("task", "model:", "modle:", "modle: unknown key (did you mean model?)"),  # the model file is then missing too
    ("task", "  max_iter:", "  max_itr:", "solver.max_itr: unknown key (did you mean solver.max_iter?)"),
    ("sweep", "  radius:", "  raduis:", "grid.raduis: unknown key (did you mean radius?)"),
    ("sweep", "  nodes:", "  ndoes:", "base.ndoes: unknown key (did you mean base.nodes?)"),
])
def test_a_misspelt_key_is_reported_first_with_the_closest_key(tmp_path: Path, kind: str, old: str, new: str, message: str):
    text = (TASK_TEXT if kind == "task" else QUICK_TEXT).replace(old, new, 1)
    path = tmp_path / f"{kind}.yaml"
    path.write_text(text)
    result = runner.invoke(app, ["plan" if kind == "task" else "sweep", str(path), "--out", str(tmp_path / "run")])
    assert _error_lines(result) == [f"fittsctl: error: {path}:{_line(text, new)}: {message}"]
    assert not (tmp_path / "run").exists()


def test_a_misspelt_key_in_the_model_file_names_that_file_and_line(tmp_path: Path):
    model = (CONFIGS / "model.yaml").read_text().replace("  m2:", "  m3:")
    (tmp_path / "model.yaml").write_text(model)
    (tmp_path / "task.yaml").write_text((CONFIGS / "reach.yaml").read_text())
    result = runner.invoke(app, ["plan", str(tmp_path / "task.yaml")])
    assert _error_lines(result) == [
        f"fittsctl: error: {tmp_path / 'model.yaml'}:{_line(model, '  m3:')}: skeleton.m3: unknown key (did you mean skeleton.m2?)"
    ]


@pytest.mark.parametrize("override, message", [
    ("raduis=0.02", "raduis: unknown key (did you mean radius?)"),
    ("model.skeleton.m3=1", "model.skeleton.m3: unknown key (a key of another model kind; this model is arm26)"),
    ("model.skeleton.m9=1", "model.skeleton.m9: unknown key (did you mean model.skeleton.m2?)"),
    ("solvr.max_itr=5", "solvr.max_itr: unknown key (did you mean solver.max_iter?)"),
    ("solver={max_itr: 5}", "solver.max_itr: unknown key (did you mean solver.max_iter?)"),  # found by the validation
    ("model.skeleton={m9: 1}", "model.skeleton.m9: unknown key (did you mean model.skeleton.m2?) (and 9 more problems)"),  # the 9 missing
    ("zzz=1", "zzz: unknown key"),
])
def test_a_misspelt_set_key_is_reported_with_the_closest_key(tmp_path: Path, override: str, message: str):
    result = runner.invoke(app, ["plan", REACH, "--set", override, "--out", str(tmp_path / "run")])
    assert _error_lines(result) == [f"fittsctl: error: --set: {message}"]


def test_a_misspelt_sweep_set_key_is_reported_with_the_closest_key(tmp_path: Path):
    quick = str(CONFIGS / "fitts-quick.yaml")
    for override, message in [("base.raduis=0.02", "base.raduis: unknown key (did you mean base.radius?)"),
                              ("gird.radius=[0.03]", "gird.radius: unknown key (did you mean grid.radius?)")]:
        result = runner.invoke(app, ["sweep", quick, "--set", override, "--list"])
        assert _error_lines(result) == [f"fittsctl: error: --set: {message}"]


@pytest.mark.parametrize("command, file, message", [
    ("plan", "fitts.yaml", "is a sweep file, not a task file; run it with fittsctl sweep {file}"),
    ("mpc", "fitts-quick.yaml", "is a sweep file, not a task file; run it with fittsctl sweep {file}"),
    ("sweep", "reach.yaml", "is a task file, not a sweep file; run it with fittsctl plan {file} or fittsctl mpc {file}"),
    ("plan", "model.yaml", "is a model file, not a task file; a task or sweep file names it in its model key, or pass it as --model {file}"),
])
def test_a_file_of_the_wrong_kind_says_which_command_takes_it(tmp_path: Path, command: str, file: str, message: str):
    path = str(CONFIGS / file)
    result = runner.invoke(app, [command, path, "--out", str(tmp_path / "run")])
    assert _error_lines(result) == [f"fittsctl: error: {path}: {message.format(file=path)}"]
    assert not (tmp_path / "run").exists()


def test_config_prints_the_resolved_task_which_loads_back_as_the_same_task(tmp_path: Path):
    result = runner.invoke(app, ["config", REACH, "--set", "radius=0.02", "--set", "solver.max_iter=500"])
    assert result.exit_code == 0, result.output
    expected = load_task(REACH, overrides=["radius=0.02", "solver.max_iter=500"])
    assert result.stdout == expected.to_yaml()
    resolved = yaml.safe_load(result.stdout)
    assert resolved["radius"] == 0.02 and resolved["model"]["skeleton"]["m2"] == 1.0  # the model file inline
    assert resolved["planning"]["starts"] == 1  # a default the file does not give
    (tmp_path / "config.yaml").write_text(result.stdout)
    assert load_task(tmp_path / "config.yaml") == expected
    as_json = runner.invoke(app, ["config", REACH, "--json"])
    assert json.loads(as_json.stdout) == yaml.safe_load(load_task(REACH).to_yaml())


def test_config_prints_a_resolved_sweep_after_validating_its_trials(tmp_path: Path):
    quick = str(CONFIGS / "fitts-quick.yaml")
    result = runner.invoke(app, ["config", quick, "--set", "grid.radius=[0.02]"])
    assert result.exit_code == 0, result.output
    (tmp_path / "sweep.yaml").write_text(result.stdout)
    assert load_sweep_config(tmp_path / "sweep.yaml") == load_sweep_config(quick, ["grid.radius=[0.02]"])
    [line] = _error_lines(runner.invoke(app, ["config", quick, "--set", "grid.radius=[0.02, -0.01]"]))
    assert "radius: trial plan-0001-" in line and "-0.01: Input should be greater than 0" in line


@pytest.mark.parametrize("arguments, message", [
    ([], "give a task or sweep FILE, or --keys (see fittsctl config --help)"),
    (["--keys", REACH], "--keys lists the keys of every config file: give it no FILE, --model or --set"),
    ([str(CONFIGS / "model.yaml")], f"{CONFIGS / 'model.yaml'}: is a model file, not a task file;"),
])
def test_config_refuses_what_it_cannot_print_in_one_line(arguments: list[str], message: str):
    [line] = _error_lines(runner.invoke(app, ["config", *arguments]))
    assert line.startswith(f"fittsctl: error: {message}")


def test_config_keys_lists_every_key_aligned_with_its_type_default_and_unit():
    from fittsctl.cli.config_reference import config_keys

    result = runner.invoke(app, ["config", "--keys"])
    assert result.exit_code == 0, result.output
    task_block, sweep_block = result.stdout.split("\n\n")
    header, *rows = task_block.splitlines()[1:]
    assert task_block.startswith("task file keys\n") and header.split() == ["KEY", "TYPE", "DEFAULT", "UNIT"]
    by_key = {row.split()[0]: row for row in rows}
    assert list(by_key) == [entry.key for entry in config_keys(config.TaskConfig)]  # model.skeleton.m2 and all
    assert by_key["radius"].split() == ["radius", "number", "required", "m"]
    assert by_key["solver.max_iter"].split() == ["solver.max_iter", "integer", "3000"]
    assert by_key["model.skeleton.I1"].split() == ["model.skeleton.I1", "number", "required", "kg", "m^2"]
    assert by_key["initial_guess.state"].split() == ["initial_guess.state", "interpolate", "|", "hold", "interpolate"]
    type_at, default_at = header.index("TYPE"), header.index("DEFAULT")
    assert all(row[type_at - 2:type_at] == "  " and row[type_at] != " " for row in rows)
    assert by_key["radius"].index("required") == by_key["sensing.delay_s"].index("0.0") == default_at
    sweep_keys = [row.split()[0] for row in sweep_block.splitlines()[2:]]
    assert sweep_block.startswith("sweep file keys\n") and {"modes", "base", "grid", "mpc.seed"} <= set(sweep_keys)
    assert len(sweep_keys) == len(config_keys(config.SweepConfig, stop_at=(config.ArmModelConfig,)))

    entries = json.loads(runner.invoke(app, ["config", "--keys", "--json"]).stdout)
    assert {"file": "task file", "key": "solver.max_iter", "type": "integer", "default": 3000, "required": False,
            "unit": ""}.items() <= next(entry for entry in entries if entry["key"] == "solver.max_iter").items()
    assert next(entry for entry in entries if entry["key"] == "target")["default"] is None
    assert [entry["key"] for entry in entries if entry["file"] == "sweep file"] == sweep_keys


def test_markup_like_text_in_an_error_is_printed_as_it_is(tmp_path: Path):
    task = tmp_path / "task[red].yaml"
    task.write_text((CONFIGS / "reach.yaml").read_text().replace("model: model.yaml", f"model: {CONFIGS / 'model.yaml'}")
                    + '"[/x]": 1\n')
    result = runner.invoke(app, ["plan", str(task), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2, result.output
    assert "task[red].yaml:" in result.stderr and ": [/x]: unknown key" in result.stderr


@pytest.mark.parametrize("command", [
    ["plan", str(CONFIGS / "reach.yaml"), "--out"],
    ["sweep", str(CONFIGS / "fitts-quick.yaml"), "--out"],
    ["check-noise"],
    ["fit"],
])
def test_a_name_too_long_for_the_file_system_is_one_line(tmp_path: Path, command: list[str]):
    result = CliRunner().invoke(app, [*command, str(tmp_path / ("x" * 300))])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and len(result.stderr.strip().splitlines()[-1]) > 0
    assert result.stderr.strip().splitlines()[-1].startswith("fittsctl: error: ")


@pytest.mark.slow
def test_ctrl_c_during_a_solve_stops_the_plan_and_leaves_nothing(tmp_path: Path):
    import signal

    out = tmp_path / "slow"
    process = start_slow_plan(out)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "fittsctl: error: interrupted: what was complete is kept"
    assert not out.exists()  # the run had written nothing: no trace of it


# --- help, choices, completion, verbosity -------------------------------------------------------

COMMANDS = sorted(get_command(app).commands)


def _help_rows(command: str) -> list[str]:
    """The rendered ``--help`` of ``command``, one table row per line (wide enough never to wrap)."""
    result = runner.invoke(app, [command, "--help"], env={"COLUMNS": "400"})
    assert result.exit_code == 0, result.output
    return result.output.splitlines()


@pytest.mark.parametrize("command", COMMANDS)
def test_help_shows_every_options_default_and_an_example(command: str):
    rows = _help_rows(command)
    assert any("Example: fittsctl " in row for row in rows), f"{command} --help has no example"
    for option in get_command(app).commands[command].params:
        if not isinstance(option, click_option_type) or option.name == "help" or option.is_flag and not option.default:
            continue  # a flag that is off unless given has no default to show
        if option.default is None and not isinstance(option.show_default, str):
            continue  # nothing unless given (--model, --set): a None that means something says what in show_default
        long_name = max(option.opts, key=len)
        row = next(row for row in rows if f"│ {long_name} " in row)
        assert "[default: " in row, f"{command} {long_name}: no default shown in {row.strip()!r}"
        if option.default is not None and not isinstance(option.show_default, str):
            default = option.default[0] if isinstance(option.default, (list, tuple)) else option.default
            assert f"[default: {getattr(default, 'value', default)}" in row


def _command_paths(command=None, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command and group of the app (``()`` the app itself), by the words that name it."""
    command = command or get_command(app)
    children = getattr(command, "commands", {})
    return [path] + [sub for name, child in children.items() for sub in _command_paths(child, (*path, name))]


COMMAND_PATHS = _command_paths()
PYTHON_TYPE_NAME = re.compile(r"<[\w\[\]|, -]+>|\{\w+\}|\w\[\w+\]")
"""Typer 0.29's own value names: ``<bool>``, ``<list[str]>``, ``<a|b>``, ``{task}``, ``list[Path]``."""


def _value_column(lines: list[str], long_name: str, value: str, help_text: str) -> str:
    """The text of an option's value column in a rendered ``--help`` table, its wrapped lines joined by
    spaces: from where ``value`` starts on the option's line to where its help starts, on every line of its row."""
    start = next(index for index, line in enumerate(lines) if line.startswith("│") and f" {long_name} " in line)
    left = lines[start].index(value.split()[0], lines[start].index(long_name) + len(long_name))
    right = lines[start].index(help_text.split()[0], left + len(value.split()[0]))
    parts = [lines[start][left:right]]
    for line in lines[start + 1:]:
        if line.startswith("╰") or line[:left].strip("│ "):  # the panel's end, or the next option
            break
        parts.append(line[left:right])
    return " ".join(" ".join(parts).split())


def test_command_paths_reach_every_command_and_the_cache_subcommands():
    assert {("plan",), ("config",), ("cache",), ("cache", "info"), ("cache", "clear"), ()} <= set(COMMAND_PATHS)


@pytest.mark.parametrize("path", COMMAND_PATHS, ids=lambda path: " ".join(path) or "fittsctl")
def test_help_at_80_columns_names_values_in_plain_words_and_never_splits_a_choice(path: tuple[str, ...]):
    result = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    text = result.output
    assert not PYTHON_TYPE_NAME.search(text), PYTHON_TYPE_NAME.search(text)
    assert max(len(line) for line in text.splitlines()) <= 80
    command = get_command(app)
    for word in path:
        command = command.commands[word]
    context = command.make_context(" ".join(("fittsctl", *path)), ["--help"], resilient_parsing=True)
    checked = 0
    for option in command.get_params(context):
        if isinstance(option, click_option_type) and " | " in (option.metavar or ""):
            long_name = max(option.opts, key=len)
            assert _value_column(text.splitlines(), long_name, option.metavar, option.help) == option.metavar, long_name
            checked += 1
    assert checked == {("fit",): 4, ("plot",): 5, ("export",): 1, ("model", "import-biomod"): 1}.get(path, 0)


    from fittsctl.analysis.fitting import FIT_ID_FORMULAS, MODES
    from fittsctl.cli.commands import IdFormulaChoice, ModeChoice

    assert get_args(ModeChoice) == (*MODES, "all")
    assert get_args(IdFormulaChoice) == tuple(FIT_ID_FORMULAS)


def test_a_choice_outside_the_list_is_one_line_and_exit_2(tmp_path: Path):
    result = subprocess.run(
        [sys.executable, "-m", "fittsctl", "fit", str(tmp_path), "--mode", "both"], capture_output=True, text=True
    )
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.splitlines() == [
        "fittsctl: error: Invalid value for '--mode': 'both' is not one of 'plan', 'plan-feedback', 'mpc', 'mpc-ekf', 'all'. (see fittsctl fit --help)"
    ]


def test_mpc_success_choices_are_the_fit_modules_own_and_others_are_refused(tmp_path: Path, monkeypatch, capsys):
    from fittsctl.analysis.fitting import MPC_SUCCESS
    from fittsctl.cli import commands as cli

    monkeypatch.setattr(sys, "argv", ["fittsctl", "fit", str(tmp_path), "--mpc-success", "estimate"])
    with pytest.raises(SystemExit) as stopped:
        cli.run()
    captured = capsys.readouterr()
    listed = ", ".join(f"'{name}'" for name in MPC_SUCCESS)
    assert stopped.value.code == 2 and captured.out == ""
    assert captured.err.splitlines() == [
        f"fittsctl: error: Invalid value for '--mpc-success': 'estimate' is not one of {listed}. (see fittsctl fit --help)"
    ]
    assert runner.invoke(app, ["fit", str(tmp_path), "--mode", "mpc-ekf", "--mpc-success", "true"]).exit_code == 2  # no runs there


def test_shell_completion_lists_the_choices():
    environment = {**os.environ, "_FITTSCTL_COMPLETE": "complete_bash", "COMP_WORDS": "fittsctl fit --mode ", "COMP_CWORD": "3"}
    result = subprocess.run([sys.executable, "-m", "fittsctl"], env=environment, capture_output=True, text=True)
    assert set(result.stdout.split()) >= {"plan", "mpc", "all"}, result.stdout + result.stderr
    shown = subprocess.run([sys.executable, "-m", "fittsctl", "--show-completion", "bash"], capture_output=True, text=True)
    assert shown.returncode == 0 and "_FITTSCTL_COMPLETE" in shown.stdout


def test_quiet_keeps_only_errors_and_verbose_adds_detail(tmp_path: Path):
    quiet = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "q"), "-q"])
    assert quiet.exit_code == 0 and quiet.stderr == "" and quiet.stdout == ""
    verbose = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "v"), "-v"])
    assert verbose.exit_code == 0 and "A = 15.0 cm" in verbose.stderr and "objective" in verbose.stderr
    normal = runner.invoke(app, ["plan", REACH, "--out", str(tmp_path / "n")])
    assert "converged" in normal.stderr and "objective" not in normal.stderr
    both = runner.invoke(app, ["plan", REACH, "-q", "-v"])
    assert both.exit_code == 2 and "exclude each other" in both.stderr


def test_models_lists_every_built_in_kind_with_its_sizes():
    result = runner.invoke(app, ["models", "--json"])
    assert result.exit_code == 0, result.output
    models = {model["kind"]: model for model in json.loads(result.stdout)}
    assert list(models) == ["arm26", "arm26-activation", "arm3"]
    sizes = {kind: (len(model["joints"]), len(model["muscles"]), len(model["states"]), model["controls"]) for kind, model in models.items()}
    assert sizes == {"arm26": (2, 6, 4, "activation"), "arm26-activation": (2, 6, 10, "excitation"), "arm3": (3, 8, 6, "activation")}
    assert models["arm3"]["muscles"][-2:] == ["wrist_flexor", "wrist_extensor"] and models["arm26"]["parameters"] == 84
    text = runner.invoke(app, ["models"]).stdout
    assert "arm3  (model-arm3.yaml)" in text and "6 states: shoulder_angle, elbow_angle, wrist_angle" in text
