"""The README's tables of config keys, generated from the field docstrings in :mod:`fittsctl.config`.

The docstrings are the one description of each key; generating the tables from them keeps the README
from drifting (``tests/test_config_reference.py`` fails when it does). ``python -m
fittsctl.config_reference`` (``make docs``) rewrites the README's tables; ``--check`` only reports
whether they are stale.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel

from fittsctl.config import ArmModelConfig, SweepConfig, TaskConfig

START_MARKER = "<!-- config-reference:start -->"
END_MARKER = "<!-- config-reference:end -->"
README = Path(__file__).resolve().parents[1] / "README.md"

Row = tuple[str, str, str]
"""One table row: the dotted key, its default and its description, as Markdown cells."""


def config_reference() -> str:
    """The Markdown of the three key tables (task, sweep, model), each under its own ``###`` heading."""
    tables = [
        ("Task keys (`configs/reach.yaml`)", config_rows(TaskConfig, stop_at=(ArmModelConfig,))),
        ("Sweep keys (`configs/fitts.yaml`, `configs/fitts-quick.yaml`)", config_rows(SweepConfig, nested=False)),
        ("Model keys (`configs/model.yaml`)", config_rows(ArmModelConfig)),
    ]
    return "\n".join(f"### {heading}\n\n{_markdown_table(rows)}" for heading, rows in tables)


def config_rows(
    schema: type[BaseModel],
    *,
    nested: bool = True,
    stop_at: Sequence[type[BaseModel]] = (),
    prefix: str = "",
    defaults: BaseModel | None = None,
) -> list[Row]:
    """The rows of ``schema``'s fields, in declaration order.

    With ``nested``, a field that is a settings section (a pydantic model, unless its type is in
    ``stop_at``) is no row itself: its fields are, with dotted keys, recursively. ``defaults`` is the
    section's default value, whose fields override the section class's own defaults.
    """
    rows: list[Row] = []
    for name, field in schema.model_fields.items():
        key = prefix + name
        default = getattr(defaults, name) if defaults is not None else field.get_default(call_default_factory=True)
        section = _section_type(field.annotation)
        if nested and section is not None and section not in stop_at:
            section_default = None if field.is_required() else default
            rows += config_rows(section, nested=True, stop_at=stop_at, prefix=f"{key}.", defaults=section_default)
            continue
        shown_default = "required" if field.is_required() and defaults is None else _shown_default(default)
        rows.append((f"`{key}`", shown_default, _one_line(field.description or "")))
    return rows


def _section_type(annotation: Any) -> type[BaseModel] | None:
    """The settings model that ``annotation`` is (through ``Annotated`` and ``X | None``), else None."""
    origin = get_origin(annotation)
    if origin is Annotated:
        return _section_type(get_args(annotation)[0])
    if origin is Union or origin is types.UnionType:
        members = [member for member in get_args(annotation) if member is not type(None)]
        return _section_type(members[0]) if len(members) == 1 else None
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def _shown_default(value: Any) -> str:
    """A default as it reads in a table: ``0.2``, ``1e-3``, ``[a, b]``, ``{}``, strings as code."""
    if isinstance(value, BaseModel):
        return _shown_default(value.model_dump(mode="json", exclude_defaults=True))
    if isinstance(value, str):
        return f"`{value}`" if value else '`""`'
    if value is None:
        return "`null`"
    if isinstance(value, float):
        return _shown_float(value)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_shown_default(item) for item in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key}: {_shown_default(item)}" for key, item in value.items()) + "}"
    return str(value)


def _shown_float(value: float) -> str:
    """Python's shortest repr, but small magnitudes in compact scientific form: ``1e-3``, ``2e-4``."""
    if value == 0 or abs(value) >= 1e-2:
        return repr(value)
    digits = next(digits for digits in range(17) if float(f"{value:.{digits}e}") == value)
    mantissa, exponent = f"{value:.{digits}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _one_line(docstring: str) -> str:
    """A docstring as one table cell: whitespace collapsed, ``|`` escaped, RST double backticks single."""
    return " ".join(docstring.split()).replace("|", "\\|").replace("``", "`")


def _markdown_table(rows: list[Row]) -> str:
    lines = ["| key | default | description |", "| --- | --- | --- |"]
    lines += [f"| {key} | {default} | {description} |" for key, default, description in rows]
    return "\n".join(lines) + "\n"


def readme_reference(text: str) -> str:
    """The generated part of a README's text: what lies between the two markers."""
    start, end = _reference_span(text)
    return text[start:end]


def update_readme(path: Path) -> bool:
    """Replace the generated block of the README at ``path`` (atomically); return whether it changed."""
    text = path.read_text(encoding="utf-8")
    start, end = _reference_span(text)
    updated = text[:start] + config_reference() + text[end:]
    if updated == text:
        return False
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8", newline="") as file:
            file.write(updated)
        os.chmod(temporary, path.stat().st_mode & 0o7777)
        os.replace(temporary, path)
    finally:
        Path(temporary).unlink(missing_ok=True)
    return True


def _reference_span(text: str) -> tuple[int, int]:
    """Where the generated block of a README's text starts (after the start marker's line) and ends."""
    start, end = text.find(START_MARKER + "\n"), text.find(END_MARKER)
    if start < 0 or end < start:
        raise ValueError(f"no block of lines between {START_MARKER} and {END_MARKER}")
    return start + len(START_MARKER) + 1, end


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fittsctl.config_reference [--check]``: rewrite README.md's key tables, or check them."""
    parser = argparse.ArgumentParser(prog="python -m fittsctl.config_reference", description=main.__doc__)
    parser.add_argument("--check", action="store_true", help="only check: exit 1 if README.md is stale")
    arguments = parser.parse_args(argv)
    if arguments.check:
        if readme_reference(README.read_text(encoding="utf-8")) != config_reference():
            print(f"{README}: the config tables are stale; run `make docs`", file=sys.stderr)
            return 1
        return 0
    print(f"{README}: {'updated' if update_readme(README) else 'up to date'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
