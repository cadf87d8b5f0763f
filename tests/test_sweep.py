"""Sweeps: enumeration, sharding, parallel workers, resume after SIGKILL, recorded failures, bad input."""

from __future__ import annotations

import csv
import math
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
import yaml
from typer.testing import CliRunner

from fittsctl.cli import app
from fittsctl.config import load_sweep_config
from fittsctl.errors import ConfigError
from fittsctl.runs import sweep as sweep_module
from fittsctl.runs.claims import STALE_CLAIM_S, TrialClaim
from fittsctl.runs.outputs import MANIFEST_FILE
from fittsctl.runs.storage import is_complete, write_error
from fittsctl.runs.sweep import run_sweep, trial_complete, trial_folder
from fittsctl.runs.trials import MAX_TRIAL_ID_CHARS, default_shard, default_workers, enumerate_trials, parse_shard, select_shard
from fittsctl.runs.workers import Terminated
from tests.conftest import CONFIGS, ended_pid, make_claim

QUICK = CONFIGS / "fitts-quick.yaml"


def _sweep_file(tmp_path: Path, **changes) -> Path:
    data = yaml.safe_load(QUICK.read_text())
    data["model"] = str(CONFIGS / "model.yaml")
    data.update(changes)
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _index(out: Path) -> list[dict]:
    with open(out / "index.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def test_paper_sweep_enumerates_128_tasks_per_mode_in_a_fixed_order():
    trials = enumerate_trials(load_sweep_config(CONFIGS / "fitts.yaml"), CONFIGS / "fitts.yaml")
    assert len(trials) == 256 and [t.index for t in trials] == list(range(256))
    assert [t.mode for t in trials] == ["plan"] * 128 + ["mpc"] * 128
    assert trials[0].trial_id == "plan-0000-target_0_0.35-radius_0.03"
    assert trials[1].trial_id == "plan-0001-target_0_0.35-radius_0.031"  # the last grid key varies fastest
    assert trials[8].values == {"target": [0.0, 0.36], "radius": 0.03}
    assert trials[128].trial_id == "mpc-0128-target_0_0.35-radius_0.03"
    assert len({t.trial_id for t in trials}) == 256
    assert all(t.task.name == t.trial_id and t.task.mpc.repeats == 3 for t in trials)
    assert trials[200].task.target == tuple(trials[200].values["target"])
    seeds = [t.task.mpc.seed for t in trials]
    assert len(set(seeds)) == 256
    assert seeds == [t.task.mpc.seed for t in enumerate_trials(load_sweep_config(CONFIGS / "fitts.yaml"), CONFIGS / "fitts.yaml")]


@pytest.mark.parametrize("count", [1, 2, 3, 7])
def test_shards_partition_the_trials(count):
    trials = enumerate_trials(load_sweep_config(CONFIGS / "fitts.yaml"), CONFIGS / "fitts.yaml")
    shards = [select_shard(trials, (index, count)) for index in range(count)]
    ids = [trial.trial_id for shard in shards for trial in shard]
    assert sorted(ids) == sorted(trial.trial_id for trial in trials) and len(ids) == len(set(ids))
    assert all(trial.index % count == index for index, shard in enumerate(shards) for trial in shard)


def test_shard_and_workers_defaults_from_slurm():
    assert default_shard({}) == (0, 1)
    assert default_shard({"SLURM_ARRAY_TASK_ID": "2", "SLURM_ARRAY_TASK_COUNT": "4"}) == (2, 4)
    assert default_shard({"SLURM_ARRAY_TASK_ID": "3", "SLURM_ARRAY_TASK_COUNT": "3", "SLURM_ARRAY_TASK_MIN": "1"}) == (2, 3)
    assert default_shard({"SLURM_ARRAY_TASK_ID": "6", "SLURM_ARRAY_TASK_COUNT": "4", "SLURM_ARRAY_TASK_MIN": "0",
                          "SLURM_ARRAY_TASK_STEP": "2"}) == (3, 4)  # --array=0-7:2
    with pytest.raises(ConfigError, match="not whole numbers: SLURM_ARRAY_TASK_ID='3a'"):
        default_shard({"SLURM_ARRAY_TASK_ID": "3a", "SLURM_ARRAY_TASK_COUNT": "4"})
    with pytest.raises(ConfigError, match="not one of 4 evenly spaced tasks"):
        default_shard({"SLURM_ARRAY_TASK_ID": "9", "SLURM_ARRAY_TASK_COUNT": "4"})
    assert default_workers({"SLURM_CPUS_PER_TASK": "6"}) == 6
    assert default_workers({}) == len(os.sched_getaffinity(0))


def test_list_with_slurm_shard_variables(tmp_path: Path):
    env = {**os.environ, "SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "2"}
    done = subprocess.run([sys.executable, "-m", "fittsctl", "sweep", str(QUICK), "--list"],
                          capture_output=True, text=True, env=env, cwd=tmp_path)
    assert done.returncode == 0
    assert done.stdout.split() == ["plan-0001-target_0_0.4-radius_0.04", "plan-0003-target_0_0.55-radius_0.04"]
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("text", ["2/2", "1", "a/b", "-1/3", "0/0"])
def test_malformed_shard(text):
    with pytest.raises(ConfigError, match="--shard"):
        parse_shard(text)


def test_the_index_has_the_task_geometry_as_numbers(quick_sweep):
    rows = _index(quick_sweep.out)
    header = list(rows[0])
    assert header[:10] == ["index", "trial_id", "mode", "target_x_m", "target_y_m", "radius_m", "distance_m",
                           "id_fitts_bits", "id_shannon_bits", "id_paper_code_bits"]
    assert "target" not in header and "radius" not in header  # the grid keys shown as numbers above
    for row in rows:
        target_y, radius = float(row["target_y_m"]), float(row["radius_m"])
        distance = target_y - 0.30  # straight ahead from the start hand (0, 0.30) of fitts-quick.yaml
        assert float(row["target_x_m"]) == 0.0 and f"target_0_{target_y:g}" in row["trial_id"]
        assert float(row["distance_m"]) == pytest.approx(distance, abs=1e-12)
        assert float(row["id_fitts_bits"]) == pytest.approx(math.log2(2 * distance / (2 * radius)))
        assert float(row["id_shannon_bits"]) == pytest.approx(math.log2(distance / (2 * radius) + 1))
        assert float(row["id_paper_code_bits"]) == pytest.approx(math.log2(distance / (2 * radius)))


def test_two_workers_run_the_quick_sweep_then_resume_skips_everything(quick_sweep):
    run, trials, out = quick_sweep.run, quick_sweep.trials, quick_sweep.out
    assert len(run.outcomes) == 8
    assert run.failed == 0 and quick_sweep.progress[-1] == (8, 0, 8)
    rows = _index(out)
    assert [row["state"] for row in rows] == ["complete"] * 8 and all(row["success"] == "True" for row in rows)
    assert [row["repeats_reached"] for row in rows] == [""] * 4 + ["2"] * 4
    assert [row["repeats_true_inside"] for row in rows] == [""] * 4 + ["2"] * 4  # the true-state MPC stops inside
    assert yaml.safe_load((out / "sweep.yaml").read_text())["name"] == "fitts-quick"
    for trial in trials:
        folder = trial_folder(out, trial)
        result_path = folder / "result.h5" if trial.mode == "plan" else folder / "repeat-001" / "result.h5"
        with h5py.File(result_path) as result:
            assert result.attrs["mode"] == trial.mode and tuple(result["task"].attrs["target"]) == tuple(trial.values["target"])
    again = run_sweep(quick_sweep.sweep, trials, out, workers=2)
    assert again.skipped == 8 and again.outcomes == []
    before = (trial_folder(out, trials[0]) / "result.h5").stat().st_mtime_ns
    forced = run_sweep(quick_sweep.sweep, trials, out, workers=1, shard=(0, 4), force=True)
    assert [outcome.trial_id for outcome in forced.ran] == [trials[0].trial_id, trials[4].trial_id]
    assert forced.skipped == 0 and forced.failed == 0 and not forced.elsewhere
    assert (trial_folder(out, trials[0]) / "result.h5").stat().st_mtime_ns > before  # solved and written again


@pytest.mark.slow
def test_resume_after_sigkill_loses_nothing(tmp_path: Path):
    path = _sweep_file(tmp_path, grid={"target": [[0.0, 0.36], [0.0, 0.4], [0.0, 0.45], [0.0, 0.5], [0.0, 0.55], [0.0, 0.6]],
                                       "radius": [0.03, 0.04]})
    out = tmp_path / "out"
    command = [sys.executable, "-m", "fittsctl", "sweep", str(path), "--out", str(out), "--workers", "1", "--json"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(out.glob("trials/*/result.h5")):
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    sweep = load_sweep_config(path)
    trials = enumerate_trials(sweep, path)
    done_before = [t for t in trials if trial_complete(trial_folder(out, t), t)]
    assert 1 <= len(done_before) < len(trials), "the kill should land mid-sweep"
    for result in out.glob("trials/*/result.h5"):
        assert is_complete(result.parent)  # every result.h5 that exists is whole
    inodes = {t.trial_id: (trial_folder(out, t) / "result.h5").stat().st_ino for t in done_before}
    resumed = run_sweep(sweep, trials, out, workers=1)
    assert resumed.skipped == len(done_before) and len(resumed.outcomes) == len(trials) - len(done_before)
    assert all(trial_complete(trial_folder(out, t), t) for t in trials)
    assert {t.trial_id: (trial_folder(out, t) / "result.h5").stat().st_ino for t in done_before} == inodes
    assert not list(out.glob("trials/*/.*.tmp"))


def test_mpc_trials_and_a_recorded_solver_failure(tmp_path: Path):
    base = {**yaml.safe_load(QUICK.read_text())["base"], "radius": 0.03}
    path = _sweep_file(
        tmp_path, modes=["plan", "mpc"], mpc={"repeats": 1, "seed": 3}, base=base,
        grid={"target": [[0.0, 0.45]], "solver.max_iter": [2, 3000]},
    )
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1", "--json"])
    assert result.exit_code == 3, result.output
    summary = json.loads(result.stdout)
    assert summary["trials"] == 4 and summary["failed"] >= 1 and summary["errors"] == []
    rows = {row["trial_id"]: row for row in _index(out)}
    assert rows["plan-0000-target_0_0.45-solver.max_iter_2"]["status"] == "Maximum_Iterations_Exceeded"
    assert rows["plan-0001-target_0_0.45-solver.max_iter_3000"]["success"] == "True"
    mpc_row = rows["mpc-0003-target_0_0.45-solver.max_iter_3000"]
    assert mpc_row["state"] == "complete" and mpc_row["repeats_reached"] == "1"
    assert (out / "trials" / mpc_row["trial_id"] / "repeat-000" / "result.h5").is_file()
    assert all(row["state"] == "complete" for row in rows.values())
    header = list(next(iter(rows.values())))
    # the geometry and the IDs lead, then the other grid keys (target is a geometry column), then the outcome
    assert header[7:12] == ["id_fitts_bits", "id_shannon_bits", "id_paper_code_bits", "solver.max_iter", "state"]
    assert [rows[name]["solver.max_iter"] for name in sorted(rows)] == ["2", "3000", "2", "3000"]


def test_an_exception_in_a_trial_is_recorded_and_retried(tmp_path: Path, monkeypatch):
    sweep = load_sweep_config(QUICK)
    trials = enumerate_trials(sweep, QUICK)
    real_run_plan = sweep_module.run_plan

    def flaky(task, folder, force=False, hint=True):
        if task.name == trials[1].trial_id:
            raise RuntimeError("simulated crash\nwith a second line")
        return real_run_plan(task, folder, force, hint)

    monkeypatch.setattr(sweep_module, "run_plan", flaky)
    run = run_sweep(sweep, trials, tmp_path, workers=1)
    assert run.failed == 1 and run.summary()["errors"] == [{"trial_id": trials[1].trial_id, "error": "RuntimeError: simulated crash"}]
    rows = _index(tmp_path)
    assert [row["state"] for row in rows] == ["complete", "error", "complete", "complete"]
    monkeypatch.setattr(sweep_module, "run_plan", real_run_plan)
    retry = run_sweep(sweep, trials, tmp_path, workers=1)
    assert len(retry.outcomes) == 1 and retry.failed == 0
    assert not (trial_folder(tmp_path, trials[1]) / "error.json").exists()


BAD_SWEEPS = {
    "unknown grid key": ({"grid": {"radus": [0.03]}}, "grid.radus: unknown key (did you mean radius?)"),
    "empty grid": ({"grid": {}}, "grid: needs at least one key"),
    "empty values": ({"grid": {"radius": []}}, "grid.radius: empty list of values"),
    "invalid value in a trial": (
        {"grid": {"target": [[0.0, 0.4]], "radius": [0.03, -0.01]}},
        "radius: trial plan-0001-target_0_0.4-radius_-0.01: -0.01: Input should be greater than 0",
    ),
    "unreachable target in a trial": (
        {"grid": {"target": [[0.0, 0.4], [0.0, 0.9]], "radius": [0.03]}},
        "target: trial plan-0001-target_0_0.9-radius_0.03: out of the arm's reach",
    ),
    "unknown mode": ({"modes": ["plan", "replay"]}, "modes.1: 'replay'"),
    "model in base": ({"base": {"model": "x.yaml"}}, "base.model: 'model' is set at the top level"),
    "bad base key": ({"base": {**yaml.safe_load(QUICK.read_text())["base"], "nodez": 3}}, "base.nodez: unknown key (did you mean base.nodes?)"),
}


@pytest.mark.parametrize("changes, expected", BAD_SWEEPS.values(), ids=BAD_SWEEPS.keys())
def test_bad_sweep_is_one_line_exit_2_and_writes_nothing(tmp_path: Path, changes, expected):
    path = _sweep_file(tmp_path, **changes)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(path), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.startswith("fittsctl: error:")]
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in result.output
    assert not out.exists()


def test_trial_error_names_the_grid_line(tmp_path: Path):
    path = _sweep_file(tmp_path, grid={"target": [[0.0, 0.4]], "radius": [0.03, 0.0]})
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if text.startswith("  radius:"))
    with pytest.raises(ConfigError, match=rf"sweep.yaml:{line}: radius: trial plan-0001-target_0_0.4-radius_0: 0.0"):
        enumerate_trials(load_sweep_config(path), path)


@pytest.mark.parametrize("arguments, expected", [
    (["--shard", "3/2"], "--shard: '3/2' is not I/N"),
    (["--workers", "0"], "--workers: 0 must be at least 1"),
    (["--set", "grid.radius=[]"], "grid.radius: empty list of values"),
    (["--set", "griid.radius=[0.03]"], "--set: griid.radius: unknown key (did you mean grid.radius?)"),
])
def test_bad_sweep_options(tmp_path: Path, arguments, expected):
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(tmp_path / "o"), *arguments])
    assert result.exit_code == 2 and expected in result.stderr
    assert not (tmp_path / "o").exists()


def test_unwritable_out_and_a_different_sweep_in_out(tmp_path: Path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(blocker / "sweep")])
    assert result.exit_code == 2 and "--out: cannot create" in result.stderr
    out = tmp_path / "out"
    assert CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(out), "--set", "grid.radius=[0.03]"]).exit_code == 0
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(out)])
    assert result.exit_code == 2 and "holds a different sweep" in result.stderr


@pytest.mark.slow
def test_force_onto_a_different_sweep_removes_its_stale_trials(tmp_path: Path):
    out = tmp_path / "out"
    assert CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(out), "--set", "grid.radius=[0.03]"]).exit_code == 0
    assert len(list((out / "trials").iterdir())) == 2
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(out), "--set", "grid.radius=[0.035]", "--force"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "trials").iterdir()) == [
        "plan-0000-target_0_0.4-radius_0.035", "plan-0001-target_0_0.55-radius_0.035"]


# --- reliability: safe ids and paths, bounded grids, what --force removes, processes, shared work ----


def test_trial_ids_from_any_grid_value_are_plain_capped_and_deterministic(tmp_path: Path):
    values = [{"mu_strategy": "../../x/../../y"}, {"mu_oracle": "c/../d"}, {"nlp_scaling_method": "/etc/passwd"},
              {"fixed_variable_treatment": "é" * 300}, {"hessian_approximation": "/"}]
    path = _sweep_file(tmp_path, grid={"target": [[0.0, 0.4]], "radius": [0.03], "solver.ipopt": values})
    first = [trial.trial_id for trial in enumerate_trials(load_sweep_config(path), path)]
    assert first == [trial.trial_id for trial in enumerate_trials(load_sweep_config(path), path)]
    assert len(set(first)) == len(first)
    out = tmp_path / "out"
    for trial_id in first:
        assert re.fullmatch(r"[A-Za-z0-9._+-]+", trial_id) and len(trial_id) <= MAX_TRIAL_ID_CHARS
        folder = out / "trials" / trial_id
        assert folder.resolve().parent == (out / "trials").resolve()
    assert first[3].startswith("plan-0003-target_0_0.4-radius_0.03-solver.ipopt_") and len(first[3]) == MAX_TRIAL_ID_CHARS


def test_a_grid_over_the_maximum_is_refused_before_enumerating(tmp_path: Path):
    path = _sweep_file(tmp_path, grid={"radius": [0.03 + k * 1e-6 for k in range(1000)],
                                       "velocity_accuracy": [0.2 + k * 1e-6 for k in range(1000)]})
    result = CliRunner().invoke(app, ["sweep", str(path), "--list"])
    assert result.exit_code == 2 and "1000000 trials" in result.stderr and "at most 100000" in result.stderr


def test_half_set_slurm_array_variables_are_refused():
    for environ in ({"SLURM_ARRAY_TASK_ID": "1"}, {"SLURM_ARRAY_TASK_COUNT": "4"}):
        with pytest.raises(ConfigError, match="is set but .* is not; pass --shard"):
            default_shard(environ)


def test_force_onto_a_different_sweep_keeps_what_fittsctl_did_not_write(tmp_path: Path):
    out = tmp_path / "out"
    first = _sweep_file(tmp_path, grid={"target": [[0.0, 0.4]], "radius": [0.03], "solver.max_iter": [1]})
    assert CliRunner().invoke(app, ["sweep", str(first), "--out", str(out)]).exit_code == 3  # recorded failure
    (out / "trials" / "my-notes").mkdir()
    (out / "trials" / "my-notes" / "a.txt").write_text("mine")
    (out / "trials" / "README").write_text("mine too")
    second = _sweep_file(tmp_path, grid={"target": [[0.0, 0.4]], "radius": [0.03], "solver.max_iter": [2]})
    result = CliRunner().invoke(app, ["sweep", str(second), "--out", str(out), "--force", "--json"])
    assert result.exit_code == 3 and "Traceback" not in result.output
    assert json.loads(result.stdout)["kept"] == ["trials/README", "trials/my-notes"]
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["README", "my-notes", "plan-0000-target_0_0.4-radius_0.03-solver.max_iter_2"]
    assert (out / "trials" / "my-notes" / "a.txt").read_text() == "mine"


def test_a_sweep_will_not_take_over_a_folder_of_other_files(tmp_path: Path):
    (tmp_path / "photo.jpg").write_text("mine")
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(tmp_path), "--force"])
    assert result.exit_code == 2 and "holds no fittsctl sweep" in result.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["photo.jpg"]


def test_a_shard_starting_while_another_writes_the_manifest_is_not_refused(tmp_path: Path):
    """Two shards on a new folder: the first's manifest, still a temporary file, is not "other files"."""
    out = tmp_path / "out"
    out.mkdir()
    writing = out / f".{sweep_module.MANIFEST_FILE}.otherhost.{os.getpid()}.a1b2c3.tmp"
    writing.write_text("{")
    sweep = load_sweep_config(QUICK)
    assert sweep_module.prepare_sweep_folder(out, sweep, enumerate_trials(sweep, QUICK), force=False) == []
    assert (out / "sweep.yaml").read_text() == sweep.to_yaml() and writing.exists()


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except OSError:
        return ""


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _slow_sweep(tmp_path: Path) -> Path:
    targets = [[0.0, 0.36], [0.0, 0.4], [0.0, 0.45], [0.0, 0.5], [0.0, 0.55], [0.0, 0.6], [0.1, 0.45], [0.1, 0.5]]
    return _sweep_file(tmp_path, modes=["mpc"], mpc={"repeats": 3}, grid={"target": targets, "radius": [0.03]})


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_workers_die_with_a_killed_sweep(tmp_path: Path):
    command = [sys.executable, "-m", "fittsctl", "sweep", str(_slow_sweep(tmp_path)), "--out", str(tmp_path / "o"), "--workers", "2"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    children: list[int] = []
    while time.monotonic() < deadline and sum("spawn_main" in _command_line(pid) for pid in children) < 2:
        time.sleep(0.1)
        children = _children(process.pid)
    assert sum("spawn_main" in _command_line(pid) for pid in children) == 2, "the sweep should have started two workers"
    process.kill()
    process.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_running(pid) for pid in children):
        time.sleep(0.1)
    assert not any(_running(pid) for pid in children)  # the workers and multiprocessing's resource tracker


@pytest.mark.slow
def test_ctrl_c_stops_the_sweep_at_once_with_an_up_to_date_index(tmp_path: Path):
    out = tmp_path / "o"
    command = [sys.executable, "-m", "fittsctl", "sweep", str(_slow_sweep(tmp_path)), "--out", str(out), "--workers", "2"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("trials/*/summary.json")):
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    interrupted = time.monotonic()
    _, stderr = process.communicate(timeout=30)
    stopped_after_s = time.monotonic() - interrupted
    assert process.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr, stderr
    assert stopped_after_s < 10  # was about 20 s: the workers were waited for; now they are stopped
    rows = _index(out)
    complete = {row["trial_id"] for row in rows if row["state"] == "complete"}
    assert complete == {folder.name for folder in (out / "trials").iterdir() if (folder / "summary.json").is_file()}
    assert 1 <= len(complete) < len(rows)


@pytest.mark.slow
def test_two_identical_sweeps_share_the_work(tmp_path: Path):
    path = _sweep_file(tmp_path, grid={"target": [[0.0, 0.36], [0.0, 0.4], [0.0, 0.45], [0.0, 0.5], [0.0, 0.55], [0.0, 0.6]],
                                       "radius": [0.03, 0.04]})
    command = [sys.executable, "-m", "fittsctl", "sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "1", "--json"]
    processes = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) for _ in range(2)]
    summaries = [json.loads(process.communicate(timeout=300)[0]) for process in processes]
    assert all(process.returncode == 0 for process in processes)
    assert sum(summary["ran"] for summary in summaries) == 12  # every trial solved once, by one of the two
    assert all(row["state"] == "complete" for row in _index(tmp_path / "o"))
    assert not list((tmp_path / "o" / "claims").iterdir())


@pytest.mark.parametrize("environ", [
    {"SLURM_ARRAY_TASK_ID": "²", "SLURM_ARRAY_TASK_COUNT": "3"},
    {"SLURM_ARRAY_TASK_ID": "١", "SLURM_ARRAY_TASK_COUNT": "٢"},
    {"SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "9" * 5000},
])
def test_slurm_variables_must_be_short_ascii_whole_numbers(environ):
    with pytest.raises(ConfigError, match="are not whole numbers"):
        default_shard(environ)


@pytest.mark.parametrize("text", ["١/٢", "1/" + "9" * 5000])
def test_a_shard_must_be_short_ascii_whole_numbers(text):
    with pytest.raises(ConfigError, match="is not I/N"):
        parse_shard(text)


def test_an_option_ipopt_refuses_stops_the_sweep_before_any_trial(tmp_path: Path):
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(QUICK), "--out", str(out), "--set", "base.solver.ipopt.no_such=1"])
    assert result.exit_code == 2 and "No such IPOPT option: no_such" in result.stderr
    assert not out.exists()


@pytest.mark.slow
def test_force_refuses_while_another_sweep_compiles_there_and_a_plain_resume_joins_it(tmp_path: Path):
    """A sweep holds its run claim from before its compile (no trial claimed yet) to its end: --force of any sweep
    is refused meanwhile, naming the process, and changes nothing; a run without --force joins as before."""
    out = tmp_path / "o"
    first = _sweep_file(tmp_path, grid={"target": [[0.0, 0.36], [0.0, 0.45], [0.0, 0.5]], "radius": [0.03, 0.04]})
    (tmp_path / "other").mkdir()
    other = _sweep_file(tmp_path / "other", grid={"target": [[0.0, 0.4]], "radius": [0.035]})
    env = {**os.environ, "FITTSCTL_CACHE_DIR": str(tmp_path / "cold-cache")}  # a cold cache: the sweep compiles first
    command = [sys.executable, "-m", "fittsctl", "sweep", str(first), "--out", str(out), "--workers", "2", "--json"]
    running = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (list(out.glob("claims/run.*")) and (out / "sweep.yaml").is_file()):
        time.sleep(0.01)
    claimed = sorted(path.name for path in (out / "claims").iterdir())
    before = _snapshot(out)
    refusals = [CliRunner().invoke(app, ["sweep", str(path), "--out", str(out), "--force"]) for path in (other, first)]
    after = _snapshot(out)
    assert claimed == [f"run.{re.sub(r'[^A-Za-z0-9-]', '-', socket.gethostname())}.{running.pid}"], "should be compiling, no trial claimed"
    for refused in refusals:
        assert refused.exit_code == 2 and "Traceback" not in refused.output, refused.output
        _assert_refused_as_running(refused.stderr, out, f"process {running.pid} on {socket.gethostname()}")
    assert after == before  # refused before anything was written or removed
    joined = CliRunner().invoke(app, ["sweep", str(first), "--out", str(out), "--workers", "1", "--shard", "1/2", "--json"])
    assert joined.exit_code == 0, joined.output
    stdout, _ = running.communicate(timeout=300)
    assert running.returncode == 0
    assert json.loads(stdout)["ran"] + json.loads(joined.stdout)["ran"] == 6  # the work shared, each trial solved once
    assert all(row["state"] == "complete" for row in _index(out)) and not list((out / "claims").iterdir())
    taken_over = CliRunner().invoke(app, ["sweep", str(other), "--out", str(out), "--force"])  # nobody at work now
    assert taken_over.exit_code == 0, taken_over.output
    assert [p.name for p in (out / "trials").iterdir()] == ["plan-0000-target_0_0.4-radius_0.035"]


def _assert_refused_as_running(stderr: str, out: Path, who: str) -> None:
    """``stderr`` is the one line that refuses --force while ``who`` (``process PID on HOST``) runs in ``out``."""
    since = r"\(since \d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC\)"
    expected = rf"fittsctl: error: --out: {re.escape(str(out))} is being run by {re.escape(who)} {since}; wait for it or stop it before --force"
    assert re.fullmatch(expected, stderr.strip()), stderr


def _snapshot(folder: Path) -> dict[str, tuple[int, bytes | None]]:
    """Every entry under ``folder``: its modification time and a file's bytes."""
    return {str(path.relative_to(folder)): (path.lstat().st_mtime_ns, path.read_bytes() if path.is_file() else None)
            for path in sorted(folder.rglob("*"))}


def _copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target, symlinks=True)
    return target


def _trial_copy(quick, index: int, out: Path, inside: str = "") -> Path:
    """A copy of a folder of the quick sweep's trial ``index`` (``inside`` it: a repeat folder)."""
    return _copy(quick.out / "trials" / quick.trials[index].trial_id / inside, out)


FOREIGN_FOLDERS = {
    "a plan run folder": lambda quick, out: _trial_copy(quick, 1, out),
    "an MPC run folder": lambda quick, out: _trial_copy(quick, 5, out),
    "a repeat folder of an MPC run": lambda quick, out: _trial_copy(quick, 6, out, "repeat-001"),
    "a trial folder of a sweep": lambda quick, out: _with_error(_trial_copy(quick, 2, out)),
    "a fittsctl folder of kind 'fit-report'": lambda quick, out: _with_kind(_trial_copy(quick, 3, out), "fit-report"),
}


def _with_error(folder: Path) -> Path:
    """The folder as a sweep trial that raised once: ``error.json`` added to its manifest, of kind ``trial``."""
    write_error(folder, folder.name, "RuntimeError: boom", "")
    return folder


def _with_kind(folder: Path, kind: str) -> Path:
    manifest = json.loads((folder / MANIFEST_FILE).read_text())
    (folder / MANIFEST_FILE).write_text(json.dumps({**manifest, "kind": kind}))
    return folder


@pytest.mark.parametrize("force", [False, True], ids=["plain", "force"])
@pytest.mark.parametrize("what", FOREIGN_FOLDERS)
def test_a_sweep_never_takes_over_a_folder_of_another_kind_of_run(quick_sweep, tmp_path: Path, what, force):
    folder = FOREIGN_FOLDERS[what](quick_sweep, tmp_path / "run")
    before = _snapshot(folder)
    result = CliRunner().invoke(app, ["sweep", str(quick_sweep.sweep_file), "--out", str(folder), *(["--force"] if force else [])])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert result.stderr.strip().splitlines() == [
        f"fittsctl: error: --out: {folder} is {what}, not a sweep folder; use another --out (--force takes over only a sweep)"]
    assert _snapshot(folder) == before


def _dead_claim(claims: Path, name: str) -> Path:
    """A claim of a process of this host that has ended (``{pid}`` in ``name`` is its pid)."""
    pid = ended_pid()
    return make_claim(claims, name.format(pid=pid), socket.gethostname(), pid)


@pytest.mark.parametrize("claim, blocks", [
    (lambda claims, pid: make_claim(claims, "run.elsewhere.4242", "elsewhere", 4242, age_s=60), "process 4242 on elsewhere"),
    (lambda claims, pid: make_claim(claims, "plan-0001-target_0_0.4-radius_0.04", socket.gethostname(), pid),
     "process {pid} on " + socket.gethostname()),  # a trial claim of a fittsctl without run claims
    (lambda claims, pid: make_claim(claims, "run.elsewhere.4242", "elsewhere", 4242, age_s=STALE_CLAIM_S + 60), None),
    (lambda claims, pid: _dead_claim(claims, "run.here.{pid}"), None),
    (lambda claims, pid: _dead_claim(claims, "plan-0002-target_0_0.55-radius_0.03"), None),
], ids=["another host's heartbeat", "a live process here", "another host, no heartbeat", "a dead run here", "a dead trial here"])
def test_force_is_refused_by_live_claims_only(quick_sweep, tmp_path: Path, claim, blocks):
    out = _copy(quick_sweep.out, tmp_path / "sweep")
    living = subprocess.Popen(["sleep", "60"])
    try:
        claim(out / "claims", living.pid)
        before = _snapshot(out)
        other = _sweep_file(tmp_path, grid={"target": [[0.0, 0.45]], "radius": [0.03]})
        result = CliRunner().invoke(app, ["sweep", str(other), "--out", str(out), "--force", "--json"])
    finally:
        living.kill()
        living.wait()
    if blocks:
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
        _assert_refused_as_running(result.stderr, out, blocks.format(pid=living.pid))
        assert _snapshot(out) == before
    else:
        assert result.exit_code == 0, result.output
        assert [p.name for p in (out / "trials").iterdir()] == ["plan-0000-target_0_0.45-radius_0.03"]
        assert not list(out.glob("claims/run.*"))  # the dead run's claim is gone, and this run's released


def test_a_plain_sweep_shares_a_folder_that_another_live_run_claims(quick_sweep, tmp_path: Path):
    """Without --force a live run claim changes nothing: shards and resumes share the folder."""
    out = _copy(quick_sweep.out, tmp_path / "sweep")
    (out / "trials" / quick_sweep.trials[0].trial_id / "result.h5").unlink()
    living = subprocess.Popen(["sleep", "60"])
    try:
        make_claim(out / "claims", f"run.elsewhere.{living.pid}", socket.gethostname(), living.pid)
        result = CliRunner().invoke(app, ["sweep", str(quick_sweep.sweep_file), "--out", str(out), "--workers", "1", "--json"])
    finally:
        living.kill()
        living.wait()
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["ran"] == 1 and all(row["state"] == "complete" for row in _index(out))


def test_an_interrupt_while_a_trial_is_being_claimed_leaves_nomake_claim(tmp_path: Path, monkeypatch):
    """SIGTERM (or Ctrl-C) may come while the claim is being taken, before the trial runs."""
    sweep = load_sweep_config(QUICK)
    trial = enumerate_trials(sweep, QUICK)[0]

    def interrupted(claim):
        raise Terminated

    monkeypatch.setattr(TrialClaim, "_start_heartbeat", interrupted)
    with pytest.raises(Terminated):
        sweep_module.run_trial(trial, tmp_path, None)
    assert not (tmp_path / "claims" / trial.trial_id).exists()


def _stop_after_first_trial(tmp_path: Path, workers: int, ignore_ctrl_c: bool = False):
    """A sweep of 12 plans run as SLURM would, its whole process group sent SIGTERM once a trial is complete."""
    path = _sweep_file(tmp_path, grid={"target": [[0.0, 0.36], [0.0, 0.4], [0.0, 0.45], [0.0, 0.5], [0.0, 0.55], [0.0, 0.6]],
                                       "radius": [0.03, 0.04]})
    out = tmp_path / "o"
    command = [sys.executable, "-m", "fittsctl", "sweep", str(path), "--out", str(out), "--workers", str(workers)]
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_ctrl_c else None  # as `cmd &` in a script
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               start_new_session=True, preexec_fn=ignore)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("trials/*/result.h5")):
        time.sleep(0.01)
    os.killpg(process.pid, signal.SIGTERM)
    terminated = time.monotonic()
    _, stderr = process.communicate(timeout=60)
    return command, out, process.returncode, stderr, time.monotonic() - terminated


@pytest.mark.slow
@pytest.mark.parametrize("workers, ignore_ctrl_c", [(2, False), (1, False), (1, True)],
                         ids=["2 workers", "serial", "serial, started with Ctrl-C ignored"])
def test_sigterm_stops_the_sweep_like_ctrl_c_and_the_same_command_resumes(tmp_path: Path, workers, ignore_ctrl_c):
    command, out, code, stderr, stopped_after_s = _stop_after_first_trial(tmp_path, workers, ignore_ctrl_c)
    assert code == 143, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("fittsctl: error:")]
    assert errors == ["fittsctl: error: terminated (SIGTERM): complete trials are kept; run the same command again to resume"]
    assert stderr.strip().splitlines()[-1] == errors[0]
    assert "Traceback" not in stderr and "leaked semaphore" not in stderr and "resource_tracker" not in stderr, stderr
    assert stopped_after_s < 10
    rows = _index(out)
    complete = {row["trial_id"] for row in rows if row["state"] == "complete"}
    assert complete == {folder.name for folder in (out / "trials").iterdir() if (folder / "result.h5").is_file()}
    assert 1 <= len(complete) < len(rows)
    assert all(row["success"] == "True" for row in rows if row["state"] == "complete")  # no solve cut short recorded
    assert not list((out / "claims").iterdir())  # the killed workers' trial claims and the run's own, released
    resumed = subprocess.run([*command, "--json"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads(resumed.stdout)
    assert summary["skipped_complete"] == len(complete) and summary["ran"] == len(rows) - len(complete)
    assert summary["elsewhere"] == 0  # no claim of the terminated run was in the way
    assert all(row["state"] == "complete" and row["success"] == "True" for row in _index(out))


def test_a_trial_whose_hand_starts_inside_its_target_is_a_recorded_error_and_the_others_run(tmp_path: Path):
    base = {"start": {"hand": [0.0, 0.30]}, "nodes": 8, "solver": {"compile": "never"}}
    path = _sweep_file(tmp_path, modes=["plan", "mpc"], base=base, mpc={"repeats": 1},
                       grid={"target": [[0.0, 0.33]], "radius": [0.02, 0.04]})
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 3, result.output
    rows = {row["trial_id"]: row for row in _index(out)}
    inside = [row for row in rows.values() if row["radius_m"] == "0.04"]
    assert len(inside) == 2 and all(row["state"] == "error" and "the hand starts inside the target" in row["status"] for row in inside)
    assert all(row["state"] == "complete" for row in rows.values() if row["radius_m"] == "0.02")
    assert CliRunner().invoke(app, ["show", str(out)]).exit_code == 0  # the stored sweep stays readable
    fitted = CliRunner().invoke(app, ["fit", str(out), "--json"])
    assert {mode: fit["n_trials"] for mode, fit in json.loads(fitted.stdout)["fits"].items()} == {"plan": 1, "mpc": 1}  # errors not fitted


def test_a_sweep_over_a_model_parameter_solves_one_nlp_and_equals_plans_with_the_value_in_the_model_file(tmp_path: Path):
    """The model's numbers are NLP parameters: a grid over ``model.skeleton.m2`` runs on one compiled library, and
    each trial is the plan of a model file holding that value, solved by a fresh process that compiles nothing."""
    values = [0.9, 1.0, 1.1]
    base = {"start": {"hand": [0.0, 0.30]}, "target": [0.0, 0.45], "radius": 0.03, "nodes": 10, "solver": {"compile": "always"}}
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "m2", "model": str(CONFIGS / "model.yaml"), "modes": ["plan"], "base": base,
                                    "grid": {"model.skeleton.m2": values}}))
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "fittsctl", "sweep", str(path), "--out", str(out), "--workers", "1"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    rows = _index(out)
    assert [float(row["model.skeleton.m2"]) for row in rows] == values
    libraries = set()
    for row, value in zip(rows, values):
        with h5py.File(out / row["path"] / "result.h5") as result:
            solver = result["solver"].attrs
            assert solver["evaluation"] == "compiled" and bool(result.attrs["success"])
            libraries.add(solver["compiled_library"])
            duration, objective = float(result.attrs["duration"]), float(solver["objective"])
        model = yaml.safe_load((CONFIGS / "model.yaml").read_text())
        model["skeleton"]["m2"] = value
        (tmp_path / f"model-{value}.yaml").write_text(yaml.safe_dump(model))
        task = {**base, "name": f"m2-{value}", "model": f"model-{value}.yaml"}
        (tmp_path / f"task-{value}.yaml").write_text(yaml.safe_dump(task))
        plan = subprocess.run([sys.executable, "-m", "fittsctl", "plan", str(tmp_path / f"task-{value}.yaml"),
                               "--out", str(tmp_path / f"plan-{value}"), "-q"], capture_output=True, text=True, timeout=600)
        assert plan.returncode == 0, plan.stderr
        with h5py.File(tmp_path / f"plan-{value}" / "result.h5") as result:
            assert bool(result["solver"].attrs["compiled_cached"]), "a changed model value compiled again"
            libraries.add(result["solver"].attrs["compiled_library"])
            assert float(result.attrs["duration"]) == pytest.approx(duration, rel=1e-9)
            assert float(result["solver"].attrs["objective"]) == pytest.approx(objective, rel=1e-9)
    assert len(libraries) == 1 and "" not in libraries
    assert len({float(row["duration_s"]) for row in rows}) == 3  # the value changed the plan
