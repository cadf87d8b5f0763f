"""Run folders: atomic writes and the documented plan layout."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from fittsctl.config import load_task
from fittsctl.errors import ConfigError
from fittsctl.plan import run_plan
from fittsctl.outputs import write_text_atomic
from fittsctl.storage import is_complete, prepare_mpc_folder, prepare_plan_folder, prepare_repeat_folder, write_result


@pytest.fixture(scope="module")
def plan_run(tmp_path_factory, reach_task):
    return run_plan(reach_task, tmp_path_factory.mktemp("plan") / "run")


def test_failed_write_leaves_neither_file_nor_temporary(tmp_path: Path):
    def crash(result: h5py.File) -> None:
        result.create_dataset("partial", data=np.zeros(3))
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_result(tmp_path / "result.h5", crash)
    assert list(tmp_path.iterdir()) == []
    assert not is_complete(tmp_path)


def test_atomic_text_write_replaces_whole_file(tmp_path: Path):
    target = tmp_path / "config.yaml"
    write_text_atomic(target, "a: 1\n")
    write_text_atomic(target, "b: 2\n")
    assert target.read_text() == "b: 2\n" and [p.name for p in tmp_path.iterdir()] == ["config.yaml"]


def test_non_empty_out_is_refused_without_force_and_force_removes_only_what_fittsctl_wrote(tmp_path: Path):
    (tmp_path / "keep.txt").write_text("precious")
    with pytest.raises(ConfigError, match="not empty; pass --force"):
        prepare_plan_folder(tmp_path, force=False)
    assert prepare_mpc_folder(tmp_path, 0, 3, force=True) == ["keep.txt"]
    (tmp_path / "summary.json").write_text("old run")
    for repeat in (0, 1):
        (prepare_repeat_folder(tmp_path, repeat) / "result.h5").write_text("old repeat")
    (tmp_path / "repeat-001" / "notes.txt").write_text("the user's, inside a repeat")
    (tmp_path / "repeat-photos").mkdir()  # looks like a repeat, but fittsctl never wrote it
    kept = prepare_plan_folder(tmp_path, force=True)
    assert kept == ["keep.txt", "repeat-001", "repeat-photos", "repeat-001/notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".fittsctl.json", "keep.txt", "repeat-001", "repeat-photos"]
    assert [p.name for p in (tmp_path / "repeat-001").iterdir()] == ["notes.txt"]
    prepare_plan_folder(tmp_path / "new" / "nested", force=False)
    assert (tmp_path / "new" / "nested").is_dir()


def test_force_refuses_to_overwrite_a_file_fittsctl_did_not_write(tmp_path: Path):
    (tmp_path / "result.h5").mkdir()  # a folder named like the result, of the user's
    with pytest.raises(ConfigError, match="result.h5 exists and was not written by fittsctl"):
        prepare_plan_folder(tmp_path, force=True)
    assert (tmp_path / "result.h5").is_dir()


def test_plan_run_folder_layout(plan_run, reach_task):
    folder = plan_run.out_dir
    assert sorted(p.name for p in folder.iterdir()) == [".fittsctl.json", "config.yaml", "result.h5"]
    assert is_complete(folder)
    nodes = reach_task.intervals + 1
    with h5py.File(folder / "result.h5", "r") as result:
        attrs = result.attrs
        for key in ("fittsctl_version", "casadi_version", "created", "config"):
            assert isinstance(attrs[key], str) and attrs[key]
        assert attrs["mode"] == "plan" and bool(attrs["success"]) and attrs["status"] == "Solve_Succeeded"
        assert attrs["duration"] == pytest.approx(plan_run.solution.duration)
        assert load_task(folder / "config.yaml") == reach_task
        shapes = {
            "time": (nodes,), "state": (nodes, 4), "activation": (nodes, 6), "covariance": (nodes, 4, 4),
            "hand/position": (nodes, 2), "hand/velocity": (nodes, 2), "hand/position_covariance": (nodes, 2, 2),
        }
        for name, shape in shapes.items():
            assert result[name].shape == shape, name
            assert "units" in result[name].attrs, name
        assert result["time"][-1] == pytest.approx(attrs["duration"])
        np.testing.assert_allclose(result["hand/position"][-1], reach_task.target, atol=1e-6)
        task = result["task"].attrs
        np.testing.assert_allclose(task["target"], reach_task.target)
        assert task["radius"] == reach_task.radius and task["nodes"] == reach_task.nodes
        assert task["start_state"].shape == (4,)
        solver = result["solver"].attrs
        assert solver["return_status"] == "Solve_Succeeded" and solver["iterations"] > 0
        for key in ("solve_time_s", "build_time_s", "objective"):
            assert np.isfinite(solver[key])
        # the hand covariance is H P H^T of the stored state covariance at the final node
        position_covariance = result["hand/position_covariance"][-1]
        assert np.all(np.diag(position_covariance) <= (reach_task.radius / 2) ** 2 * (1 + 1e-4))


def test_hand_covariance_is_the_analytic_jacobian_times_the_joint_covariance(plan_run, reach_task):
    """At every node, /hand/position_covariance = J P_qq J^T with J written out by hand for the 2-link arm."""
    l1, l2 = reach_task.model.skeleton.l1, reach_task.model.skeleton.l2
    with h5py.File(plan_run.out_dir / "result.h5", "r") as result:
        state, covariance = result["state"][:], result["covariance"][:]
        stored = result["hand/position_covariance"][:]
        position = result["hand/position"][:]
    for node in range(len(state)):
        shoulder, elbow = state[node, :2]
        s1, c1, s12, c12 = np.sin(shoulder), np.cos(shoulder), np.sin(shoulder + elbow), np.cos(shoulder + elbow)
        jacobian = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
        np.testing.assert_allclose(stored[node], jacobian @ covariance[node, :2, :2] @ jacobian.T, rtol=1e-10, atol=1e-16)
        np.testing.assert_allclose(position[node], [l1 * c1 + l2 * c12, l1 * s1 + l2 * s12], atol=1e-12)


def test_result_opens_with_named_dimensions_in_xarray(plan_run):
    xarray = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xarray.open_dataset(plan_run.out_dir / "result.h5", engine="h5netcdf") as data:
        assert data["state"].dims == ("time", "state_variable")
        assert data["covariance"].dims == ("time", "state_row", "state_column")
        assert list(data["muscle"].values)[0] == "brachialis"
        assert float(data["time"][-1]) == pytest.approx(plan_run.solution.duration)
    with xarray.open_dataset(plan_run.out_dir / "result.h5", engine="h5netcdf", group="hand") as hand:
        assert hand["position"].dims == ("time", "axis")
