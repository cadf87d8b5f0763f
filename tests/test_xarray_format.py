"""Every result.h5 opens with xarray (h5netcdf): as a datatree, and group by group, with a coordinate for every
dimension, equal to the dimension scales h5py reads, each with its units and description; and the snippets of
FORMAT.md's "Reading with xarray" run and give what h5py computes."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from fittsctl.analysis.noise_check import check_noise, store_noise_check
from fittsctl.config import load_task
from fittsctl.runs.stages import run_mpc, run_plan
from tests.conftest import CONFIGS, REPO

xr = pytest.importorskip("xarray")
pytest.importorskip("h5netcdf")

NODES = 20
POINTS = NODES + 1
SAMPLES = 50
STARTS = 2
STATES = ["shoulder_angle", "elbow_angle", "shoulder_velocity", "elbow_velocity"]
STATE_UNITS = "rad, rad, rad/s, rad/s"
SCALE_UNITS = {
    "time": "s", "plan_time": "s", "interval": "s", "sample": "1", "muscle": "1", "start": "1", "measurement": "1",
    "sensed": "m, m, m/s, m/s",
    "state_variable": STATE_UNITS, "state_row": STATE_UNITS, "state_column": STATE_UNITS,
    "axis": "m", "axis_row": "m", "axis_column": "m",
}
LABELS = {"state_variable": STATES, "state_row": STATES, "state_column": STATES, "sensed": ["p_x", "p_y", "v_x", "v_y"],
          "axis": ["x", "y"], "axis_row": ["x", "y"], "axis_column": ["x", "y"]}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A plan, the same plan after check-noise, one MPC repeat (true state, and with the EKF) and a plan from two
    random starts, of the example task with 20 intervals."""
    root = tmp_path_factory.mktemp("xarray")
    task = load_task(CONFIGS / "reach.yaml", None, [f"nodes={NODES}", "mpc.repeats=1"])
    run_plan(task, root / "plan")
    shutil.copytree(root / "plan", root / "checked")
    store_noise_check(root / "checked", check_noise(root / "checked", samples=SAMPLES, seed=2))
    run_mpc(task, root / "mpc")
    run_plan(task.with_changes(planning={"starts": STARTS}), root / "starts")
    run_mpc(task.with_changes(**{"mpc.estimator": "ekf"}), root / "ekf")
    return {"plan": root / "plan" / "result.h5", "checked": root / "checked" / "result.h5",
            "mpc": root / "mpc" / "repeat-000" / "result.h5", "starts": root / "starts" / "result.h5",
            "ekf": root / "ekf" / "repeat-000" / "result.h5"}


def _plan_dims(time: str) -> tuple[dict, dict]:
    labels = {"state_variable": 4, "muscle": 6, "state_row": 4, "state_column": 4}
    return {time: POINTS, **labels}, {time: POINTS, "axis": 2, "axis_row": 2, "axis_column": 2}


def _expected_dims(kind: str, path: Path) -> dict[str, dict[str, int]]:
    """The dimensions of every group holding datasets, written out from FORMAT.md."""
    root, hand = _plan_dims("time")
    if kind == "plan":
        return {"/": root, "/hand": hand}
    if kind == "checked":
        check = {"time": POINTS, "state_variable": 4, "state_row": 4, "state_column": 4, "axis": 2, "axis_row": 2,
                 "axis_column": 2, "sample": SAMPLES}
        return {"/": root, "/hand": hand, "/check_noise": check}
    if kind == "starts":
        plan, plan_hand = _plan_dims("plan_time")
        starts = {f"/starts/{k:03d}": plan for k in range(STARTS)} | {f"/starts/{k:03d}/hand": plan_hand for k in range(STARTS)}
        return {"/": root, "/hand": hand, "/starts": {"start": STARTS}, **starts}
    with h5py.File(path) as result:
        executed, plans = len(result["state"]), sorted(result["plans"])
    plan, plan_hand = _plan_dims("plan_time")
    expected = {"/": {"time": executed, "interval": executed - 1, "state_variable": 4, "muscle": 6},
                "/hand": {"time": executed, "axis": 2}}
    for name in plans:
        expected[f"/plans/{name}"], expected[f"/plans/{name}/hand"] = plan, plan_hand
    if kind == "ekf":
        expected["/estimate"] = {"time": executed, "state_variable": 4, "state_row": 4, "state_column": 4}
        expected["/measurement"] = {"measurement": executed - 1, "sensed": 4}
    return expected


def _groups_with_datasets(path: Path) -> list[str]:
    names = []
    with h5py.File(path) as result:
        def visit(group: h5py.Group) -> None:
            if any(isinstance(item, h5py.Dataset) for item in group.values()):
                names.append(group.name)
            for item in group.values():
                if isinstance(item, h5py.Group):
                    visit(item)
        visit(result)
    return names


def _h5py_scales(path: Path, group_name: str) -> dict[str, tuple[np.ndarray, dict]]:
    """The dimension scales the datasets of one group use, read with h5py: name -> (values, attributes); each
    must lie in the group itself."""
    scales = {}
    with h5py.File(path) as result:
        group = result[group_name]
        for dataset in group.values():
            if not isinstance(dataset, h5py.Dataset) or dataset.is_scale:
                continue
            for dimension in dataset.dims:
                assert len(dimension) == 1, f"{dataset.name}: {len(dimension)} scales on one dimension"
                scale = dimension[0]
                assert scale.parent.name == group.name, f"{dataset.name} uses {scale.name} of another group"
                values = scale.asstr()[:] if h5py.check_string_dtype(scale.dtype) else scale[:]
                scales[scale.name.rsplit("/", 1)[-1]] = (values, dict(scale.attrs))
    return scales


@pytest.mark.parametrize("kind", ["plan", "checked", "mpc", "starts", "ekf"])
def test_every_group_opens_alone_with_a_coordinate_for_every_dimension(runs, kind):
    path = runs[kind]
    expected = _expected_dims(kind, path)
    assert sorted(_groups_with_datasets(path)) == sorted(expected)
    for group, dims in expected.items():
        scales = _h5py_scales(path, group)
        assert {name: len(values) for name, (values, _) in scales.items()} == dims, group
        with xr.open_dataset(path, engine="h5netcdf", group=group) as data:
            assert dict(data.sizes) == dims, group
            assert set(data.coords) == set(dims), group
            for name, (values, attributes) in scales.items():
                coordinate = data[name]
                assert coordinate.dims == (name,)
                np.testing.assert_array_equal(coordinate.values, values)
                assert attributes["units"] == coordinate.attrs["units"] == SCALE_UNITS[name], (group, name)
                assert isinstance(attributes["description"], str) and len(attributes["description"]) > 5
                assert coordinate.attrs["description"] == attributes["description"]
                if name in LABELS:
                    assert list(values) == LABELS[name]
            for variable in data.data_vars.values():
                assert variable.attrs["units"] and variable.attrs["description"]


@pytest.mark.parametrize("kind", ["plan", "checked", "mpc", "starts", "ekf"])
def test_the_whole_file_opens_as_a_datatree_with_the_values_h5py_reads(runs, kind):
    path = runs[kind]
    with xr.open_datatree(path, engine="h5netcdf") as tree, h5py.File(path) as result:
        for group, dims in _expected_dims(kind, path).items():
            # with the coordinates it inherits (a child drops identical copies); the root's coordinate time would
            # hide /measurement/time (when each measurement was taken), so that group is read without inheritance
            node = tree[group].to_dataset(inherit=group != "/measurement")
            stored = {name: item for name, item in result[group].items() if isinstance(item, h5py.Dataset) and not item.is_scale}
            assert set(node.data_vars) == set(stored), group
            for name, dataset in stored.items():
                assert set(node[name].dims) <= set(dims)
                stored_values = dataset.asstr()[:] if h5py.check_string_dtype(dataset.dtype) else dataset[:]
                np.testing.assert_array_equal(node[name].values, stored_values)
            for name, length in dims.items():
                scale = result[group][name]
                values = scale.asstr()[:] if h5py.check_string_dtype(scale.dtype) else scale[:]
                assert node.sizes[name] == length
                np.testing.assert_array_equal(node[name].values, values)
        np.testing.assert_array_equal(tree["hand"]["time"].values, result["time"][:])
        if kind == "mpc":
            assert len(result["time"]) != POINTS  # the executed time differs from a plan's: hence plan_time
            for name in result["plans"]:
                plan = tree["plans"][name]
                assert plan["plan_time"].values[0] == pytest.approx(result["plans"][name].attrs["start_time"])
                np.testing.assert_array_equal(plan["hand"]["plan_time"].values, plan["plan_time"].values)


def test_the_estimate_and_measurements_of_an_ekf_repeat_open_with_xarray(runs):
    path = runs["ekf"]
    with xr.open_datatree(path, engine="h5netcdf") as tree, h5py.File(path) as result:
        executed, measurements = len(result["time"]), len(result["measurement/time"])
        assert measurements == executed - 1  # one measurement at the end of each executed interval
        estimate = tree["estimate"].to_dataset()  # the group's own copies of the executed time and the state labels
        assert estimate["state"].dims == ("time", "state_variable")
        assert estimate["covariance"].dims == ("time", "state_row", "state_column")
        np.testing.assert_array_equal(estimate["state"].values, result["estimate/state"][:])
        np.testing.assert_array_equal(estimate["covariance"].values, result["estimate/covariance"][:])
        np.testing.assert_array_equal(estimate["time"].values, result["time"][:])
        assert estimate["state_variable"].values.tolist() == STATES
        assert estimate["state"].attrs["units"] == STATE_UNITS
        with xr.open_dataset(path, engine="h5netcdf", group="measurement") as measurement:
            assert dict(measurement.sizes) == {"measurement": measurements, "sensed": 4}
            assert measurement["sensed"].values.tolist() == ["p_x", "p_y", "v_x", "v_y"]
            np.testing.assert_array_equal(measurement["value"].values, result["measurement/value"][:])
            delay = float(result["sensing"].attrs["delay_s"])
            np.testing.assert_allclose(measurement["delivered"].values - measurement["time"].values, delay, atol=1e-12)
            np.testing.assert_allclose(measurement["time"].values, result["time"][1:], rtol=1e-12)


def _format_snippets() -> list[str]:
    text = (REPO / "docs" / "FORMAT.md").read_text()
    section = text.split("### Reading with xarray", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.DOTALL)


def test_the_reading_with_xarray_snippets_of_format_md_run_and_agree_with_h5py(runs, tmp_path, monkeypatch):
    (tmp_path / "runs" / "reach").mkdir(parents=True)
    (tmp_path / "runs" / "reach-mpc" / "repeat-000").mkdir(parents=True)
    shutil.copy(runs["checked"], tmp_path / "runs" / "reach" / "result.h5")
    shutil.copy(runs["mpc"], tmp_path / "runs" / "reach-mpc" / "repeat-000" / "result.h5")
    monkeypatch.chdir(tmp_path)
    snippets = _format_snippets()
    assert len(snippets) == 4
    names: dict = {}
    for snippet in snippets:
        exec(compile(snippet, "FORMAT.md", "exec"), names)
    with h5py.File(runs["checked"]) as result:
        speed = np.linalg.norm(result["hand/velocity"][:], axis=1)
        assert names["peak_time_s"] == result["time"][int(np.argmax(speed))]
        np.testing.assert_allclose(names["end_std_m"], np.sqrt(np.diag(result["hand/position_covariance"][-1])))
        np.testing.assert_allclose(names["empirical_std_m"], np.std(result["check_noise/end_points"][:], axis=0, ddof=1))
    with h5py.File(runs["mpc"]) as result:
        assert names["starts_s"] == [result["plans"][name].attrs["start_time"] for name in sorted(result["plans"])]
        np.testing.assert_array_equal(names["first_plan"].values, result["plans/000/hand/position"][:])
        assert names["first_plan"].dims == ("plan_time", "axis") and names["executed"].dims == ("time", "axis")
