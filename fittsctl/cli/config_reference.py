"""docs/CONFIG.md, the reference of every config key, generated from the field docstrings in :mod:`fittsctl.config`.

The docstrings are the one description of each key; generating the page from them keeps it from drifting
(``tests/test_config_reference.py`` fails when it does). ``python -m fittsctl.cli.config_reference`` (``make
docs``) rewrites docs/CONFIG.md; ``--check`` only reports whether it is stale. The same walk over the
config classes, :func:`config_keys`, is what ``fittsctl config --keys`` lists.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel
from pydantic_core import to_jsonable_python

from fittsctl.config import ActivationArmModelConfig, Arm3ModelConfig, ArmModelConfig, SavedModelConfig, SweepConfig, TaskConfig

CONFIG_PAGE = Path(__file__).resolve().parents[2] / "docs" / "CONFIG.md"
"""The generated page."""


@dataclass(frozen=True)
class ConfigKey:
    """One config key as the reference shows it."""

    key: str
    """Dotted name, as ``--set`` takes it."""
    type: str
    """The YAML value it takes, in words: ``number``, ``2 numbers``, ``interpolate | hold``, ``mapping``."""
    default: Any
    """The default (None if ``required``)."""
    required: bool
    """Whether a file must give it."""
    unit: str
    """The unit (:func:`unit_of` its docstring), ``""`` if none."""
    description: str
    """The field docstring on one line, RST double backticks single."""


Row = tuple[str, str, str, str, str]
"""One table row: the dotted key, its type, default, unit and description, as Markdown cells."""


def config_reference() -> str:
    """The Markdown of the three key tables (task, sweep, model), each under its own ``##`` heading."""
    tables = [
        ("Task keys (`configs/reach.yaml`)", config_rows(TaskConfig, stop_at=(ArmModelConfig,))),
        ("Sweep keys (`configs/fitts.yaml`, `configs/fitts-quick.yaml`)", config_rows(SweepConfig, nested=False)),
        ("Model keys (`configs/model.yaml`, `kind: arm26`)", config_rows(ArmModelConfig)),
        ("Model keys of `kind: arm26-activation` beyond arm26's (`configs/model-activation.yaml`)",
         _rows_beyond(ActivationArmModelConfig, ArmModelConfig)),
        ("Model keys of `kind: arm3` beyond arm26's (`configs/model-arm3.yaml`; its muscles' keys are arm26's, with a, b, c "
         "columns for the wrist too)", _rows_beyond(Arm3ModelConfig, ArmModelConfig)),
        ("Model keys of `kind: casadi` (a folder of saved CasADi functions, [MODELS.md](MODELS.md))", config_rows(SavedModelConfig)),
    ]
    return "\n".join(f"## {heading}\n\n{_markdown_table(rows)}" for heading, rows in tables)


def _rows_beyond(schema: type[BaseModel], base: type[BaseModel]) -> list[Row]:
    """The rows of ``schema``'s keys that ``base`` has not, or documents otherwise."""
    known = {(entry.key, entry.description) for entry in config_keys(base)}
    keys = {entry.key for entry in config_keys(schema) if (entry.key, entry.description) not in known}
    return [row for row in config_rows(schema) if row[0].strip("`") in keys]


def config_keys(
    schema: type[BaseModel],
    *,
    nested: bool = True,
    stop_at: Sequence[type[BaseModel]] = (),
    prefix: str = "",
    defaults: BaseModel | None = None,
) -> list[ConfigKey]:
    """The keys of ``schema``'s fields, in declaration order.

    With ``nested``, a field that is a settings section (a pydantic model, unless its type is in
    ``stop_at``) is no key itself: its fields are, with dotted keys, recursively. ``defaults`` is the
    section's default value, whose fields override the section class's own defaults.
    """
    keys: list[ConfigKey] = []
    for name, field in schema.model_fields.items():
        key = prefix + name
        default = getattr(defaults, name) if defaults is not None else field.get_default(call_default_factory=True)
        kinds = _model_kinds(field.annotation)
        if nested and kinds and ArmModelConfig not in stop_at:
            listed = {entry.key for entry in keys}
            for kind in kinds:  # every key that a model of some kind has, arm26's first
                keys += [entry for entry in config_keys(kind, prefix=f"{key}.") if entry.key not in listed]
                listed = {entry.key for entry in keys}
            continue
        section = _section_type(field.annotation)
        if nested and section is not None and section not in stop_at:
            section_default = None if field.is_required() else default
            keys += config_keys(section, nested=True, stop_at=stop_at, prefix=f"{key}.", defaults=section_default)
            continue
        required = field.is_required() and defaults is None
        description = field.description or ""
        keys.append(ConfigKey(
            key, _shown_type(field.annotation), None if required else default, required, unit_of(description),
            " ".join(description.split()).replace("``", "`"),
        ))
    return keys


def config_rows(schema: type[BaseModel], **walk: Any) -> list[Row]:
    """The Markdown table rows of :func:`config_keys` (``walk`` its options)."""
    return [
        (f"`{entry.key}`", _cell(entry.type), "required" if entry.required else _shown_default(entry.default),
         _cell(entry.unit), _cell(entry.description))
        for entry in config_keys(schema, **walk)
    ]


KEY_LISTS: dict[str, Callable[[], list[ConfigKey]]] = {
    "task file": lambda: config_keys(TaskConfig),
    "sweep file": lambda: config_keys(SweepConfig, stop_at=(ArmModelConfig,)),
}
"""What ``fittsctl config --keys`` lists: every key of a task file, the model's as ``model.*`` (a model file's
keys without the prefix), then every key of a sweep file."""


def keys_json() -> list[dict[str, Any]]:
    """:data:`KEY_LISTS` as JSON values, one object per key with its ``file`` kind."""
    return [
        {"file": kind, "key": entry.key, "type": entry.type, "default": to_jsonable_python(entry.default),
         "required": entry.required, "unit": entry.unit, "description": entry.description}
        for kind, listed in KEY_LISTS.items() for entry in listed()
    ]


MAX_ALIGNED_CHARS = 30
"""A type or default in ``keys_text`` longer than this is not padded to: it pushes the rest of its line only."""


def keys_text() -> str:
    """:data:`KEY_LISTS` as aligned plain text: per kind of file a title line and a header, then one key per
    line (its dotted name, type, default and unit)."""
    blocks = []
    for kind, listed in KEY_LISTS.items():
        rows = [("KEY", "TYPE", "DEFAULT", "UNIT")] + [
            (entry.key, entry.type, "required" if entry.required else _shown_default(entry.default).replace("`", ""), entry.unit)
            for entry in listed()
        ]
        keys, *others = zip(*rows)
        widths = [max(map(len, keys))] + [max(len(cell) for cell in column if len(cell) <= MAX_ALIGNED_CHARS) for column in others]
        lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in rows]
        blocks.append(f"{kind} keys\n" + "\n".join(lines) + "\n")
    return "\n".join(blocks)


def _model_kinds(annotation: Any) -> list[type[BaseModel]]:
    """The model configs of the union of built-in kinds that ``annotation`` is (through ``Annotated``), else []."""
    if get_origin(annotation) is Annotated:
        return _model_kinds(get_args(annotation)[0])
    if get_origin(annotation) is Union or get_origin(annotation) is types.UnionType:
        members = [_section_type(member) for member in get_args(annotation)]
        if members and all(isinstance(member, type) and issubclass(member, (ArmModelConfig, SavedModelConfig)) for member in members):
            return members
    return []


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


def _cell(text: str) -> str:
    """Text as a Markdown table cell: ``|`` escaped."""
    return text.replace("|", "\\|")


def _markdown_table(rows: list[Row]) -> str:
    lines = ["| key | type | default | unit | description |", "| --- | --- | --- | --- | --- |"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


_SCALAR_NAMES = {bool: "boolean", int: "integer", float: "number", str: "text"}


def _shown_type(annotation: Any) -> str:
    """The YAML value an annotation takes, in words: ``number``, ``2 numbers or null``, ``list of texts``,
    ``interpolate | hold``, ``mapping``; the arm model ``path or mapping`` (the loader reads a model file's path)."""
    origin, arguments = get_origin(annotation), get_args(annotation)
    if _model_kinds(annotation):
        return "path or mapping"
    if origin is Annotated:
        return _shown_type(arguments[0])
    if origin is Literal:
        return " | ".join(map(str, arguments))
    if origin is Union or origin is types.UnionType:
        members = [member for member in arguments if member is not type(None)]
        shown = " or ".join(_shown_type(member) for member in members)
        return f"{shown} or null" if len(members) < len(arguments) else shown
    if origin is tuple and arguments[-1:] == (Ellipsis,):
        return f"list of {_plural(_shown_type(arguments[0]))}"
    if origin is tuple:
        shown = [_shown_type(argument) for argument in arguments]
        return f"{len(shown)} {_plural(shown[0])}" if len(set(shown)) == 1 else "[" + ", ".join(shown) + "]"
    if origin is list:
        return f"list of {_plural(_shown_type(arguments[0]))}"
    if annotation is ArmModelConfig:
        return "path or mapping"
    if annotation is dict or origin is dict or _section_type(annotation) is not None:
        return "mapping"
    return _SCALAR_NAMES.get(annotation, "any")


def _plural(shown: str) -> str:
    """``number`` -> ``numbers``, ``2 numbers`` -> ``lists of 2 numbers``, ``a | b`` -> ``(a | b)``."""
    if shown in _SCALAR_NAMES.values():
        return f"{shown}s"
    return f"lists of {shown}" if shown[:1].isdigit() else f"({shown})"


_UNIT_WORD = r"(?:m|s|kg|N|rad)"
_UNIT_FACTOR = rf"(?:{_UNIT_WORD}|\({_UNIT_WORD}(?:[ /]{_UNIT_WORD})*\))(?:\^\d)?"
UNIT = re.compile(rf"(?:1/)?{_UNIT_FACTOR}(?:[ /]{_UNIT_FACTOR})*")
"""A unit as the docstrings write them: ``m``, ``m/s``, ``kg m^2``, ``N m s/rad``, ``1/s``, ``(rad/s)^2``."""


def unit_of(docstring: str) -> str:
    """The unit a docstring gives in its first parenthesis, if that starts with one: ``(m)``, ``(m/s, variance
    ...)`` -> ``m/s``; a unit per element, all of them: ``(rad, rad, rad/s, rad/s)``. Else ``""``."""
    group = _first_parenthesis(" ".join(docstring.split()))
    items = [item.strip() for item in group.split(",")]
    if not UNIT.fullmatch(items[0]):
        return ""
    return ", ".join(items) if all(UNIT.fullmatch(item) for item in items) else items[0]


def _first_parenthesis(text: str) -> str:
    """What the first top-level pair of parentheses in ``text`` holds (nested pairs kept), else ``""``."""
    depth, start = 0, None
    for index, character in enumerate(text):
        if character == "(":
            depth += 1
            start = index + 1 if depth == 1 else start
        elif character == ")" and depth:
            depth -= 1
            if depth == 0:
                return text[start:index]
    return ""


CONFIG_INTRO = """# Configuration

<!-- Generated by `python -m fittsctl.cli.config_reference` (make docs) from the field docstrings in
fittsctl/config.py: edit those, not this page. -->

fittsctl reads three kinds of YAML file; `fittsctl init [DIR]` writes an example of each into `DIR`
(default `configs`).

| file | what it holds | read by |
| --- | --- | --- |
| task file (`configs/reach.yaml`) | one reach: the start, the target and its radius, the noise, the plan's and MPC's settings | `fittsctl plan`, `fittsctl mpc` |
| model file (`configs/model.yaml`) | the arm: segments, inertias, muscles | the `model:` key of a task or sweep file (a path relative to that file), or `--model FILE` |
| sweep file (`configs/fitts.yaml`) | a grid of tasks: `modes`, `base` (task keys every trial shares), `grid` (task keys with lists of values), `mpc` | `fittsctl sweep` |

A file's kind is told by its top-level keys (a sweep has `modes`, `base`, `grid`; a task `start`,
`target`, `radius`...); given to a command that reads another kind, it is refused with the command that
takes it. Every key is checked when the file is read, against the tables below: a key that is not there is
an error naming the closest one (`task.yaml:4: raduis: unknown key (did you mean radius?)`), before any
other, and so is a value of the wrong type or out of range. A number is never a boolean: YAML reads `true`,
`yes` and `on` as booleans, and `radius: yes` is refused rather than read as 1 m. Each error is one line
naming the file, line, key and value, with exit code 2.

Any key can be overridden on the command line by its dotted name, the value read as YAML:
`--set radius=0.02 --set solver.max_iter=500 --set target=[0.1,0.5] --set model.skeleton.m2=1.1`; in a
sweep, `--set grid.radius=[0.02,0.03]` or `--set base.nodes=30`. In Python,
`task.with_changes(radius=0.02, **{"solver.max_iter": 500})` does the same ([PYTHON.md](PYTHON.md)).

`fittsctl config FILE [--model MODEL] [--set KEY=VALUE ...]` prints the config a run would use, resolved
and validated, as YAML: what the run folder's `config.yaml` holds ([FORMAT.md](FORMAT.md)).
`fittsctl config --keys` lists every key with its type, default and unit (`--json`: as JSON). Every
command's options are in [CLI.md](CLI.md).
"""


def config_page() -> str:
    """The whole of docs/CONFIG.md: how configs work, then the key tables."""
    return f"{CONFIG_INTRO}\n{config_reference()}"


def write_page(path: Path, text: str) -> bool:
    """Write ``text`` to ``path`` (atomically) unless it holds it already; return whether it changed."""
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return False
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8", newline="") as file:
            file.write(text)
        os.chmod(temporary, path.stat().st_mode & 0o7777 if path.exists() else 0o644)
        os.replace(temporary, path)
    finally:
        Path(temporary).unlink(missing_ok=True)
    return True


def page_main(argv: Sequence[str] | None, module: str, page: Path, render: Callable[[], str]) -> int:
    """``python -m MODULE [--check]``: write the generated ``page`` (``render()``), or with ``--check`` exit 1
    with one line if it is stale."""
    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=f"Write {page.name} (generated).")
    parser.add_argument("--check", action="store_true", help=f"only check: exit 1 if {page.name} is stale")
    arguments = parser.parse_args(argv)
    if arguments.check:
        if not page.exists() or page.read_text(encoding="utf-8") != render():
            print(f"{page}: stale; run `make docs` (python -m {module})", file=sys.stderr)
            return 1
        return 0
    print(f"{page}: {'updated' if write_page(page, render()) else 'up to date'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fittsctl.cli.config_reference [--check]``: write docs/CONFIG.md, or check it."""
    return page_main(argv, "fittsctl.cli.config_reference", CONFIG_PAGE, config_page)


if __name__ == "__main__":
    raise SystemExit(main())
