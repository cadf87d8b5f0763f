"""The command line, in process (CliRunner) and as a real subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import get_args

import h5py
import pytest
from typer.core import TyperOption
from typer.main import get_command
from typer.testing import CliRunner

from fittsctl import __version__
from fittsctl.cli import app
from tests.conftest import CONFIGS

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
        (["--set", "solver.nope=1"], "--set: solver.nope: no such key"),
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
    import time

    out = tmp_path / "slow"
    slow = ["--set", "nodes=120", "--set", "initial_guess.state=hold", "--set", "initial_guess.duration_s=0.8",
            "--set", "solver.constr_mult_init_max=1000"]  # a solve of several seconds
    process = subprocess.Popen([sys.executable, "-m", "fittsctl", "plan", str(CONFIGS / "reach.yaml"), *slow, "--out", str(out)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / ".fittsctl.json").exists():
        time.sleep(0.05)
    time.sleep(2.0)  # inside IPOPT by now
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


def test_choices_are_the_science_modules_own():
    from fittsctl.cli import IdFormulaChoice, ModeChoice
    from fittsctl.fitting import FIT_ID_FORMULAS, MODES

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
    from fittsctl import cli
    from fittsctl.fitting import MPC_SUCCESS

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
