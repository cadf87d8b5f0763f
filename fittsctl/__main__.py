"""``python -m fittsctl``: the same as the ``fittsctl`` command."""

from fittsctl.cli import run

run()
