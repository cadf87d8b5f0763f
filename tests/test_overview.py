"""``fittsctl show``: a run, an MPC run and a sweep, against independent reads of their files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fittsctl.analysis.noise_check import check_noise, store_noise_check
from fittsctl.cli import app
from fittsctl.runs.stages import run_mpc
from tests.conftest import PLANNING_STARTS, damage_sweep, parabola_peak

runner = CliRunner()


def _show_json(path: Path) -> dict:
    result = runner.invoke(app, ["show", str(path), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _table_rows(text: str) -> list[list[str]]:
    """The cells of every table row of ``fittsctl show``'s text output (plain ASCII tables, not a terminal)."""
    return [[cell.strip() for cell in line.strip().strip("|").split("|")] for line in text.splitlines() if line.startswith("|")]


def test_a_plan_run_shows_its_task_outcome_and_bound_usage(tmp_path: Path, quick_sweep):
    folder = tmp_path / "plan"
    shutil.copytree(quick_sweep.plan_folders[0], folder)
    document = _show_json(folder)
    with h5py.File(folder / "result.h5") as result:
        task, solver = result["task"].attrs, result["solver"].attrs
        speed = np.linalg.norm(result["hand/velocity"][:], axis=1)
        position_std = np.sqrt(np.diag(result["hand/position_covariance"][-1]))
        assert document["kind"] == "run" and document["mode"] == "plan" and document["repeat"] is None
        assert document["task"]["name"] == task["name"] == quick_sweep.plan_folders[0].name
        assert document["task"]["nodes"] == task["nodes"] == 40
        assert document["task"]["states"] == result["state"].shape[1] == 4
        assert document["task"]["target_m"] == list(task["target"]) and document["task"]["radius_m"] == task["radius"]
        assert document["task"]["formulation"] == solver["formulation"]
        assert document["task"]["start_hand_m"] == pytest.approx(result["hand/position"][0].tolist())
        assert document["success"] == bool(result.attrs["success"]) and document["status"] == result.attrs["status"]
        assert document["duration_s"] == result.attrs["duration"]
        assert document["iterations"] == solver["iterations"] and document["solve_time_s"] == solver["solve_time_s"]
        peak_speed, peak_time = parabola_peak(result["time"][:], speed)
        assert document["peak_speed_m_s"] == pytest.approx(peak_speed, rel=1e-12)
        assert document["peak_time_normalized"] == pytest.approx(peak_time / result["time"][-1])
        assert [document["position_bound_usage_x"], document["position_bound_usage_y"]] == pytest.approx(
            (position_std / (task["radius"] / 2)).tolist(), rel=1e-12
        )
    assert document["check_noise"] is None
    assert document["planning"] is None and document["starts"] == 1

    check = check_noise(folder, samples=200, seed=3)
    store_noise_check(folder, check)
    checked = _show_json(folder / "result.h5")["check_noise"]
    with h5py.File(folder / "result.h5") as result:
        stored = result["check_noise"].attrs
        assert checked["samples"] == stored["samples"] == 200 and checked["seed"] == 3
        assert checked["inside_target_fraction"] == stored["inside_target_fraction"]
        assert checked["empirical_endpoint_std"] == stored["empirical_endpoint_std"].tolist()
        assert checked["formulation"] == stored["formulation"] == "open-loop"
        assert checked["clipped_command_fraction"] is None and np.isnan(stored["clipped_command_fraction"])

    text = runner.invoke(app, ["show", str(folder)])
    assert text.exit_code == 0
    for shown in ("plan run", "Solve_Succeeded", "position bound usage", "check-noise", "inside target fraction",
                  "clipped command fraction"):
        assert shown in text.stdout, shown


def test_a_multi_start_plan_shows_its_starts_and_distinct_optima(planning_sweep):
    folder = min((planning_sweep.out / "trials").glob("plan-*"))
    planning = _show_json(folder)["planning"]
    with h5py.File(folder / "result.h5") as result:
        starts = result["starts"]
        optimum, objective, duration = starts["optimum"][:].tolist(), starts["objective"][:], starts["duration"][:]
        success, selected = starts["success"][:].astype(bool), int(starts.attrs["selected"])
    labels = sorted({label for label in optimum if label >= 0})
    assert planning["starts"] == PLANNING_STARTS and planning["converged"] == int(success.sum())
    assert planning["optima"] == len(labels) and planning["selected"] == selected
    assert planning["selected_optimum"] == (optimum[selected] if selected >= 0 else None)
    expected = []
    for label in labels:
        members = [start for start in range(PLANNING_STARTS) if optimum[start] == label]
        best = min(members, key=lambda start: objective[start])
        expected.append({"optimum": label, "starts": len(members), "duration_s": duration[best], "objective": objective[best]})
    assert planning["per_optimum"] == expected
    if len(labels) > 1:  # numbered in order of cost
        assert [entry["objective"] for entry in expected] == sorted(entry["objective"] for entry in expected)

    rows = _table_rows(runner.invoke(app, ["show", str(folder)]).stdout)
    assert ["starts S", str(PLANNING_STARTS)] in rows and ["converged", str(int(success.sum()))] in rows
    assert ["distinct optima", str(len(labels))] in rows
    assert ["selected start", f"{selected} (optimum {optimum[selected]})" if selected >= 0 else "none (no start converged)"] in rows
    for entry in expected:
        assert [str(entry["optimum"]), str(entry["starts"]), f"{entry['duration_s']:.4g}", f"{entry['objective']:.4g}"] in rows


def test_an_mpc_run_shows_its_summary(quick_sweep):
    folder = min((quick_sweep.out / "trials").glob("mpc-*"))
    document = _show_json(folder)
    summary = json.loads((folder / "summary.json").read_text())
    summary.pop("output")
    assert document.pop("kind") == "mpc" and document.pop("path") == str(folder)
    assert document == summary
    text = runner.invoke(app, ["show", str(folder)]).stdout
    assert "mpc run" in text and f"{summary['reached']} of {summary['repeats']} repeats" in text

    rows = _table_rows(text)
    assert ["estimator", "true-state"] in rows and not any(row[0].startswith("end NEES") for row in rows)
    assert ["true success fraction", f"{summary['true_success_fraction']:.4g}"] in rows

    repeat = _show_json(folder / "repeat-001")
    assert repeat["kind"] == "run" and repeat["mode"] == "mpc" and repeat["repeat"] == 1
    assert repeat["estimator"] == "true-state" and repeat["sensing"] is None and repeat["end_nees"] is None
    entry = summary["per_repeat"][1]
    assert repeat["iterations"] == entry["first_plan_iterations"] + sum(entry["replan_iterations"])
    assert repeat["duration_s"] == entry["duration"] and repeat["status"] == entry["status"]


def test_a_sweep_shows_its_trials_by_state_and_mode_the_failures_and_the_fit(tmp_path: Path, quick_sweep):
    copy = tmp_path / "sweep"
    shutil.copytree(quick_sweep.out, copy)
    fitted = runner.invoke(app, ["fit", str(copy), "--out", str(copy / "fit.json")])
    assert fitted.exit_code == 0, fitted.output
    stored_fit = json.loads((copy / "fit.json").read_text())

    plans, mpcs = damage_sweep(copy)

    document = _show_json(copy)
    assert document["kind"] == "sweep" and document["name"] == "fitts-quick" and document["trials"] == 8
    assert document["grid"] == {"radius": 2, "target": 2}
    assert document["states"] == {"complete": 5, "error": 1, "missing": 1, "corrupt": 1}
    plan_successes = []
    for folder in plans[2:]:
        with h5py.File(folder / "result.h5") as result:
            plan_successes.append(bool(result.attrs["success"]))
    mpc_successes = [json.loads((folder / "summary.json").read_text())["success"] for folder in (mpcs[0], mpcs[1], mpcs[3])]
    assert document["modes"] == {
        "plan": {"trials": 4, "complete": 2, "succeeded": sum(plan_successes), "failed": 2 - sum(plan_successes)},
        "mpc": {"trials": 4, "complete": 3, "succeeded": sum(mpc_successes), "failed": 3 - sum(mpc_successes)},
    }
    failures = {failure["trial_id"]: failure for failure in document["failures"]}
    error = {"trial_id": plans[1].name, "mode": "plan", "state": "error", "reason": "RuntimeError: boom"}
    assert failures[plans[1].name] == error
    assert failures[mpcs[2].name]["state"] == "corrupt" and "summary.json" in failures[mpcs[2].name]["reason"]
    assert plans[0].name not in failures  # missing is not a failure, only counted
    for mode, entry in stored_fit["fits"].items():
        assert document["fit"]["fits"][mode] == {key: entry[key] for key in ("a", "b", "r2", "n_trials")}
    assert document["fit"]["id_formula"] == stored_fit["id_formula"]

    text = runner.invoke(app, ["show", str(copy)])
    assert text.exit_code == 0
    plan_slope = f"{stored_fit['fits']['plan']['b']:.4g}"
    for shown in ("sweep fitts-quick", "missing", "corrupt", "RuntimeError: boom", "fit MD = a + b ID", plan_slope):
        assert shown in text.stdout, shown

    (copy / "fit.json").write_text("[1, 2]")
    assert "not a fittsctl fit report" in _show_json(copy)["fit"]["error"]


def test_a_path_that_is_not_fittsctl_exits_2_with_one_line(tmp_path: Path):
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "notes.txt").write_text("hello")
    (tmp_path / "data.h5").write_bytes(b"not an HDF5 file")
    (tmp_path / "mpc" / "repeat-000").mkdir(parents=True)
    for path, message in (
        (tmp_path / "missing", "no such file or folder"),
        (tmp_path / "mpc", "an incomplete MPC run (repeat folders but no summary.json)"),
        (tmp_path / "folder", "not a fittsctl run, MPC or sweep folder"),
        (tmp_path / "data.h5", "corrupt or incomplete result.h5"),
    ):
        result = runner.invoke(app, ["show", str(path)])
        assert result.exit_code == 2 and result.stdout == ""
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_show_names_a_feedback_plan_plan_feedback(formulation_sweep):
    runner = CliRunner()
    run = json.loads(runner.invoke(app, ["show", str(formulation_sweep.folder("feedback")), "--json"]).stdout)
    assert run["mode"] == "plan-feedback" and run["task"]["formulation"] == "feedback"
    sweep = json.loads(runner.invoke(app, ["show", str(formulation_sweep.out), "--json"]).stdout)
    assert {mode: counts["succeeded"] for mode, counts in sweep["modes"].items()} == {"plan": 1, "plan-feedback": 1}
    table = runner.invoke(app, ["show", str(formulation_sweep.out)]).stdout
    assert "plan-feedback" in table


@pytest.fixture(scope="module")
def ekf_run(tmp_path_factory, reach_task) -> Path:
    """Two repeats of the example reach by MPC with the extended Kalman filter."""
    folder = tmp_path_factory.mktemp("ekf") / "reach-ekf"
    run_mpc(reach_task.with_changes(**{"mpc.estimator": "ekf", "mpc.repeats": 2}), folder)
    return folder


def test_an_ekf_repeat_shows_its_sensing_true_end_point_and_end_nees(ekf_run):
    document = _show_json(ekf_run / "repeat-000")
    with h5py.File(ekf_run / "repeat-000" / "result.h5") as result:
        sensing = dict(result["sensing"].attrs)
        target = np.asarray(result["task"].attrs["target"])
        end_error = float(np.linalg.norm(result["hand/position"][-1] - target))
        inside = bool(np.all(np.abs(result["hand/position"][-1] - target) < result["task"].attrs["radius"]))
        error = result["state"][-1] - result["estimate/state"][-1]
        nees = float(error @ np.linalg.inv(result["estimate/covariance"][-1]) @ error)
    assert document["mode"] == "mpc-ekf" and document["estimator"] == "ekf"
    assert document["sensing"] == {key: pytest.approx(value) for key, value in sensing.items()}
    assert set(document["sensing"]) == {"position_std", "velocity_std", "delay_s"}
    assert document["true_end_inside"] == inside
    assert document["end_error_m"] == pytest.approx(end_error, rel=1e-9) and document["end_nees"] == pytest.approx(nees, rel=1e-9)

    rows = _table_rows(runner.invoke(app, ["show", str(ekf_run / "repeat-000")]).stdout)
    assert ["estimator", "ekf"] in rows and ["true end inside", "yes" if inside else "no"] in rows
    assert ["end error (mm)", f"{1000 * end_error:.4g}"] in rows and ["end NEES (4 dof)", f"{nees:.4g}"] in rows
    assert sensing["delay_s"] == 0  # the default: shown as 0
    assert ["sensing std p (m), v (m/s), delay (s)", f"[{sensing['position_std']:.4g}, {sensing['velocity_std']:.4g}, 0]"] in rows
    assert "mpc-ekf run (repeat 0)" in runner.invoke(app, ["show", str(ekf_run / "repeat-000")]).stdout


def test_an_ekf_mpc_run_shows_its_true_success_and_end_error(ekf_run):
    summary = json.loads((ekf_run / "summary.json").read_text())
    reached = [entry for entry in summary["per_repeat"] if entry["reached"]]
    truly = [entry for entry in reached if entry["true_end_inside"]]
    errors_mm = [1000 * entry["end_error"] for entry in reached]
    mean_mm, std_mm = float(np.mean(errors_mm)), float(np.std(errors_mm, ddof=1))
    document = _show_json(ekf_run)
    assert document["estimator"] == "ekf" and document["true_success_fraction"] == len(truly) / summary["repeats"]
    rows = _table_rows(runner.invoke(app, ["show", str(ekf_run)]).stdout)
    assert ["estimator", "ekf"] in rows
    assert ["true success fraction", f"{len(truly) / summary['repeats']:.4g}"] in rows
    assert ["end error (mm), reached", f"{mean_mm:.4g} ± {std_mm:.4g} (n = {len(reached)})"] in rows
    nees = [entry["end_nees"] for entry in summary["per_repeat"]]
    assert ["end NEES (dof: the model's states)", f"{np.mean(nees):.4g} ± {np.std(nees, ddof=1):.4g} (n = 2)"] in rows
