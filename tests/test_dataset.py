"""The tidy datasets of runs and sweeps, and their export: every value against independent reads of the
run folders with h5py, json and numpy."""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path
from typing import get_args

import h5py
import numpy as np
import pandas as pd
import pytest
import xarray as xr
import yaml
from typer.testing import CliRunner

from fittsctl import load_run as exported_load_run
from fittsctl.cli.commands import ExportFormatChoice, app
from fittsctl.config import load_sweep_config
from fittsctl.analysis.dataset import (
    EXPORT_FORMATS,
    SCALARS,
    export_sweep,
    load_run,
    load_sweep,
    per_trial,
    to_csv_text,
)
from fittsctl.errors import InputError, RunFormatError
from fittsctl.runs.stages import run_mpc
from fittsctl.runs.sweep import run_sweep
from fittsctl.runs.trials import enumerate_trials
from tests.conftest import PLANNING_STARTS, QUICK, damage_sweep, parabola_peak

runner = CliRunner()


def _stored_config(result: h5py.File) -> dict:
    return yaml.safe_load(result.attrs["config"])


def _hand(lengths: tuple[float, float], state: np.ndarray) -> np.ndarray:
    """Hand position (m) of joint angles state[:2], written out (docs/MODEL.md)."""
    l1, l2 = lengths
    q1, q2 = state[0], state[1]
    return np.array([l1 * math.cos(q1) + l2 * math.cos(q1 + q2), l1 * math.sin(q1) + l2 * math.sin(q1 + q2)])


def _hand_velocity(lengths: tuple[float, float], state: np.ndarray) -> np.ndarray:
    """Hand velocity J(q) dq (m/s), written out."""
    l1, l2 = lengths
    q1, q2, dq1, dq2 = state
    return np.array([
        -(l1 * math.sin(q1) + l2 * math.sin(q1 + q2)) * dq1 - l2 * math.sin(q1 + q2) * dq2,
        (l1 * math.cos(q1) + l2 * math.cos(q1 + q2)) * dq1 + l2 * math.cos(q1 + q2) * dq2,
    ])


def _velocity_std(lengths: tuple[float, float], state: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """Per-axis std of the hand velocity: V P V^T with V = dv/dx by central differences."""
    step = 1e-6
    jacobian = np.column_stack([
        (_hand_velocity(lengths, state + step * unit) - _hand_velocity(lengths, state - step * unit)) / (2 * step)
        for unit in np.eye(4)
    ])
    return np.sqrt(np.diag(jacobian @ covariance @ jacobian.T))


def _expected_row(sweep_dir: Path, relative: str) -> dict:
    """Every scalar of one run, read independently from its result.h5 (and an MPC run's summary.json)."""
    path = sweep_dir / relative
    with h5py.File(path) as result:
        config = _stored_config(result)
        lengths = (config["model"]["skeleton"]["l1"], config["model"]["skeleton"]["l2"])
        task = result["task"].attrs
        radius, target = float(task["radius"]), np.asarray(task["target"])
        distance = float(np.linalg.norm(_hand(lengths, np.asarray(task["start_state"])) - target))
        time, velocity = result["time"][:], result["hand/velocity"][:]
        speed = np.linalg.norm(velocity, axis=1)
        mode = str(result.attrs["mode"])
        if mode == "plan":
            solver = result["solver"].attrs
            iterations, solve_time = int(solver["iterations"]), float(solver["solve_time_s"])
            final = result
            repeat = -1
        else:
            repeat = int(result.attrs["repeat"])
            summary = json.loads((path.parent.parent / "summary.json").read_text())
            entry = next(entry for entry in summary["per_repeat"] if entry["repeat"] == repeat)
            iterations = entry["first_plan_iterations"] + sum(entry["replan_iterations"])
            solve_time = entry["first_plan_solve_time_s"] + sum(entry["replan_solve_time_s"])
            converged = [name for name in sorted(result["plans"]) if result["plans"][name]["solver"].attrs["success"]]
            final = result["plans"][converged[-1]]  # the last plan executed (a failed replan is not)
        position_std = np.sqrt(np.diag(final["hand/position_covariance"][-1]))
        velocity_std = _velocity_std(lengths, final["state"][-1], final["covariance"][-1])
        velocity_accuracy = float(task["velocity_accuracy"])
        width = 2 * radius
        return {
            "mode": mode, "repeat": repeat, "target_x": target[0], "target_y": target[1], "radius": radius,
            "distance": distance, "formulation": config["formulation"],
            "success": bool(result.attrs["success"]), "status": str(result.attrs["status"]),
            "duration_s": float(result.attrs["duration"]), "iterations": iterations, "solve_time_s": solve_time,
            "wall_time_s": float(result.attrs["wall_time_s"]),
            "peak_speed_m_s": parabola_peak(time, speed)[0], "peak_time_normalized": parabola_peak(time, speed)[1] / time[-1],
            "id_fitts": math.log2(2 * distance / width), "id_shannon": math.log2(distance / width + 1),
            "id_paper_code": math.log2(distance / (2 * radius)),
            "position_bound_usage_x": position_std[0] / (radius / 2), "position_bound_usage_y": position_std[1] / (radius / 2),
            "velocity_bound_usage_x": velocity_std[0] / (velocity_accuracy / 2),
            "velocity_bound_usage_y": velocity_std[1] / (velocity_accuracy / 2),
            "n_points": len(time),
            "trajectories": {
                "time": time, "hand_position": result["hand/position"][:], "hand_velocity": velocity,
                "state": result["state"][:], "activation": result["activation"][:],
            },
        }


@pytest.fixture(scope="module")
def quick_dataset(quick_sweep) -> xr.Dataset:
    return load_sweep(quick_sweep.out)


def _result_files(sweep_dir: Path) -> list[str]:
    """The result.h5 of every plan and every MPC repeat, relative to the sweep folder."""
    found = sorted((sweep_dir / "trials").glob("plan-*/result.h5")) + sorted((sweep_dir / "trials").glob("mpc-*/repeat-*/result.h5"))
    return [str(path.relative_to(sweep_dir)) for path in found]


def test_every_scalar_and_trajectory_matches_the_result_files(quick_sweep, quick_dataset):
    ds = quick_dataset
    assert ds.sizes["trial"] == 4 + 4 * 2  # 4 plans, 4 MPC tasks of 2 repeats: one row per run
    assert sorted(ds["path"].values.tolist()) == sorted(_result_files(quick_sweep.out))
    padded = ds.sizes["point"]
    for index in range(ds.sizes["trial"]):
        row = ds.isel(trial=index)
        expected = _expected_row(quick_sweep.out, str(row["path"].values))
        trial_folder = Path(str(row["path"].values)).parts[1]
        assert str(row["trial_id"].values) == trial_folder
        for name in ("mode", "repeat", "formulation", "success", "status", "iterations", "n_points"):
            assert row[name].values.item() == expected[name], name
        for name in ("target_x", "target_y", "radius", "distance", "duration_s", "solve_time_s", "wall_time_s",
                     "peak_speed_m_s", "peak_time_normalized", "id_fitts", "id_shannon", "id_paper_code",
                     "position_bound_usage_x", "position_bound_usage_y"):
            assert float(row[name]) == pytest.approx(expected[name], rel=1e-12, abs=1e-15), name
        for name in ("velocity_bound_usage_x", "velocity_bound_usage_y"):  # against finite differences
            assert float(row[name]) == pytest.approx(expected[name], rel=1e-6), name
        points = expected["n_points"]
        for name, values in expected["trajectories"].items():
            np.testing.assert_array_equal(row[name].values[:points], values, err_msg=name)
            assert np.isnan(row[name].values[points:]).all() and row[name].shape[0] == padded
    # a converged plan keeps its end-point std within its bounds (to IPOPT's constraint tolerance)
    plans = ds.isel(trial=np.flatnonzero(ds["mode"].values == "plan"))
    assert (plans["position_bound_usage_x"] <= 1 + 1e-6).all() and (plans["velocity_bound_usage_y"] <= 1 + 1e-6).all()


def test_rows_follow_the_trial_order_and_grid_values_are_coordinates(quick_sweep, quick_dataset):
    ds = quick_dataset
    grid = yaml.safe_load(quick_sweep.sweep_file.read_text())["grid"]
    assert list(grid) == ["radius", "target"]  # the fixture's file, written with sorted keys
    expected = []
    for mode, repeats in (("plan", [-1]), ("mpc", [0, 1])):
        for radius in grid["radius"]:
            for target in grid["target"]:
                expected += [(mode, repeat, target, radius) for repeat in repeats]
    got = [
        (mode, repeat, [x, y], radius)
        for mode, repeat, x, y, radius in zip(
            ds["mode"].values, ds["repeat"].values.tolist(), ds["target_x"].values.tolist(), ds["target_y"].values.tolist(),
            ds["radius"].values.tolist(),
        )
    ]
    assert got == expected
    assert "target" not in ds.coords  # the grid key target is target_x and target_y, not JSON text
    np.testing.assert_array_equal(ds["target_x"].values, [row[2][0] for row in expected])
    np.testing.assert_array_equal(ds["target_y"].values, [row[2][1] for row in expected])
    assert json.loads(ds.attrs["grid_keys"]) == ["radius", "target"]
    assert ds.attrs["trials_in_sweep"] == 8 and json.loads(ds.attrs["absent_trials"]) == []
    # units and descriptions on every per-run variable
    for name in [*SCALARS, "target_x", "radius", "distance", "hand_position", "state"]:
        assert "units" in ds[name].attrs and ds[name].attrs["description"], name
    assert ds["duration_s"].attrs["units"] == "s" and ds["id_fitts"].attrs["units"] == "bit"


def test_mode_filter_keeps_the_rows_of_one_mode(quick_dataset, quick_sweep):
    plans = load_sweep(quick_sweep.out, mode="plan")
    full = quick_dataset
    plan_rows = np.flatnonzero(full["mode"].values == "plan")
    assert plans.sizes["trial"] == 4 and set(plans["mode"].values) == {"plan"}
    xr.testing.assert_equal(per_trial(plans), per_trial(full.isel(trial=plan_rows)))
    xr.testing.assert_equal(plans["state"], full["state"].isel(trial=plan_rows, point=slice(0, plans.sizes["point"])))
    assert plans.sizes["point"] == 41  # padded to the longest plan, not the longest MPC repeat
    mpc = load_sweep(quick_sweep.out, mode="mpc")
    assert mpc.sizes["trial"] == 8 and set(mpc["repeat"].values.tolist()) == {0, 1}
    with pytest.raises(InputError, match="'both' is not one of plan, plan-feedback, mpc, mpc-ekf"):
        load_sweep(quick_sweep.out, mode="both")


def test_scalars_round_trip_through_a_dataframe(quick_dataset):
    frame = per_trial(quick_dataset).to_dataframe()
    assert len(frame) == quick_dataset.sizes["trial"]
    assert set(SCALARS) | {"trial_id", "mode", "repeat", "target_x", "radius", "distance"} <= set(frame.columns)
    assert "time" not in frame.columns and "hand_position" not in frame.columns
    for name in frame.columns:
        values = quick_dataset[name].values
        if values.dtype.kind == "f":
            np.testing.assert_array_equal(frame[name].to_numpy(dtype=float), values)
        else:
            assert frame[name].tolist() == values.tolist(), name


def test_load_run_reads_a_plan_a_repeat_and_an_mpc_folder(quick_sweep, quick_dataset):
    full = per_trial(quick_dataset).drop_vars(["path"])
    plan_folder = quick_sweep.plan_folders[0]
    for path in (plan_folder, plan_folder / "result.h5"):
        run = load_run(path)
        assert run.sizes["trial"] == 1 and run["path"].item() == str(plan_folder / "result.h5")
        xr.testing.assert_equal(per_trial(run).drop_vars("path"), full.isel(trial=[0]))
    mpc_folder = min((quick_sweep.out / "trials").glob("mpc-*"))
    mpc = load_run(mpc_folder)
    rows = np.flatnonzero(quick_dataset["trial_id"].values == mpc_folder.name)
    assert mpc["repeat"].values.tolist() == [0, 1]
    xr.testing.assert_equal(per_trial(mpc).drop_vars("path"), full.isel(trial=rows))
    repeat = load_run(mpc_folder / "repeat-001")
    xr.testing.assert_equal(per_trial(repeat).drop_vars("path"), full.isel(trial=rows[1:]))
    assert exported_load_run is load_run


def test_bad_paths_are_run_format_errors(tmp_path: Path, quick_sweep):
    (tmp_path / "empty").mkdir()
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "result.h5").write_text("not HDF5")
    with h5py.File(tmp_path / "foreign.h5", "w") as foreign:
        foreign["x"] = [1.0]
    for path, message in (
        (tmp_path / "missing", "no such file or folder"),
        (tmp_path / "empty", "not a fittsctl run folder"),
        (tmp_path / "text", "corrupt or incomplete result.h5"),
        (tmp_path / "foreign.h5", "not a fittsctl result"),
    ):
        with pytest.raises(RunFormatError, match=message):
            load_run(path)
    with pytest.raises(RunFormatError, match="not a fittsctl sweep folder"):
        load_sweep(quick_sweep.plan_folders[0])
    (tmp_path / "empty" / "sweep.yaml").write_text("grid: [unclosed\n")
    with pytest.raises(RunFormatError, match="not a readable fittsctl sweep"):
        load_sweep(tmp_path / "empty")


def test_missing_error_and_corrupt_trials_are_absent(tmp_path: Path, quick_sweep):
    copy = tmp_path / "sweep"
    shutil.copytree(quick_sweep.out, copy)
    plans, mpcs = damage_sweep(copy)
    ds = load_sweep(copy)
    assert json.loads(ds.attrs["absent_trials"]) == [[plans[0].name, "missing"], [plans[1].name, "error"], [mpcs[2].name, "corrupt"]]
    present = set(ds["trial_id"].values.tolist())
    assert present == {folder.name for folder in plans[2:] + mpcs[:2] + mpcs[3:]}
    assert ds.sizes["trial"] == 2 + 3 * 2


def test_a_failed_trial_is_present_and_dotted_and_text_grid_keys_are_coordinates(tmp_path: Path):
    data = yaml.safe_load(QUICK.read_text())
    data["base"].update(target=[0.0, 0.40], radius=0.03)
    data.update(model=str(QUICK.parent / "model.yaml"), grid={"solver.max_iter": [3, 1000], "noise_linearization": ["zero"]})
    sweep_file = tmp_path / "failing.yaml"
    sweep_file.write_text(yaml.safe_dump(data))
    sweep = load_sweep_config(sweep_file)
    run_sweep(sweep, enumerate_trials(sweep, sweep_file), tmp_path / "out", workers=1)
    ds = load_sweep(tmp_path / "out")
    assert ds["solver.max_iter"].values.tolist() == [3, 1000] and ds["solver.max_iter"].dtype == np.int64
    assert ds["noise_linearization"].values.tolist() == ["zero", "zero"]
    for index, relative in enumerate(ds["path"].values):
        with h5py.File(tmp_path / "out" / relative) as result:
            assert bool(ds["success"][index]) == bool(result.attrs["success"])
            assert ds["status"].values[index] == result.attrs["status"]
            assert int(ds["iterations"][index]) == int(result["solver"].attrs["iterations"])
    assert ds["success"].values.tolist() == [False, True] and ds["status"].values[0] == "Maximum_Iterations_Exceeded"
    xr.testing.assert_identical(
        xr.open_dataset(_exported(tmp_path / "out", "netcdf", tmp_path / "failing.nc"), engine="h5netcdf").load(), ds
    )


def _exported(sweep_dir: Path, file_format: str, destination: Path) -> Path:
    export_sweep(sweep_dir, file_format, destination)
    return destination


def test_netcdf_export_reopens_equal(tmp_path: Path, quick_sweep, quick_dataset):
    destination = tmp_path / "quick.nc"
    result = runner.invoke(app, ["export", str(quick_sweep.out), "--to", "netcdf", str(destination)])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == str(destination)
    with xr.open_dataset(destination, engine="h5netcdf") as reopened:
        xr.testing.assert_identical(reopened.load(), quick_dataset)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["quick.nc"]  # no temporary file left


def test_csv_export_reads_back_to_the_same_scalars(tmp_path: Path, quick_sweep, quick_dataset):
    destination = tmp_path / "quick.csv"
    result = runner.invoke(app, ["export", str(quick_sweep.out), "--to", "csv", str(destination)])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(destination)
    ds = quick_dataset
    assert len(table) == ds.sizes["trial"]
    renamed = {"target_x": "target_x_m", "target_y": "target_y_m", "radius": "radius_m", "distance": "distance_m",
               "id_fitts": "id_fitts_bits", "id_shannon": "id_shannon_bits", "id_paper_code": "id_paper_code_bits",
               "duration_mean_over_starts": "duration_mean_over_starts_s", "duration_std_over_starts": "duration_std_over_starts_s"}
    expected_columns = ["trial_id", "mode", "repeat", "formulation", "target_x_m", "target_y_m", "radius_m", "distance_m",
                        "path", *(renamed.get(name, name) for name in SCALARS)]
    assert list(table.columns) == expected_columns
    assert {"estimator", "true_end_inside", "end_error_m", "end_nees"} <= set(table.columns)
    for name in [*SCALARS, "trial_id", "mode", "repeat", "target_x", "radius", "distance"]:
        column, values = table[renamed.get(name, name)], ds[name].values
        if values.dtype.kind == "f":  # written to 12 significant digits (outputs.csv_number)
            np.testing.assert_allclose(column.to_numpy(dtype=float), values, rtol=1e-11, atol=0, err_msg=name)
        else:
            assert column.tolist() == values.tolist(), name


def test_export_bad_input_exits_2(tmp_path: Path, quick_sweep):
    bad_format = runner.invoke(app, ["export", str(quick_sweep.out), "--to", "xlsx", str(tmp_path / "x.xlsx")])
    assert bad_format.exit_code == 2 and "xlsx" in bad_format.output
    no_sweep = runner.invoke(app, ["export", str(tmp_path), "--to", "csv", str(tmp_path / "x.csv")])
    assert no_sweep.exit_code == 2 and "not a fittsctl sweep folder" in no_sweep.output
    no_folder = runner.invoke(app, ["export", str(quick_sweep.out), "--to", "csv", str(tmp_path / "nope" / "x.csv")])
    assert no_folder.exit_code == 2 and "cannot write" in no_folder.output
    assert not (tmp_path / "x.csv").exists()


def test_export_choices_are_the_dataset_formats():
    assert get_args(ExportFormatChoice) == EXPORT_FORMATS
    assert "netcdf | csv" in runner.invoke(app, ["export", "--help"]).output


def test_a_feedback_plan_is_mode_plan_feedback_with_formulation_feedback(formulation_sweep):
    dataset = load_sweep(formulation_sweep.out)
    modes = dict(zip(dataset["trial_id"].values, zip(dataset["mode"].values, dataset["formulation"].values)))
    assert modes == {formulation_sweep.folder("open-loop").name: ("plan", "open-loop"),
                     formulation_sweep.folder("feedback").name: ("plan-feedback", "feedback")}
    feedback = load_sweep(formulation_sweep.out, mode="plan-feedback")
    assert feedback["trial_id"].values.tolist() == [formulation_sweep.folder("feedback").name]
    assert load_run(formulation_sweep.folder("feedback"))["mode"].values.tolist() == ["plan-feedback"]


def _mean_and_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample std (n - 1; NaN for one value), written out."""
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((value - mean) ** 2 for value in values) / (len(values) - 1)) if len(values) > 1 else math.nan


def test_multi_start_variables_match_the_starts_datasets(planning_sweep):
    ds = load_sweep(planning_sweep.out)
    assert ds.sizes["trial"] == 4
    for index in range(ds.sizes["trial"]):
        row = ds.isel(trial=index)
        with h5py.File(planning_sweep.out / str(row["path"].values)) as result:
            starts = result["starts"]
            success, optimum = starts["success"][:].astype(bool), starts["optimum"][:].tolist()
            durations, selected = starts["duration"][:].tolist(), int(starts.attrs["selected"])
            root_duration = float(result.attrs["duration"])
        converged = [duration for duration, ok in zip(durations, success) if ok]
        assert int(row["starts"]) == len(durations) == PLANNING_STARTS
        assert int(row["converged_starts"]) == len(converged)
        assert int(row["optima"]) == len({label for label in optimum if label >= 0})
        assert float(row["starts_at_best_fraction"]) == optimum.count(0) / PLANNING_STARTS
        assert int(row["selected_start"]) == selected
        if converged:
            mean, std = _mean_and_std(converged)
            assert float(row["duration_mean_over_starts"]) == pytest.approx(mean, rel=1e-12)
            assert float(row["duration_std_over_starts"]) == pytest.approx(std, rel=1e-9, abs=1e-15, nan_ok=True)
            assert root_duration == durations[selected]  # the root is the selected start
        else:
            assert selected == -1 and np.isnan(row["duration_mean_over_starts"]) and np.isnan(row["duration_std_over_starts"])
    assert ds["starts"].attrs["units"] == "1" and ds["duration_mean_over_starts"].attrs["units"] == "s"
    header = to_csv_text(ds).splitlines()[0].split(",")
    assert {"starts", "converged_starts", "optima", "starts_at_best_fraction", "duration_mean_over_starts_s",
            "duration_std_over_starts_s", "selected_start"} <= set(header)


def test_a_run_without_starts_is_one_start_of_its_first_plan(quick_sweep, quick_dataset):
    ds = quick_dataset
    for index in range(ds.sizes["trial"]):
        row = ds.isel(trial=index)
        with h5py.File(quick_sweep.out / str(row["path"].values)) as result:
            assert "starts" not in result
            if str(result.attrs["mode"]) == "plan":
                converged, planned = bool(result.attrs["success"]), float(result.attrs["duration"])
            else:
                first = result["plans/000"]
                converged, planned = bool(first["solver"].attrs["success"]), float(first["plan_time"][-1] - first["plan_time"][0])
        assert int(row["starts"]) == 1
        assert int(row["converged_starts"]) == int(row["optima"]) == int(converged)
        assert float(row["starts_at_best_fraction"]) == float(converged)
        assert int(row["selected_start"]) == (0 if converged else -1)
        if converged:
            assert float(row["duration_mean_over_starts"]) == pytest.approx(planned, rel=1e-12)
            assert np.isnan(row["duration_std_over_starts"])  # one start: no spread to estimate


@pytest.fixture(scope="module")
def ekf_run(tmp_path_factory, reach_task) -> Path:
    """Two repeats of the example reach by MPC with the extended Kalman filter."""
    folder = tmp_path_factory.mktemp("ekf") / "reach-ekf"
    run_mpc(reach_task.with_changes(**{"mpc.estimator": "ekf", "mpc.repeats": 2}), folder)
    return folder


def test_an_ekf_repeat_has_its_estimator_true_end_point_and_end_nees(ekf_run, tmp_path: Path):
    ds = load_run(ekf_run)
    assert ds["mode"].values.tolist() == ["mpc-ekf", "mpc-ekf"] and ds["repeat"].values.tolist() == [0, 1]
    assert ds["estimator"].values.tolist() == ["ekf", "ekf"] and ds["true_end_inside"].dtype == bool
    for index in range(2):
        row = ds.isel(trial=index)
        with h5py.File(str(row["path"].values)) as result:
            task = result["task"].attrs
            target, radius = np.asarray(task["target"]), float(task["radius"])
            end = result["hand/position"][-1]
            error = result["state"][-1] - result["estimate/state"][-1]
            nees = float(error @ np.linalg.inv(result["estimate/covariance"][-1]) @ error)
        assert bool(row["true_end_inside"]) == bool(np.all(np.abs(end - target) < radius))
        assert float(row["end_error_m"]) == pytest.approx(math.hypot(*(end - target)), rel=1e-9)
        assert float(row["end_nees"]) == pytest.approx(nees, rel=1e-9)
    summary = json.loads((ekf_run / "summary.json").read_text())
    assert ds["end_nees"].values.tolist() == pytest.approx([entry["end_nees"] for entry in summary["per_repeat"]])
    assert ds["end_error_m"].attrs["units"] == "m" and ds["end_nees"].attrs["units"] == "1"
    destination = tmp_path / "ekf.nc"
    ds.to_netcdf(destination, engine="h5netcdf")
    with xr.open_dataset(destination, engine="h5netcdf") as reopened:
        xr.testing.assert_identical(reopened.load(), ds)
    table = pd.read_csv(io.StringIO(to_csv_text(ds)))
    assert table["estimator"].tolist() == ["ekf", "ekf"]
    assert table["true_end_inside"].tolist() == ds["true_end_inside"].values.tolist()
    np.testing.assert_allclose(table["end_nees"].to_numpy(), ds["end_nees"].values, rtol=1e-11, atol=0)  # 12 digits in the CSV


def test_true_state_rows_and_plans_have_no_end_nees(quick_sweep, quick_dataset):
    ds = quick_dataset
    for index in range(ds.sizes["trial"]):
        row = ds.isel(trial=index)
        with h5py.File(quick_sweep.out / str(row["path"].values)) as result:
            task = result["task"].attrs
            end_error = math.hypot(*(result["hand/position"][-1] - np.asarray(task["target"])))
            if str(result.attrs["mode"]) == "plan":
                estimator, inside = "none", bool(result.attrs["success"])
            else:
                estimator, inside = "true-state", bool(result.attrs["true_end_inside"])
                assert float(result.attrs["end_error"]) == pytest.approx(end_error, rel=1e-12)
        assert str(row["estimator"].values) == estimator and bool(row["true_end_inside"]) == inside
        assert float(row["end_error_m"]) == pytest.approx(end_error, rel=1e-12) and np.isnan(row["end_nees"])


def test_an_mpc_repeat_of_an_older_version_used_the_true_state(tmp_path: Path, quick_sweep):
    folder = tmp_path / "repeat"
    shutil.copytree(min((quick_sweep.out / "trials").glob("mpc-*")) / "repeat-000", folder)
    with h5py.File(folder / "result.h5", "a") as result:
        for name in ("estimator", "true_end_inside", "end_error"):
            del result.attrs[name]
        reached = bool(result.attrs["reached"])
        end_error = math.hypot(*(result["hand/position"][-1] - np.asarray(result["task"].attrs["target"])))
    row = load_run(folder).isel(trial=0)
    assert str(row["mode"].values) == "mpc" and str(row["estimator"].values) == "true-state"
    assert bool(row["true_end_inside"]) == reached
    assert float(row["end_error_m"]) == pytest.approx(end_error, rel=1e-12) and np.isnan(row["end_nees"])


def test_a_sweep_over_the_estimator_has_the_modes_mpc_and_mpc_ekf(tmp_path: Path):
    data = yaml.safe_load(QUICK.read_text())
    data.update(name="estimators", model=str(QUICK.parent / "model.yaml"), modes=["mpc"], mpc={"repeats": 1},
                grid={"target": [[0.0, 0.45]], "radius": [0.03], "mpc.estimator": ["true-state", "ekf"]})
    sweep_file = tmp_path / "estimators.yaml"
    sweep_file.write_text(yaml.safe_dump(data))
    sweep = load_sweep_config(sweep_file)
    run_sweep(sweep, enumerate_trials(sweep, sweep_file), tmp_path / "out", workers=1)
    ds = load_sweep(tmp_path / "out")
    assert ds["mpc.estimator"].values.tolist() == ["true-state", "ekf"]
    assert ds["mode"].values.tolist() == ["mpc", "mpc-ekf"] and ds["estimator"].values.tolist() == ["true-state", "ekf"]
    assert np.isnan(ds["end_nees"].values[0]) and np.isfinite(ds["end_nees"].values[1])
    ekf = load_sweep(tmp_path / "out", mode="mpc-ekf")
    assert ekf["estimator"].values.tolist() == ["ekf"]
    xr.testing.assert_equal(per_trial(ekf), per_trial(ds.isel(trial=[1])))
