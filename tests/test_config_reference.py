"""docs/CONFIG.md's config-key tables: generated from the config docstrings, and not stale."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal, get_args

import pytest
from pydantic import BaseModel, ConfigDict

from fittsctl.config import ArmModelConfig, SweepConfig, TaskConfig
from fittsctl.cli.config_reference import (
    CONFIG_PAGE,
    config_keys,
    config_page,
    config_reference,
    config_rows,
    main,
    unit_of,
    write_page,
)


def test_config_page_matches_the_config_docstrings():
    assert CONFIG_PAGE.read_text(encoding="utf-8") == config_page(), (
        "docs/CONFIG.md differs from the docstrings in fittsctl/config.py: run `make docs` (python -m fittsctl.cli.config_reference)"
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
    tolerance (1/s)."""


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
    mode: Literal["fast", "slow"] = "fast"
    """How (the paper's)."""
    rows: list[tuple[float, float, float]] = []
    """Rows (kg m^2, kg m^2, N m s/rad)."""


def test_rows_are_dotted_keys_with_types_readable_defaults_units_and_one_line_descriptions():
    assert config_rows(_Example) == [
        ("`label`", "text", "`reach`", "", "A `name`."),
        ("`origin`", "2 numbers or null", "`null`", "m", "Where it starts (m)."),
        ("`radius`", "number", "required", "m", "Target radius (m)."),
        ("`limits.steps`", "integer", "10", "", "Iteration \\| step limit."),
        ("`limits.tolerance`", "number", "1e-3", "1/s", "Convergence tolerance (1/s)."),
        ("`options`", "mapping", "{}", "", "Passed on as they are."),
        ("`mode`", "fast \\| slow", "`fast`", "", "How (the paper's)."),
        ("`rows`", "list of lists of 3 numbers", "[]", "kg m^2, kg m^2, N m s/rad", "Rows (kg m^2, kg m^2, N m s/rad)."),
    ]
    assert config_rows(_Example, nested=False)[3] == ("`limits`", "mapping", "{steps: 10}", "", "A section: not a row itself.")
    assert config_rows(_Example, stop_at=(_Limits,))[3][0] == "`limits`"
    assert [(key.key, key.default, key.required) for key in config_keys(_Example)][2:4] == [("radius", None, True), ("limits.steps", 10, False)]


@pytest.mark.parametrize("docstring, unit", [
    ("Upper-arm mass (kg); published, but not in the dynamics (I1 is taken about the shoulder).", "kg"),
    ("Viscous joint friction matrix B (N m s/rad): friction torque = B dq.", "N m s/rad"),
    ("Continuous-time std (m, a density like sigma_m: the noise of one interval has variance sigma_p^2 / dt).", "m"),
    ("Diagonal of P_0 (rad^2, rad^2, (rad/s)^2, (rad/s)^2).", "rad^2, rad^2, (rad/s)^2, (rad/s)^2"),
    ("Weight of the duration term k_t * T (1/s).", "1/s"),
    ("A smooth path (3 s^2 - 2 s^3) from the start (s).", ""),  # only the first parenthesis counts
    ("IPOPT output verbosity, 0..12 (0 silent, 5 the usual iteration table).", ""),
    ("Task name, recorded in the run folder.", ""),
])
def test_the_unit_is_the_docstrings_first_parenthesis_if_it_is_one(docstring: str, unit: str):
    assert unit_of(docstring) == unit


def test_generated_tables_cover_every_section_and_the_covariance_scale():
    reference = config_reference()
    assert ("| `solver.covariance_scale` | list of numbers | [0.01, 0.01, 0.1, 0.1] | rad, rad, rad/s, rad/s | "
            "Scale D of the covariance variables") in reference
    assert "| `model` | path or mapping | required |  |" in reference and "`model.skeleton" not in reference
    assert "| `muscles.passive_force_length.e0` | number | required |" in reference
    assert "| `skeleton.I1` | number | required | kg m^2 |" in reference
    assert "| `start.hand` | 2 numbers or null | `null` | m |" in reference and "| `mpc.seed` | integer | 0 |" in reference
    assert "| `initial_guess.state` | interpolate \\| hold | `interpolate` |" in reference
    assert [line for line in reference.splitlines() if line.startswith("## ")] == [
        "## Task keys (`configs/reach.yaml`)",
        "## Sweep keys (`configs/fitts.yaml`, `configs/fitts-quick.yaml`)",
        "## Model keys (`configs/model.yaml`, `kind: arm26`)",
        "## Model keys of `kind: arm26-activation` beyond arm26's (`configs/model-activation.yaml`)",
        "## Model keys of `kind: arm3` beyond arm26's (`configs/model-arm3.yaml`; its muscles' keys are arm26's, with a, b, c "
        "columns for the wrist too)",
        "## Model keys of `kind: casadi` (a folder of saved CasADi functions, [MODELS.md](MODELS.md))",
    ]
    assert "| `parameters` | mapping | {} |" in reference and "| `functions.segment_points` | text or null | `null` |" in reference
    assert "| `activation.smoothing` | number | 0.1 |" in reference and "| `skeleton.l3` | number | required | m |" in reference
    page = config_page()
    assert page.startswith("# Configuration\n") and page.endswith(reference)
    assert "--set" in page and "fittsctl config --keys" in page and "fittsctl init" in page


def test_write_page_writes_only_a_change_and_leaves_no_temporary_file(tmp_path: Path):
    page = tmp_path / "CONFIG.md"
    assert write_page(page, "one\n") is True and page.read_text() == "one\n"
    page.chmod(0o640)
    assert write_page(page, "one\n") is False
    assert write_page(page, "two\n") is True and page.read_text() == "two\n"
    assert page.stat().st_mode & 0o777 == 0o640 and [path.name for path in tmp_path.iterdir()] == ["CONFIG.md"]


def test_check_exits_1_with_one_line_when_the_page_is_stale(tmp_path: Path, monkeypatch, capsys):
    stale = tmp_path / "CONFIG.md"
    stale.write_text("old tables\n")
    monkeypatch.setattr("fittsctl.cli.config_reference.CONFIG_PAGE", stale)
    assert main(["--check"]) == 1
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "make docs" in message
    assert main([]) == 0 and main(["--check"]) == 0 and stale.read_text() == config_page()
