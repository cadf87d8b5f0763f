"""Run folders: atomic writes, the documented plan layout and the previous one, duplicate runs."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.analysis.dataset import load_run
from fittsctl.analysis.fitting import read_records
from fittsctl.analysis.noise_check import check_noise, store_noise_check
from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.errors import ConfigError, RunFormatError
from fittsctl.runs import storage
from fittsctl.runs.outputs import write_text_atomic
from fittsctl.runs.stages import run_mpc, run_plan
from fittsctl.runs.storage import (
    DuplicateRunsError,
    find_results,
    is_complete,
    prepare_mpc_folder,
    prepare_plan_folder,
    prepare_repeat_folder,
    read_result_attributes,
    read_run,
    write_result,
)
from tests.conftest import CONFIGS


@pytest.fixture(scope="module")
def plan_run(tmp_path_factory, reach_task):
    return run_plan(reach_task, tmp_path_factory.mktemp("plan") / "run")


@pytest.fixture(scope="module")
def mpc_folder(tmp_path_factory) -> Path:
    """A small MPC run (20 intervals) of two repeats."""
    folder = tmp_path_factory.mktemp("mpc") / "run"
    run_mpc(load_task(CONFIGS / "reach.yaml", None, ["nodes=20", "mpc.repeats=2"]), folder)
    return folder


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


# --- the previous layout -------------------------------------------------------------------------


def _use_other_scales(group: h5py.Group, replacements: dict[str, h5py.Dataset]) -> None:
    """Attach the datasets of ``group`` to ``replacements`` (own scale name -> another scale) instead of the
    group's own scales of those names, and delete those."""
    for dataset in [item for item in group.values() if isinstance(item, h5py.Dataset) and not item.is_scale]:
        for dimension in dataset.dims:
            own = dimension[0]
            name = own.name.rsplit("/", 1)[-1]
            if name in replacements and own.parent.name == group.name:
                dimension.detach_scale(own)
                dimension.attach_scale(replacements[name])
    for name in replacements:
        if name in group and group[name].parent.name == group.name and group[name].is_scale:
            del group[name]


def _to_previous_layout(path: Path) -> None:
    """Rewrite a result.h5 into the layout fittsctl wrote before the xarray-compatible one: ``/hand`` without a
    time of its own, each plan under ``/plans`` over ``time`` (its ``hand`` on it), ``/check_noise`` on the scales
    of ``/`` and ``/hand``."""
    with h5py.File(path, "r+") as result:
        _use_other_scales(result["hand"], {"time": result["time"]})
        for plan in result.get("plans", {}).values():
            plan.move("plan_time", "time")
            plan["time"].make_scale("time")
            _use_other_scales(plan["hand"], {"plan_time": plan["time"]})
        if "check_noise" in result:
            shared = {name: result[name] for name in ("time", "state_variable", "state_row", "state_column")}
            shared.update({name: result["hand"][name] for name in ("axis", "axis_row", "axis_column")})
            _use_other_scales(result["check_noise"], shared)


def _assert_same_run(read: storage.RunData, expected: storage.RunData) -> None:
    for got, want in zip([read.trajectory, *read.plans], [expected.trajectory, *expected.plans], strict=True):
        for name in ("time", "state", "activation", "hand_position", "hand_velocity", "covariance", "hand_position_covariance"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert (read.check_noise is None) == (expected.check_noise is None)
    if expected.check_noise is not None:
        assert sorted(read.check_noise) == sorted(expected.check_noise)
        for name, value in expected.check_noise.items():
            np.testing.assert_array_equal(read.check_noise[name], value, err_msg=name)


def test_files_of_the_previous_layout_read_as_before(tmp_path: Path, plan_run, mpc_folder: Path):
    checked = tmp_path / "checked"
    shutil.copytree(plan_run.out_dir, checked)
    store_noise_check(checked, check_noise(checked, samples=30, seed=1))
    shutil.copytree(mpc_folder, tmp_path / "mpc")
    for current in (checked / "result.h5", tmp_path / "mpc" / "repeat-000" / "result.h5"):
        expected = read_run(current, with_plans=True)
        previous = current.with_name("previous.h5")
        shutil.copy(current, previous)
        _to_previous_layout(previous)
        with h5py.File(previous) as result:
            assert "time" not in result["hand"] and "time" in result["hand"]["position"].dims[0]
            for plan in result.get("plans", {}).values():
                assert "plan_time" not in plan and plan["hand/position"].dims[0][0] == plan["time"]
            if "check_noise" in result:
                assert sorted(result["check_noise"]) == ["end_points", "hand_covariance", "hand_mean", "sample",
                                                         "state_covariance", "state_mean"]
        read = read_run(previous, with_plans=True)
        assert len(read.plans) == len(expected.plans) and (expected.mode == "plan" or len(read.plans) >= 1)
        _assert_same_run(read, expected)
    # the check's data, without the dimension scales the group now holds
    assert sorted(read_run(checked).check_noise) == [
        "clipped_command_fraction", "empirical_endpoint_std", "end_points", "formulation", "hand_covariance", "hand_mean", "inside_target_fraction",
        "max_state_std_relative_error", "predicted_endpoint_std", "radius", "relative_error", "samples", "seed",
        "state_covariance", "state_mean"]


def test_check_noise_on_a_file_of_the_previous_layout_writes_a_group_xarray_opens(tmp_path: Path, plan_run):
    xarray = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    old = tmp_path / "old"
    shutil.copytree(plan_run.out_dir, old)
    _to_previous_layout(old / "result.h5")
    check = check_noise(old, samples=40, seed=3)
    store_noise_check(old, check)
    np.testing.assert_array_equal(read_run(old).check_noise["end_points"], check.end_points)
    with xarray.open_dataset(old / "result.h5", engine="h5netcdf", group="check_noise") as group:
        assert group["end_points"].dims == ("sample", "axis") and group.sizes["sample"] == 40
        np.testing.assert_array_equal(group["time"].values, read_run(old).trajectory.time)


# --- duplicate runs -----------------------------------------------------------------------------


def _sweep_folder(root: Path, plan_folder: Path, mpc_folder: Path) -> Path:
    """A sweep folder as ``fittsctl sweep`` lays it out, holding copies of a plan and an MPC run as its trials."""
    (root / "trials").mkdir(parents=True)
    (root / "sweep.yaml").write_text("name: copies\ngrid: {radius: [0.03]}\n")
    shutil.copytree(plan_folder, root / "trials" / "plan-0000-radius_0.03")
    shutil.copytree(mpc_folder, root / "trials" / "mpc-0001-radius_0.03")
    return root


def test_copies_of_a_run_folder_are_refused_and_allowed_on_request(tmp_path: Path, plan_run):
    copies = [tmp_path / name for name in ("a", "b", "c", "d")]
    for copy in copies:
        shutil.copytree(plan_run.out_dir, copy)
    results = [copy / "result.h5" for copy in copies]
    with pytest.raises(DuplicateRunsError) as refused:
        find_results([tmp_path])
    assert isinstance(refused.value, RunFormatError)
    message = str(refused.value)
    assert "\n" not in message and message.startswith("1 run(s) found more than once (4 files)")
    assert f"{results[0]} = {results[1]}" in message and f"{results[0]} = {results[3]}" in message
    assert "pass --allow-duplicates to merge them anyway" in message
    assert refused.value.duplicates == [results]
    assert find_results([tmp_path], allow_duplicates=True) == results
    with pytest.raises(DuplicateRunsError):
        read_records([tmp_path])
    assert len(read_records([tmp_path], allow_duplicates=True)) == 4
    outcome = CliRunner().invoke(app, ["fit", str(tmp_path)])
    assert outcome.exit_code == 2 and "found more than once" in outcome.stderr and "Traceback" not in outcome.output
    # one file found by two paths is one run, listed once
    assert find_results([copies[0], copies[0] / "result.h5"]) == [results[0]]


def test_the_repeats_of_one_mpc_run_are_not_duplicates_but_its_copy_is(tmp_path: Path, mpc_folder: Path):
    assert len(find_results([mpc_folder])) == 2
    shutil.copytree(mpc_folder, tmp_path / "copy")
    with pytest.raises(DuplicateRunsError) as refused:
        find_results([mpc_folder, tmp_path / "copy"])
    assert refused.value.duplicates == [
        [mpc_folder / name / "result.h5", tmp_path / "copy" / name / "result.h5"] for name in ("repeat-000", "repeat-001")
    ]
    assert str(refused.value).startswith("2 run(s) found more than once (4 files)")


def test_a_plan_and_an_mpc_repeat_of_the_same_config_are_different_runs(tmp_path: Path, mpc_folder: Path):
    plan = tmp_path / "plan"
    shutil.copytree(mpc_folder / "repeat-000", plan)
    with h5py.File(plan / "result.h5", "r+") as result:
        result.attrs["mode"] = "plan"
    assert len(find_results([plan, mpc_folder])) == 3


def test_copies_of_a_sweep_are_duplicates_by_config_and_by_trial(tmp_path: Path, plan_run, mpc_folder: Path):
    first = _sweep_folder(tmp_path / "first", plan_run.out_dir, mpc_folder)
    copy = tmp_path / "copy"
    shutil.copytree(first, copy)
    inside = ["trials/mpc-0001-radius_0.03/repeat-000/result.h5", "trials/mpc-0001-radius_0.03/repeat-001/result.h5",
              "trials/plan-0000-radius_0.03/result.h5"]
    with pytest.raises(DuplicateRunsError) as refused:
        find_results([tmp_path])
    assert refused.value.duplicates == [[copy / name, first / name] for name in inside]
    # a trial rerun with another config text, in a copy of the same sweep, is still the same trial
    for name in inside:
        with h5py.File(copy / name, "r+") as result:
            result.attrs["config"] = result.attrs["config"] + "# rerun\n"
    with pytest.raises(DuplicateRunsError) as refused:
        find_results([first, copy])
    assert len(refused.value.duplicates) == 3
    # ... but not in a sweep folder whose sweep.yaml differs
    (copy / "sweep.yaml").write_text("name: copies\ngrid: {radius: [0.03, 0.04]}\n")
    assert len(find_results([first, copy])) == 6


def test_finding_duplicates_reads_only_attributes(tmp_path: Path, plan_run, monkeypatch):
    """The duplicate check opens each file for its root attributes; no dataset is read."""
    for name in ("a", "b"):
        shutil.copytree(plan_run.out_dir, tmp_path / name)
    read = []
    original = h5py.Dataset.__getitem__
    monkeypatch.setattr(h5py.Dataset, "__getitem__", lambda self, key: read.append(self.name) or original(self, key))
    with pytest.raises(DuplicateRunsError):
        find_results([tmp_path])
    assert read == []


# --- hostile files: data elsewhere, sizes that lie, links that loop -----------------------------


def _raw_file(folder: Path, shape: tuple) -> Path:
    """A raw file of float64 zeros of ``shape``, for external storage."""
    raw = folder / "raw.bin"
    raw.write_bytes(np.zeros(shape).tobytes())
    return raw


def _other_result(folder: Path, source: Path) -> Path:
    """Another HDF5 file holding a copy of ``source``'s datasets, for virtual datasets and external links."""
    other = folder / "other.h5"
    shutil.copy(source, other)
    return other


def _external_storage(result: h5py.File, folder: Path) -> None:
    shape = result["state"].shape
    raw = _raw_file(folder, shape)
    del result["state"]
    result.create_dataset("state", shape=shape, dtype=float, external=[(str(raw), 0, h5py.h5f.UNLIMITED)])


def _virtual(result: h5py.File, folder: Path) -> None:
    shape = result["state"].shape
    other = _other_result(folder, Path(result.filename))
    layout = h5py.VirtualLayout(shape=shape, dtype=float)
    layout[:] = h5py.VirtualSource(str(other), "state", shape=shape)
    del result["state"]
    result.create_virtual_dataset("state", layout)


def _external_link(result: h5py.File, folder: Path) -> None:
    other = _other_result(folder, Path(result.filename))
    del result["hand"]
    result["hand"] = h5py.ExternalLink(str(other), "/hand")


def _soft_link_loop(result: h5py.File, folder: Path) -> None:
    del result["covariance"]
    result["covariance"] = h5py.SoftLink("/loop")
    result["loop"] = h5py.SoftLink("/covariance")


def _soft_link_inside(result: h5py.File, folder: Path) -> None:
    """A soft link to a valid dataset of the same file: fittsctl writes none, so the reader takes none."""
    result.move("activation", "activation_data")
    result["activation"] = h5py.SoftLink("/activation_data")


def _huge(result: h5py.File, folder: Path) -> None:
    """/state declared (1e11, 4), chunked and empty, so that the file stays small."""
    del result["state"]
    result.create_dataset("state", shape=(10**11, 4), maxshape=(None, 4), chunks=(1024, 4), dtype=float)


def _huge_time(result: h5py.File, folder: Path) -> None:
    """Every trajectory dataset declared over 1e11 points, consistently, none written."""
    for name, shape in (("time", ()), ("state", (4,)), ("activation", (6,)), ("covariance", (4, 4)),
                        ("hand/position", (2,)), ("hand/velocity", (2,))):
        del result[name]
        result.create_dataset(name, shape=(10**11, *shape), chunks=(1024, *shape), dtype=float)


def _declared_not_stored(result: h5py.File, folder: Path) -> None:
    """/covariance of the right shape, never written: it would read as fill values."""
    shape = result["covariance"].shape
    del result["covariance"]
    result.create_dataset("covariance", shape=shape, dtype=float)


def _strings_for_numbers(result: h5py.File, folder: Path) -> None:
    shape = result["hand/velocity"].shape
    del result["hand/velocity"]
    result.create_dataset("hand/velocity", data=np.full(shape, "1.0", dtype=object), dtype=h5py.string_dtype())


def _numbers_for_names(result: h5py.File, folder: Path) -> None:
    del result["muscle"]
    result["muscle"] = np.arange(6.0)


def _group_for_dataset(result: h5py.File, folder: Path) -> None:
    del result["activation"]
    result.create_group("activation")


def _dataset_for_group(result: h5py.File, folder: Path) -> None:
    del result["hand"]
    result["hand"] = np.zeros(3)


def _config_not_text(result: h5py.File, folder: Path) -> None:
    result.attrs["config"] = np.arange(3)


HOSTILE = {
    "external storage": (_external_storage, "/state keeps its data in the external file"),
    "virtual dataset": (_virtual, "/state is a virtual dataset"),
    "external link": (_external_link, "/hand is an external link to '/hand' in"),
    "soft link loop": (_soft_link_loop, "/covariance is a soft link to '/loop'"),
    "soft link inside the file": (_soft_link_inside, "/activation is a soft link to '/activation_data'"),
    "huge declared shape": (_huge, "/state has shape (100000000000, 4) of float64, expected (41, 4) floating-point numbers"),
    "huge declared time": (_huge_time, "/time has shape (100000000000,) of float64, expected (<= 1000000,)"),
    "declared but not stored": (_declared_not_stored, "/covariance declares shape (41, 4, 4) of float64 (5248 bytes) but stores 0 bytes"),
    "strings for numbers": (_strings_for_numbers, "/hand/velocity has shape (41, 2) of strings, expected (41, 2) floating-point numbers"),
    "numbers for names": (_numbers_for_names, "/muscle has shape (6,) of float64, expected (6,) strings"),
    "group for a dataset": (_group_for_dataset, "/activation is a group, expected a dataset"),
    "dataset for a group": (_dataset_for_group, "/hand is a dataset, expected a group"),
    "config not text": (_config_not_text, "attribute config is ndarray, expected the resolved config as text"),
}
"""Hostile edits of a plan's result.h5 (each given the open file and a folder for other files) and what the
reader's refusal must say."""


def _hostile_copy(plan_run, folder: Path, change: Callable[[h5py.File, Path], None]) -> Path:
    """A copy of the plan run folder in ``folder``, its result.h5 edited by ``change``; returns the copy's folder."""
    copy = folder / "run"
    shutil.copytree(plan_run.out_dir, copy)
    with h5py.File(copy / "result.h5", "r+") as result:
        change(result, folder)
    return copy


@pytest.mark.parametrize("kind", list(HOSTILE))
def test_a_hostile_result_is_refused_naming_the_file_and_dataset(tmp_path: Path, plan_run, kind: str):
    """Data in another file, a size that is only declared, a loop, the wrong kind of object: refused before any data
    are read, as one line naming the file and the dataset (not a traceback, MemoryError or RuntimeError)."""
    change, expected = HOSTILE[kind]
    result = _hostile_copy(plan_run, tmp_path, change) / "result.h5"
    for read in (lambda: read_run(result), lambda: read_run(result, with_plans=True, with_starts=True), lambda: load_run(result)):
        with pytest.raises(RunFormatError) as refused:
            read()
        message = str(refused.value)
        assert message.startswith(f"{result}: not a valid fittsctl result (") and expected in message, message
        assert "\n" not in message


@pytest.mark.parametrize("kind", ["external storage", "virtual dataset", "external link", "soft link loop", "huge declared shape"])
@pytest.mark.parametrize("command", [["show"], ["show", "--json"], ["fit"], ["plot", "--kind", "trajectory"], ["animate"],
                                     ["check-noise", "--samples", "10"]])
def test_the_cli_refuses_a_hostile_result_with_one_line_and_exit_2(tmp_path: Path, plan_run, kind: str, command: list[str]):
    change, expected = HOSTILE[kind]
    folder = _hostile_copy(plan_run, tmp_path, change)
    out = {"plot": tmp_path / "figures", "animate": tmp_path / "reach.gif"}.get(command[0])
    outcome = CliRunner().invoke(app, [*command, str(folder), *(["--out", str(out)] if out else [])])
    assert outcome.exit_code == 2, outcome.output
    assert "Traceback" not in outcome.output and len(outcome.stderr.strip().splitlines()) == 1, outcome.stderr
    assert f"{folder / 'result.h5'}: not a valid fittsctl result" in outcome.stderr and expected in outcome.stderr
    assert out is None or not out.exists()


def test_fit_does_not_count_a_trial_whose_data_are_elsewhere(tmp_path: Path, plan_run):
    """A trial beside a valid one whose /state is external storage stops the fit: it is not counted as usable."""
    good = tmp_path / "good"
    shutil.copytree(plan_run.out_dir, good)
    with h5py.File(good / "result.h5", "r+") as result:
        result.attrs["config"] = result.attrs["config"] + "# another trial\n"  # not a duplicate of the hostile copy
    (tmp_path / "hostile").mkdir()
    hostile = _hostile_copy(plan_run, tmp_path / "hostile", _external_storage)
    with pytest.raises(RunFormatError, match="/state keeps its data in the external file"):
        read_records([tmp_path])
    outcome = CliRunner().invoke(app, ["fit", str(tmp_path), "--json"])
    assert outcome.exit_code == 2 and outcome.stdout == "" and str(hostile / "result.h5") in outcome.stderr


def test_repeated_hard_links_to_one_plan_are_refused(tmp_path: Path, mpc_folder: Path):
    """Links to one group many times over would make a small file read as many plans as it has links."""
    result = tmp_path / "result.h5"
    shutil.copy(mpc_folder / "repeat-000" / "result.h5", result)
    with h5py.File(result, "r+") as edited:
        for index in range(100, 110):
            edited[f"plans/{index}"] = edited["plans/000"]
    assert read_run(result).plans == []  # the plans are read only when asked for
    with pytest.raises(RunFormatError, match=r"\(/plans/100/plan_time is a second link to a dataset already read"):
        read_run(result, with_plans=True)


def test_solver_attributes_through_an_external_link_are_refused(tmp_path: Path, plan_run):
    """The sweep's index reads /solver's attributes alone: that group is reached through hard links only too."""
    folder = _hostile_copy(plan_run, tmp_path, lambda result, _: result.move("solver", "kept"))
    with h5py.File(folder / "result.h5", "r+") as result:
        result["solver"] = h5py.ExternalLink(str(folder / "result.h5"), "/kept")
    with pytest.raises(RunFormatError, match=r"not a valid fittsctl result \(/solver is an external link"):
        read_result_attributes(folder)
    assert not is_complete(tmp_path / "missing") and is_complete(folder)  # the root attributes alone are fine


def test_fittsctl_writes_hard_links_only(plan_run, mpc_folder: Path):
    """The reader refuses every other kind of link; so no result fittsctl writes may hold one, nor any dataset whose
    data are not all in the file."""
    for path in (plan_run.out_dir / "result.h5", mpc_folder / "repeat-000" / "result.h5"):
        with h5py.File(path) as result:
            found = []

            def check(name: str) -> None:
                parent, _, link = name.rpartition("/")
                found.append((name, type((result[parent] if parent else result).get(link, getlink=True)).__name__))
                item = result[name]
                if isinstance(item, h5py.Dataset):
                    assert not item.is_virtual and not item.external, name
                    assert item.id.get_storage_size() >= item.size * item.dtype.itemsize or item.dtype.kind == "O", name

            result.visit_links(check)
            assert found and {kind for _, kind in found} == {"HardLink"}, found
