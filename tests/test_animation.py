"""``fittsctl animate`` on real tiny runs: the GIF's frames and delays, the arm of a frame against the model,
the plan in use of an MPC repeat, the repeats overlaid, the options and the atomic write."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from fittsctl.report import animation
from fittsctl.report.animation import (
    Movement,
    ArmPoser,
    frame_of,
    frame_times,
    gif_durations_ms,
    plan_in_use,
)
from fittsctl.cli import app
from fittsctl.config import load_task
from fittsctl.models.arm import ArmModel
from fittsctl.runs.stages import run_mpc, run_plan
from fittsctl.runs.storage import read_run
from tests.conftest import CONFIGS

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A plan and an MPC run of 2 repeats of the example reach with 12 intervals (t_iter 0.06 s: replans)."""
    root = tmp_path_factory.mktemp("animate")
    task = load_task(CONFIGS / "reach.yaml", overrides=["nodes=12", "mpc.repeats=2", "mpc.replan_interval=0.06"])
    run_plan(task, root / "plan")
    run_mpc(task, root / "mpc")
    return root


def _gif_frames(path: Path) -> list[int]:
    """The delay (ms) of every frame of a GIF, as a viewer reads it."""
    with Image.open(path) as image:
        delays = []
        for index in range(image.n_frames):
            image.seek(index)
            delays.append(image.info["duration"])
        return delays


def _stored(result: Path, name: str) -> np.ndarray:
    with h5py.File(result) as file:
        return file[name][:]


@pytest.mark.parametrize("speed, fps", [(1.0, 25), (0.25, 20)])
def test_gif_has_a_frame_per_step_of_playback_in_real_time(tiny: Path, tmp_path: Path, speed: float, fps: int):
    out = tmp_path / "plan.gif"
    result = runner.invoke(app, ["animate", str(tiny / "plan"), "--out", str(out), "--speed", str(speed), "--fps", str(fps)])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == str(out)
    duration = float(_stored(tiny / "plan" / "result.h5", "time")[-1])
    frames = round(duration * fps / speed) + 1  # one every speed/fps s of the movement, the last at its end
    delays = _gif_frames(out)
    assert len(delays) == frames
    frame_ms = 1000 / fps
    assert all(delay == frame_ms for delay in delays[:-1]) and delays[-1] == frame_ms + 1000 * animation.HOLD_S
    assert [path.name for path in tmp_path.iterdir()] == ["plan.gif"]  # no temporary file left


def test_gif_delays_keep_real_time_at_any_frame_rate():
    delays = gif_durations_ms(30, 30, hold_s=0)
    assert all(delay % 10 == 0 for delay in delays) and set(delays) == {30, 40}
    elapsed = np.cumsum(delays)
    assert np.all(np.abs(elapsed - 1000 * np.arange(1, 31) / 30) <= 5)


def test_frame_times_cover_the_movement():
    times = frame_times(0.2, 0.25, 20)
    assert times[0] == 0 and times[-1] == 0.2 and len(times) == 17
    assert np.allclose(np.diff(times), 0.0125)
    for duration in (0.2 + 1e-9, 0.2 - 1e-9, 0.206, 0.194):  # the last step: half a frame to one and a half
        last = np.diff(frame_times(duration, 0.25, 20))[-1]
        assert 0.5 * 0.0125 <= last < 1.5 * 0.0125 and np.allclose(np.diff(frame_times(duration, 0.25, 20))[:-1], 0.0125)


def test_a_frames_arm_ends_at_the_models_hand_position(tiny: Path, arm: ArmModel):
    run = read_run(tiny / "plan")
    movement = Movement.of(run, "plan")
    skeleton = run.config.model.skeleton
    stored_hand = _stored(tiny / "plan" / "result.h5", "hand/position")
    stored_time = _stored(tiny / "plan" / "result.h5", "time")
    for point in (0, 5, len(stored_time) - 1):  # at a stored point: the hand written by the plan
        frame = frame_of(movement, ArmPoser(run.config.model, "run"), float(stored_time[point]))
        np.testing.assert_allclose(frame.arm.hand, stored_hand[point], atol=1e-12)
    for at in np.linspace(0, stored_time[-1], 13)[1:-1]:  # between points: the model's hand at the interpolated state
        frame = frame_of(movement, ArmPoser(run.config.model, "run"), float(at))
        state = np.array([np.interp(at, stored_time, column) for column in run.trajectory.state.T])
        np.testing.assert_allclose(frame.arm.hand, np.array(arm.hand_position(state)).ravel(), atol=1e-12)
        shoulder, elbow, hand = frame.arm.points
        assert np.allclose(shoulder, 0) and math.dist(shoulder, elbow) == pytest.approx(skeleton.l1)
        assert math.dist(elbow, hand) == pytest.approx(skeleton.l2)
        assert np.allclose(frame.path[-1], frame.arm.hand) and len(frame.path) == np.sum(stored_time < at) + 1
        centre, covariance = frame.ellipse
        assert np.allclose(centre, frame.arm.hand) and np.all(np.linalg.eigvalsh(covariance) > 0)


def test_an_mpc_frame_ghosts_the_plan_in_use(tiny: Path):
    result = tiny / "mpc" / "repeat-000" / "result.h5"
    run = read_run(result, with_plans=True)
    assert len(run.plans) >= 2, "the fixture should replan"
    movement = Movement.of(run, "repeat 0")
    skeleton = run.config.model.skeleton
    with h5py.File(result) as file:
        starts = [float(file["plans"][name].attrs["start_time"]) for name in sorted(file["plans"])]
        paths = [file["plans"][name]["hand/position"][:] for name in sorted(file["plans"])]
        executed = file["hand/position"][:]
    for number, start in enumerate(starts):
        at = min(start + 1e-4, float(movement.time[-1]))
        frame = frame_of(movement, ArmPoser(run.config.model, "run"), at)
        np.testing.assert_array_equal(frame.plan_path, paths[number])
        np.testing.assert_array_equal(plan_in_use(movement, at).hand_position, paths[number])
    end = frame_of(movement, ArmPoser(run.config.model, "run"), float(movement.time[-1]))
    np.testing.assert_allclose(end.arm.hand, executed[-1], atol=1e-12)
    assert movement.hand_position_covariance is None and end.plan_end is not None


def test_a_failed_replan_leaves_the_previous_plan_in_use(tiny: Path):
    run = read_run(tiny / "mpc" / "repeat-000", with_plans=True)
    second = run.plans[1]
    failed = type(second)(**{**second.__dict__, "attrs": {**second.attrs, "success": False}})
    movement = Movement("repeat 0", "mpc", run.trajectory.time, run.trajectory.state[:, :2], None, (run.plans[0], failed))
    assert plan_in_use(movement, float(run.trajectory.time[-1])) is run.plans[0]


def test_an_mpc_folder_overlays_its_repeats(tiny: Path, tmp_path: Path):
    out = tmp_path / "mpc.gif"
    assert runner.invoke(app, ["animate", str(tiny / "mpc"), "--out", str(out)]).exit_code == 0
    durations = [float(_stored(tiny / "mpc" / f"repeat-00{k}" / "result.h5", "time")[-1]) for k in (0, 1)]
    assert len(_gif_frames(out)) == round(max(durations) * animation.DEFAULT_FPS / animation.DEFAULT_SPEED) + 1
    movements, _ = animation.read_movements(tiny / "mpc")
    assert [movement.label for movement in movements] == ["repeat 0", "repeat 1"]


def test_default_out_is_the_run_folder(tiny: Path):
    result = runner.invoke(app, ["animate", str(tiny / "mpc" / "repeat-001")])
    assert result.exit_code == 0, result.output
    out = tiny / "mpc" / "repeat-001" / "animation.gif"
    assert result.stdout.strip() == str(out) and out.is_file()


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not on PATH")
def test_mp4_with_ffmpeg(tiny: Path, tmp_path: Path):
    out = tmp_path / "plan.mp4"
    result = runner.invoke(app, ["animate", str(tiny / "plan"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[4:8] == b"ftyp" and [path.name for path in tmp_path.iterdir()] == ["plan.mp4"]


def test_mp4_without_ffmpeg_is_refused(tiny: Path, tmp_path: Path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    result = runner.invoke(app, ["animate", str(tiny / "plan"), "--out", str(tmp_path / "plan.mp4")])
    assert result.exit_code == 2 and "needs ffmpeg on PATH" in result.stderr and "--out" in result.stderr
    assert not (tmp_path / "plan.mp4").exists()


@pytest.mark.parametrize(
    "arguments, expected",
    [
        (["--speed", "0"], "--speed: 0 is out of range (0.01 to 10)"),
        (["--speed", "20"], "--speed: 20 is out of range"),
        (["--fps", "0"], "--fps: 0 is out of range (1 to 50)"),
        (["--fps", "60"], "--fps: 60 is out of range"),
        (["--out", "movie.avi"], "the name must end in .gif or .mp4"),
        (["--speed", "0.01", "--fps", "50"], "frames of a"),
    ],
)
def test_bad_options_exit_2_in_one_line(tiny: Path, tmp_path: Path, arguments, expected):
    arguments = [argument if argument != "movie.avi" else str(tmp_path / argument) for argument in arguments]
    result = runner.invoke(app, ["animate", str(tiny / "plan"), "--out", str(tmp_path / "a.gif"), *arguments])
    assert result.exit_code == 2, result.output
    assert expected in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_several_runs_or_none_are_refused(tiny: Path, tmp_path: Path):
    result = runner.invoke(app, ["animate", str(tiny), "--out", str(tmp_path / "a.gif")])
    assert result.exit_code == 2 and "animate draws one plan or one MPC run" in result.stderr
    result = runner.invoke(app, ["animate", str(tmp_path / "missing"), "--out", str(tmp_path / "a.gif")])
    assert result.exit_code == 2 and "no such file or folder" in result.stderr


def test_a_failing_frame_leaves_no_file(tiny: Path, tmp_path: Path, monkeypatch):
    def broken(*arguments):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(animation._GifWriter, "grab_frame", broken)
    result = runner.invoke(app, ["animate", str(tiny / "plan"), "--out", str(tmp_path / "a.gif")])
    assert result.exit_code == 2 and "No space left on device" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_the_arm_pose_is_the_forward_kinematics(reach_task):
    pose = ArmPoser(reach_task.model, "run")((math.pi / 2, math.pi / 2))
    np.testing.assert_allclose(pose.elbow, [0.0, 0.3], atol=1e-15)
    np.testing.assert_allclose(pose.hand, [-0.33, 0.3], atol=1e-15)


@pytest.mark.parametrize("summary", [None, "{}", "not json", '{"per_repeat": 3}'])
def test_an_mpc_folder_whose_summary_is_missing_or_not_one_is_refused_as_show_refuses_it(tiny: Path, tmp_path: Path, summary):
    folder = tmp_path / "mpc"
    shutil.copytree(tiny / "mpc", folder)
    (folder / "summary.json").unlink()
    if summary is not None:
        (folder / "summary.json").write_text(summary)
    for command in (["animate", str(folder), "--out", str(tmp_path / "a.gif")], ["show", str(folder)]):
        result = runner.invoke(app, command)
        assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1, (command, result.output)
        assert "summary" in result.stderr and "Traceback" not in result.output
    assert not (tmp_path / "a.gif").exists()
    assert runner.invoke(app, ["animate", str(folder / "repeat-000"), "--out", str(tmp_path / "b.gif")]).exit_code == 0
