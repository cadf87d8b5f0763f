"""The command line: thin Typer commands (``commands``), the generated pages docs/CLI.md (``reference``)
and docs/CONFIG.md with ``fittsctl keys`` (``config_reference``), and the example configs of ``init``
(``example_configs``, also for notebooks).

The only package that exits; nothing below imports it. ``app`` and ``run`` (the ``fittsctl`` command) are
imported on first use, so that ``fittsctl.cli.example_configs`` does not load the commands.
"""

from __future__ import annotations

import importlib

__all__ = ["app", "run"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("fittsctl.cli.commands"), name)
    raise AttributeError(f"module 'fittsctl.cli' has no attribute {name!r}")
