"""The example configs ship inside the package, and ``fittsctl init`` writes them."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_sweep_config, load_task
from tests.conftest import CONFIGS, REPO

runner = CliRunner()
EXPECTED = ["fitts-quick.yaml", "fitts.yaml", "model.yaml", "reach.yaml"]


def test_init_writes_every_example_and_they_load_from_the_new_folder(tmp_path: Path):
    folder = tmp_path / "study"
    result = runner.invoke(app, ["init", str(folder)])
    assert result.exit_code == 0, result.output
    assert result.stdout.split() == [str(folder / name) for name in EXPECTED]
    for name in EXPECTED:
        assert (folder / name).read_text() == (CONFIGS / name).read_text()
    assert load_task(folder / "reach.yaml").target == (0.0, 0.45)
    assert load_sweep_config(folder / "fitts.yaml").model == load_task(CONFIGS / "reach.yaml").model


def test_init_refuses_to_overwrite_unless_forced(tmp_path: Path):
    (tmp_path / "reach.yaml").write_text("mine\n")
    result = runner.invoke(app, ["init", str(tmp_path)])
    assert result.exit_code == 2 and "already has reach.yaml" in result.stderr and "--force" in result.stderr
    assert (tmp_path / "reach.yaml").read_text() == "mine\n" and not (tmp_path / "model.yaml").exists()
    assert runner.invoke(app, ["init", str(tmp_path), "--force"]).exit_code == 0
    assert (tmp_path / "reach.yaml").read_text() == (CONFIGS / "reach.yaml").read_text()


def test_the_wheel_carries_the_configs_and_py_typed(tmp_path: Path):
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--quiet", "--wheel-dir", str(tmp_path)],
        capture_output=True, text=True,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = tmp_path.glob("fittsctl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {f"fittsctl/configs/{name}" for name in EXPECTED} | {"fittsctl/py.typed"} <= names
