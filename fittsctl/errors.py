"""The one family of bad-input errors: each is reported as one line and exit code 2.

Science modules raise these (never ``typer`` exits); the CLI catches :class:`InputError` at the edge.
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input from the user: a config, an option, a run folder or an output path (exit code 2)."""


class ConfigError(InputError):
    """A bad value in a config file or option, as one line: ``source:line: key: problem``."""

    def __init__(self, source: str | Path, message: str, key: str | None = None, line: int | None = None):
        self.source, self.message, self.key, self.line = str(source), message, key, line
        where = f"{self.source}:{line}" if line else self.source
        super().__init__(f"{where}: {key}: {message}" if key else f"{where}: {message}")


class RunFormatError(InputError):
    """A file or folder that is not a complete fittsctl run of the kind asked for."""


class OutputError(InputError):
    """A path fittsctl cannot write: a full disk, a read-only file system, missing permission."""
