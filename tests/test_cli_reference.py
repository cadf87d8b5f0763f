"""docs/CLI.md: generated from the Typer app, and not stale."""

from __future__ import annotations

from pathlib import Path

from typer.main import get_command

from fittsctl.cli import app
from fittsctl.cli.reference import CLI_PAGE, cli_page, main


def test_cli_page_matches_the_app():
    assert CLI_PAGE.read_text(encoding="utf-8") == cli_page(), (
        "docs/CLI.md differs from the commands in fittsctl/cli/commands.py: run `make docs` (python -m fittsctl.cli.reference)"
    )


def _sections(page: str) -> dict[str, str]:
    """The page's sections by heading (``fittsctl plan``, ``fittsctl cache info``)."""
    sections: dict[str, str] = {}
    heading = None
    for line in page.splitlines():
        if line.startswith("## ") or line.startswith("### "):
            heading = line.lstrip("#").strip()
            sections[heading] = ""
        elif heading is not None:
            sections[heading] += line + "\n"
    return sections


def test_every_command_has_its_usage_docstring_and_every_option_with_value_and_default():
    sections = _sections(cli_page())
    root = get_command(app)
    commands = [(f"fittsctl {name}", command) for name, command in root.commands.items()]
    for group in ("cache", "model"):
        commands += [(f"fittsctl {group} {name}", command) for name, command in root.commands[group].commands.items()]
    assert {"fittsctl cache info", "fittsctl cache clear", "fittsctl model check", "fittsctl config", "fittsctl plan"} <= {name for name, _ in commands}
    assert set(sections) == {"fittsctl"} | {name for name, _ in commands}
    for name, command in commands:
        section = sections[name]
        example = next(paragraph for paragraph in command.help.split("\n\n") if paragraph.startswith("Example: "))
        assert f"```sh\n{example.removeprefix('Example: ')}\n```" in section, name
        assert command.help.split("\n\n")[0] in section
        for param in command.get_params(command.make_context(name, [], resilient_parsing=True)):
            if param.name == "help":
                continue
            shown = f"`{param.metavar}`" if param.param_type_name == "argument" else f"`{max(param.opts, key=len)}`"
            assert f"| {shown}" in section or f", {shown} |" in section, f"{name}: {shown} is missing"
    plan = sections["fittsctl plan"]
    assert "```text\nfittsctl plan [OPTIONS] TASK\n```" in plan
    assert "| `TASK` | PATH | required | Task YAML file" in plan
    assert "| `--out` | PATH | runs/TASK-TIMESTAMP | Run folder to write. |" in plan
    assert "| `--set` | KEY=VALUE |  | Override a config key" in plan and "| `-q`, `--quiet` |  | off |" in plan
    assert "| `--mode` | plan \\| plan-feedback \\| mpc \\| mpc-ekf \\| all | all |" in sections["fittsctl fit"]
    assert "| `--dpi` | INTEGER | 150 |" in sections["fittsctl plot"]
    assert "| `--to` | netcdf \\| csv | required |" in sections["fittsctl export"]
    assert "| [`info`](#fittsctl-cache-info) |" in sections["fittsctl cache"]
    assert "```text\nfittsctl config [OPTIONS] [FILE]\n```" in sections["fittsctl config"]


def test_check_exits_1_with_one_line_when_the_page_is_stale(tmp_path: Path, monkeypatch, capsys):
    stale = tmp_path / "CLI.md"
    stale.write_text("old\n")
    monkeypatch.setattr("fittsctl.cli.reference.CLI_PAGE", stale)
    assert main(["--check"]) == 1
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "make docs" in message
    assert main([]) == 0 and main(["--check"]) == 0 and stale.read_text() == cli_page()
