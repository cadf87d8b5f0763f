"""The README's config-key tables: generated from the config docstrings, and not stale."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, get_args

from pydantic import BaseModel, ConfigDict

from fittsctl.config import ArmModelConfig, SweepConfig, TaskConfig
from fittsctl.config_reference import (
    README,
    config_reference,
    config_rows,
    main,
    readme_reference,
    update_readme,
)


def test_readme_tables_match_the_config_docstrings():
    assert readme_reference(README.read_text(encoding="utf-8")) == config_reference(), (
        "README.md's config tables differ from the docstrings in fittsctl/config.py: run `make docs`"
    )


def _settings_models(annotation: Any) -> Iterator[type[BaseModel]]:
    """Every pydantic model in ``annotation``, however deeply nested in its type arguments."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
    for argument in get_args(annotation):
        yield from _settings_models(argument)


def test_every_config_key_has_a_docstring():
    pending, seen, undocumented = [TaskConfig, SweepConfig, ArmModelConfig], set(), []
    while pending:
        schema = pending.pop()
        if schema in seen:
            continue
        seen.add(schema)
        for name, field in schema.model_fields.items():
            if not (field.description or "").strip():
                undocumented.append(f"{schema.__name__}.{name}")
            pending += _settings_models(field.annotation)
    assert {schema.__name__ for schema in seen} >= {"Skeleton", "PassiveForceLength", "SolverSettings", "Start"}
    assert not undocumented, f"give these fields a docstring in fittsctl/config.py: {undocumented}"


class _Limits(BaseModel):
    model_config = ConfigDict(use_attribute_docstrings=True)

    steps: int = 3000
    """Iteration | step limit."""
    tolerance: float = 1e-3
    """Convergence
    tolerance."""


class _Example(BaseModel):
    model_config = ConfigDict(use_attribute_docstrings=True)

    label: str = "reach"
    """A ``name``."""
    origin: tuple[float, float] | None = None
    """Where it starts (m)."""
    radius: float
    """Target radius (m)."""
    limits: _Limits = _Limits(steps=10)
    """A section: not a row itself."""
    options: dict[str, int] = {}
    """Passed on as they are."""


def test_rows_are_dotted_keys_with_readable_defaults_and_one_line_descriptions():
    assert config_rows(_Example) == [
        ("`label`", "`reach`", "A `name`."),
        ("`origin`", "`null`", "Where it starts (m)."),
        ("`radius`", "required", "Target radius (m)."),
        ("`limits.steps`", "10", "Iteration \\| step limit."),
        ("`limits.tolerance`", "1e-3", "Convergence tolerance."),
        ("`options`", "{}", "Passed on as they are."),
    ]
    assert config_rows(_Example, nested=False)[3] == ("`limits`", "{steps: 10}", "A section: not a row itself.")
    assert config_rows(_Example, stop_at=(_Limits,))[3][0] == "`limits`"


def test_generated_tables_cover_every_section_and_the_covariance_scale():
    reference = config_reference()
    assert "| `solver.covariance_scale` | [0.01, 0.01, 0.1, 0.1] | Scale D of the covariance variables" in reference
    assert "| `model` | required |" in reference and "`model.skeleton" not in reference
    assert "| `muscles.passive_force_length.e0` | required |" in reference
    assert "| `start.hand` |" in reference and "| `mpc.seed` | 0 |" in reference
    assert [line for line in reference.splitlines() if line.startswith("### ")] == [
        "### Task keys (`configs/reach.yaml`)",
        "### Sweep keys (`configs/fitts.yaml`, `configs/fitts-quick.yaml`)",
        "### Model keys (`configs/model.yaml`)",
    ]


def test_update_readme_rewrites_only_the_generated_block(tmp_path: Path):
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n\n<!-- config-reference:start -->\nold table\n<!-- config-reference:end -->\n\nAfter.\n")
    assert update_readme(readme) is True
    text = readme.read_text()
    assert text.startswith("# Title\n\n<!-- config-reference:start -->\n### Task keys")
    assert text.endswith("<!-- config-reference:end -->\n\nAfter.\n")
    assert readme_reference(text) == config_reference()
    assert update_readme(readme) is False
    assert [path.name for path in tmp_path.iterdir()] == ["README.md"]


def test_check_exits_1_with_one_line_when_the_readme_is_stale(tmp_path: Path, monkeypatch, capsys):
    stale = tmp_path / "README.md"
    stale.write_text("<!-- config-reference:start -->\nold table\n<!-- config-reference:end -->\n")
    monkeypatch.setattr("fittsctl.config_reference.README", stale)
    assert main(["--check"]) == 1
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "make docs" in message
    assert main([]) == 0 and main(["--check"]) == 0
