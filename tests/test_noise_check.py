"""The Monte Carlo check of the covariance propagation: the science bar, storage, reproducibility, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.mpc import run_mpc
from fittsctl.errors import RunFormatError
from fittsctl.noise_check import check_noise, store_noise_check
from fittsctl.plan import run_plan
from tests.conftest import CONFIGS

runner = CliRunner()


@pytest.fixture()
def plan_folder(tmp_path: Path) -> Path:
    run_plan(load_task(CONFIGS / "reach.yaml"), tmp_path / "plan")
    return tmp_path / "plan"


def test_end_point_std_agrees_with_the_propagation_on_the_paper_task(plan_folder: Path):
    check = check_noise(plan_folder, samples=2000, seed=1)
    # the bar of the issue is 5 %; measured here 0.3 % and 0.5 %; 2000 samples give a 1.6 % standard error
    assert np.all(np.abs(check.relative_error) < 0.05)
    assert check.predicted_endpoint_std[0] == pytest.approx(0.015, rel=1e-3)  # the active bound radius / 2
    assert 0.85 < check.inside_target_fraction < 0.97
    assert check.max_state_std_relative_error < 0.10
    with h5py.File(plan_folder / "result.h5") as result:
        planned_end = result["state"][-1]
    # the sample mean follows the planned mean to a small fraction of the spread (first-order approximation;
    # the nonlinear system has a small second-order bias, measured ~0.1 std in the end velocities)
    spread = np.sqrt(np.diag(check.empirical_state_covariance[-1]))
    assert np.all(np.abs(check.empirical_state_mean[-1] - planned_end) < 0.25 * spread)


def test_check_is_stored_atomically_and_replaced_on_a_second_run(plan_folder: Path):
    with h5py.File(plan_folder / "result.h5") as result:
        state_before = result["state"][:]
    result = runner.invoke(app, ["check-noise", str(plan_folder), "--samples", "300", "--seed", "3", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert {"samples", "seed", "predicted_endpoint_std", "empirical_endpoint_std", "relative_error",
            "inside_target_fraction"} <= set(summary)
    assert summary["samples"] == 300 and summary["seed"] == 3
    again = runner.invoke(app, ["check-noise", str(plan_folder), "--samples", "200", "--json"])
    assert again.exit_code == 0
    with h5py.File(plan_folder / "result.h5") as written:
        group = written["check_noise"]
        assert group.attrs["samples"] == 200 and group["end_points"].shape == (200, 2)
        assert group["state_covariance"].shape == (41, 4, 4) and group["hand_covariance"].shape == (41, 2, 2)
        np.testing.assert_array_equal(written["state"][:], state_before)
    assert sorted(p.name for p in plan_folder.iterdir()) == ["config.yaml", "result.h5"]


def test_same_seed_same_numbers_other_seed_other_numbers(plan_folder: Path):
    first, second, other = (check_noise(plan_folder, 200, seed) for seed in (5, 5, 6))
    np.testing.assert_array_equal(first.end_points, second.end_points)
    assert not np.array_equal(first.end_points, other.end_points)


def test_bad_input(tmp_path: Path, plan_folder: Path):
    mpc = run_mpc(load_task(CONFIGS / "reach.yaml", overrides=["mpc.repeats=1"]), tmp_path / "mpc")
    result = runner.invoke(app, ["check-noise", str(mpc.out_dir / "repeat-000")])
    assert result.exit_code == 2 and "check-noise takes a plan run" in result.stderr
    assert runner.invoke(app, ["check-noise", str(plan_folder), "--samples", "1"]).exit_code == 2
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "result.h5").write_bytes(b"not hdf5")
    result = runner.invoke(app, ["check-noise", str(broken)])
    assert result.exit_code == 2 and "corrupt or incomplete" in result.stderr and "Traceback" not in result.output
    with pytest.raises(RunFormatError):
        check_noise(tmp_path / "nowhere")
    result = runner.invoke(app, ["check-noise", str(tmp_path / "typo")])
    assert result.exit_code == 2 and f"{tmp_path / 'typo'}: no such file or folder" in result.stderr


def test_check_noise_figure(plan_folder: Path, tmp_path: Path):
    result = runner.invoke(app, ["plot", str(plan_folder), "--kind", "check-noise", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "run 'fittsctl check-noise" in result.stderr
    store_noise_check(plan_folder, check_noise(plan_folder, 300, 0))
    result = runner.invoke(app, ["plot", str(plan_folder), "--out", str(tmp_path), "--dpi", "60"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "check-noise.png").stat().st_size > 5000
    assert "check-noise.png" in result.stdout
