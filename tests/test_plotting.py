"""Figures rendered from real small run folders; the Fitts legend carries the numbers `fit` returns."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.fitting import FitOptions, fit_records, read_records
from fittsctl.mpc import run_mpc
from fittsctl.plan import run_plan
from fittsctl.plotting import FIGURE_SIZE_IN, fit_label, fitts_figure
from tests.conftest import CONFIGS

runner = CliRunner()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, quick_sweep):
    """A plan run, an MPC run of 2 repeats, and (linked) the session's quick sweep of both modes."""
    root = tmp_path_factory.mktemp("plots")
    task = load_task(CONFIGS / "reach.yaml", overrides=["mpc.repeats=2"])
    run_plan(task, root / "plan")
    run_mpc(task, root / "mpc")
    (root / "sweep").symlink_to(quick_sweep.out, target_is_directory=True)
    return root


def _png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", header[16:24])


@pytest.mark.parametrize("folder", ["plan", "mpc"])
def test_every_single_run_kind_renders(runs: Path, tmp_path: Path, folder: str):
    result = runner.invoke(app, ["plot", str(runs / folder), "--out", str(tmp_path), "--dpi", "50"])
    assert result.exit_code == 0, result.output
    written = [Path(line) for line in result.stdout.split()]
    assert [path.name for path in written] == ["velocity.png", "activations.png", "trajectory.png", "states.png"]
    for path in written:
        width, height = _png_size(path)
        assert path.stat().st_size > 5000 and 200 < width < 800 and 150 < height < 600
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(path.name for path in written)


def test_sweep_default_is_fitts_and_velocity_with_the_expected_size(runs: Path, tmp_path: Path):
    result = runner.invoke(app, ["plot", str(runs / "sweep"), "--out", str(tmp_path), "--dpi", "100"])
    assert result.exit_code == 0, result.output
    assert [Path(line).name for line in result.stdout.split()] == ["fitts.png", "velocity.png"]
    assert _png_size(tmp_path / "fitts.png") == (round(FIGURE_SIZE_IN[0] * 100), round(FIGURE_SIZE_IN[1] * 100))


@pytest.mark.parametrize("file_format, signature", [("pdf", b"%PDF"), ("svg", b"<svg")])
def test_vector_formats(runs: Path, tmp_path: Path, file_format: str, signature: bytes):
    result = runner.invoke(app, ["plot", str(runs / "sweep"), "--kind", "fitts", "--format", file_format, "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    content = (tmp_path / f"fitts.{file_format}").read_bytes()
    assert signature in content[:400] and len(content) > 5000


def test_fitts_legend_shows_the_numbers_fit_returns(runs: Path):
    report = fit_records(read_records([runs / "sweep"]), FitOptions())
    figure = fitts_figure(report, "test")
    legend = [text.get_text() for text in figure.axes[0].get_legend().get_texts()]
    fit = CliRunner().invoke(app, ["fit", str(runs / "sweep"), "--json"])
    fits = json.loads(fit.stdout)["fits"]
    for mode in ("plan", "mpc"):
        expected = f"{mode}: MD = {fits[mode]['a']:.3f} + {fits[mode]['b']:.3f} ID  (R² = {fits[mode]['r2']:.3f}, n = {fits[mode]['n_trials']})"
        assert expected in legend and fit_label(mode, report.fits[mode]) == expected
    assert any(text.startswith("human slopes 0.0393–0.1987 s/bit") for text in legend)


def test_default_out_is_the_run_folder(runs: Path):
    result = runner.invoke(app, ["plot", str(runs / "plan"), "--kind", "states"])
    assert result.exit_code == 0 and Path(result.stdout.strip()) == runs / "plan" / "figures" / "states.png"


@pytest.mark.parametrize(
    "arguments, expected",
    [
        (["plan", "--kind", "fitts"], "kind 'fitts' needs several tasks"),
        (["sweep", "--kind", "trajectory"], "kind 'trajectory' draws one run"),
        (["plan", "--kind", "spectrum"], "--kind: 'spectrum' is not one of"),
        (["plan", "--format", "bmp"], "--format: 'bmp' is not one of png, pdf, svg"),
        (["plan", "--dpi", "0"], "--dpi: 0 is out of range (10 to 1200)"),
        (["plan", "--dpi", "100000"], "--dpi: 100000 is out of range (10 to 1200)"),
        (["missing"], "no such file or folder"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(runs: Path, tmp_path: Path, arguments, expected):
    result = runner.invoke(app, ["plot", str(runs / arguments[0]), *arguments[1:], "--out", str(tmp_path / "figs")])
    assert result.exit_code == 2, result.output
    assert expected in result.stderr and "Traceback" not in result.output


def test_no_runs_and_unwritable_out(runs: Path, tmp_path: Path):
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["plot", str(empty), "--out", str(tmp_path / "figs")])
    assert result.exit_code == 2 and "no run folders" in result.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = runner.invoke(app, ["plot", str(runs / "plan"), "--out", str(blocker / "figures")])
    assert result.exit_code == 2 and "--out: cannot create or write" in result.stderr
