"""``python -m fittsctl``: the same as the ``fittsctl`` command."""

from fittsctl.cli import app

app(prog_name="fittsctl")
