"""The ``animate`` stage: a run's movement as an animated stick figure of the arm (GIF, or MP4 with ffmpeg).

The shoulder is at the origin; every segment of the model's planar chain (the upper arm and the forearm of
arm26, and the hand of arm3) is drawn between the model's segment points at the joint angles
(:class:`ArmPoser`; a ``kind: casadi`` model without segment points is refused). Frames are
``fps`` per second of playback, ``speed`` times as fast as the movement (1 is real time); each frame's
joint angles and hand covariance are interpolated linearly between the stored points. A plan shows its
95 % ellipses of the hand position; an MPC repeat shows the executed arm with the plan in use at that
time (the last converged plan from ``/plans`` that had started) ghosted; an MPC run folder overlays its
repeats. The figure is laid out and drawn once; every frame moves the same artists and redraws only them
over that background (blitting), and the writers take the canvas's pixels. Nothing is solved.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import time as clock
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse
from PIL import Image  # Pillow: a dependency of matplotlib

from fittsctl.config import SavedModelConfig
from fittsctl.errors import ConfigError, InputError, OutputError, RunFormatError
from fittsctl.models.arm import ArmModel
from fittsctl.runs.outputs import atomic_path, check_not_input
from fittsctl.report.plot_style import (
    LEGEND_HANDLERS,
    ROLE_COLOURS,
    FigureStyle,
    ellipse_geometry,
    shades,
)
from fittsctl.report.plotting import run_task_label
from fittsctl.runs.storage import REPEAT_PREFIX, SUMMARY_FILE, MpcSummary, RunData, Trajectory, find_results, read_run

SUFFIXES = (".gif", ".mp4")
DEFAULT_NAME = "animation.gif"
SPEED_RANGE = (0.01, 10.0)
"""Playback speed relative to the movement: 0.25 shows a 0.2 s reach in 0.8 s."""
FPS_RANGE = (1, 50)
"""Frames per second of playback; GIF viewers show delays under 20 ms (over 50 fps) as 100 ms."""
DEFAULT_FPS = 25
"""25 fps is a whole number of GIF delay units (10 ms) per frame."""
DEFAULT_SPEED = 0.25
"""Playback speed by default: a reach lasts a fraction of a second, too short to watch in real time."""
MAX_FRAMES = 1000
"""At most 40 s of playback at 25 fps; a GIF frame is held in memory as one byte per pixel (about 0.24 MB)."""
HOLD_S = 0.5
"""The last frame stays this long before the animation starts again."""
DPI = 120
"""The style's animation size (3.6 x 4.6 in) is 432 x 552 pixels at this resolution: even, as H.264 needs."""
ELLIPSE_POINTS = 8
"""A plan's 95 % ellipses left behind along its path (as in the trajectory figure)."""


@dataclass(frozen=True)
class Movement:
    """One movement to animate: a plan (its mean), or one executed MPC repeat with the plans it solved."""

    label: str
    mode: str
    time: np.ndarray
    """(K,), s."""
    joints: np.ndarray
    """(K, n_joints) joint angles (shoulder, elbow, ...: the first n_joints columns of the state), rad."""
    hand_position_covariance: np.ndarray | None
    """(K, 2, 2), m^2: a plan's propagated covariance; None for an executed movement."""
    plans: tuple[Trajectory, ...]
    """An MPC repeat's plans, each with its ``start_time`` and ``success`` attributes."""

    @classmethod
    def of(cls, run: RunData, label: str) -> Movement:
        trajectory = run.trajectory
        plans = tuple(run.plans) if run.mode == "mpc" else ()
        covariance = trajectory.hand_position_covariance if run.mode == "plan" else None
        joints = run.config.model.layout.n_joints
        return cls(label, run.mode, trajectory.time, trajectory.state[:, :joints], covariance, plans)

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])


@dataclass(frozen=True)
class ArmPose:
    """The stick figure at one time: the shoulder (the origin), every further joint and the hand, m."""

    points: np.ndarray
    """(n_joints + 1, 2): the shoulder, the end of every segment but the last (elbow, wrist, ...), the hand."""

    @property
    def joints(self) -> np.ndarray:
        """(n_joints - 1, 2): the joints after the shoulder (the elbow; and the wrist of arm3)."""
        return self.points[1:-1]

    @property
    def elbow(self) -> np.ndarray:
        """The end of the upper arm (the first segment)."""
        return self.points[1]

    @property
    def hand(self) -> np.ndarray:
        return self.points[-1]


class ArmPoser:
    """The arm's pose at joint angles, from its model's segment points (:meth:`ArmModel.segment_points`)."""

    def __init__(self, config, run: str):
        if isinstance(config, SavedModelConfig) and config.functions.segment_points is None:
            raise ConfigError(run, "its model has no segment points (model.functions.segment_points): the arm cannot be drawn")
        self._model = ArmModel.build(config)

    def __call__(self, joints_rad) -> ArmPose:
        """The pose at ``joints_rad`` (shoulder, elbow, ...): each segment ends where the next begins, the last at the hand."""
        state = np.zeros(self._model.layout.n_states)
        state[: self._model.layout.n_joints] = joints_rad
        return ArmPose(np.array(self._model.functions.joint_points(state, self._model.parameters)).T)


def _interpolated(time: np.ndarray, values: np.ndarray, at: float) -> np.ndarray:
    """``values`` (K, ...) linearly interpolated at time ``at``, held at the ends."""
    flat = values.reshape(len(time), -1)
    return np.array([np.interp(at, time, column) for column in flat.T]).reshape(values.shape[1:])


def joints_at(movement: Movement, at: float) -> np.ndarray:
    """The joint angles (rad) of ``movement`` at time ``at`` (s)."""
    return _interpolated(movement.time, movement.joints, at)


def plan_in_use(movement: Movement, at: float) -> Trajectory | None:
    """The plan an MPC repeat was executing at time ``at``: the last converged plan started by then (a replan
    that failed leaves the previous plan in use)."""
    started = [plan for plan in movement.plans
               if float(plan.attrs.get("start_time", 0.0)) <= at + 1e-12 and bool(plan.attrs.get("success", True))]
    return started[-1] if started else None


@dataclass(frozen=True)
class Frame:
    """What one frame shows of one movement."""

    time: float
    arm: ArmPose
    path: np.ndarray
    """(n, 2) the hand path up to ``time``, m."""
    ellipse: tuple[np.ndarray, np.ndarray] | None
    """(centre, covariance): the planned 95 % ellipse of the hand position at ``time``."""
    plan_path: np.ndarray | None
    """(K, 2) the hand path of the plan in use (MPC), m."""
    plan_end: tuple[np.ndarray, np.ndarray] | None
    """(centre, covariance) of the plan in use at its end (MPC)."""


def frame_of(movement: Movement, pose: ArmPoser, at: float) -> Frame:
    """Everything a frame at time ``at`` (s, clamped to the movement) shows of ``movement``, the arm posed by ``pose``."""
    at = min(max(at, float(movement.time[0])), float(movement.time[-1]))
    arm = pose(joints_at(movement, at))
    passed = movement.time < at
    path = np.array([*(pose(joints).hand for joints in movement.joints[passed]), arm.hand])
    ellipse = plan_path = plan_end = None
    if movement.hand_position_covariance is not None:
        ellipse = (arm.hand, _interpolated(movement.time, movement.hand_position_covariance, at))
    plan = plan_in_use(movement, at)
    if plan is not None:
        plan_path = plan.hand_position
        if plan.hand_position_covariance is not None:
            planned_hand = _interpolated(plan.time, plan.hand_position, at)
            ellipse = (planned_hand, _interpolated(plan.time, plan.hand_position_covariance, at))
            plan_end = (plan.hand_position[-1], plan.hand_position_covariance[-1])
    return Frame(at, arm, path, ellipse, plan_path, plan_end)


def frame_times(duration_s: float, speed: float, fps: int) -> np.ndarray:
    """Movement times (s from the start) of the frames: one every ``speed / fps`` s and the last at the end,
    the step before it between half a step and one and a half (so no two frames show nearly the same time)."""
    step = speed / fps
    steps = max(round(duration_s / step), 1)
    return np.append(np.arange(steps) * step, duration_s)


def gif_durations_ms(frames: int, fps: int, hold_s: float = HOLD_S) -> list[int]:
    """Per-frame GIF delays (ms, whole 10 ms units as GIF stores them) whose running sum stays within 5 ms
    of real playback at ``fps``; the last frame also holds ``hold_s``."""
    ends = [round(100 * (index + 1) / fps) * 10 for index in range(frames)]
    durations = [end - start for start, end in zip([0, *ends[:-1]], ends)]
    durations[-1] += round(hold_s * 100) * 10
    return durations


@dataclass(frozen=True)
class AnimationResult:
    path: Path
    frames: int
    movement_s: float
    playback_s: float
    write_s: float


def _canvas_image(figure: Figure) -> Image.Image:
    """The pixels the canvas holds now (the blitted frame) as a palette image, the conversion Pillow's GIF
    writer would make anyway, done per frame so that a frame takes one byte per pixel while it waits."""
    canvas = figure.canvas
    width, height = canvas.get_width_height()
    image = Image.frombuffer("RGBA", (width, height), bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1)
    return image.convert("RGB").convert("P", palette=Image.Palette.ADAPTIVE)


class _GifWriter(PillowWriter):
    """Pillow's GIF writer fed with the blitted canvas (no redraw of the figure per frame), with explicit
    per-frame delays (real time in 10 ms units, the last frame held) and the format named (the temporary file
    of an atomic write ends in ``.tmp``)."""

    def __init__(self, fps: int, durations_ms: list[int]):
        super().__init__(fps=fps)
        self.durations_ms = durations_ms

    def grab_frame(self, **savefig_kwargs) -> None:
        self._frames.append(_canvas_image(self.fig))

    def finish(self) -> None:
        if not self._frames:  # the frames failed: nothing to write, the error is on its way
            return
        self._frames[0].save(self.outfile, format="GIF", save_all=True, append_images=self._frames[1:],
                             duration=self.durations_ms, loop=0)


class _Mp4Writer(FFMpegWriter):
    """ffmpeg's writer (H.264 in MP4, the container named for the ``.tmp`` name) fed with the blitted canvas."""

    def __init__(self, fps: int):
        super().__init__(fps=fps, extra_args=["-f", "mp4"])

    def grab_frame(self, **savefig_kwargs) -> None:
        self._proc.stdin.write(bytes(self.fig.canvas.buffer_rgba()))


def check_options(out: Path, speed: float, fps: int) -> None:
    """Refuse an output name, speed or frame rate that cannot be written, before anything is read."""
    if out.suffix.lower() not in SUFFIXES:
        raise ConfigError("--out", f"{out}: the name must end in .gif or .mp4")
    if out.suffix.lower() == ".mp4" and shutil.which(str(matplotlib.rcParams["animation.ffmpeg_path"])) is None:
        raise ConfigError("--out", f"{out}: writing MP4 needs ffmpeg on PATH, which is not there; name a .gif file instead")
    if not (SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]):
        raise ConfigError("--speed", f"{speed:g} is out of range ({SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g})")
    if not (FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ConfigError("--fps", f"{fps} is out of range ({FPS_RANGE[0]} to {FPS_RANGE[1]})")


def read_movements(run_path: Path) -> tuple[list[Movement], RunData]:
    """The movements of ``run_path``: one plan, one MPC repeat, or every repeat of one MPC run folder; and the
    first run (for the arm and the task)."""
    if run_path.is_dir() and any(entry.is_dir() and entry.name.startswith(REPEAT_PREFIX) for entry in run_path.iterdir()):
        if not (run_path / SUMMARY_FILE).is_file():
            raise RunFormatError(f"{run_path}: an incomplete MPC run (repeat folders but no {SUMMARY_FILE})")
        MpcSummary.read(run_path)  # an MPC run folder is read as show reads it: a summary that is not one is refused
    results = find_results([run_path])
    if len(results) > 1:
        folders = {result.parent.parent for result in results}
        if len(folders) > 1 or not all(result.parent.name.startswith(REPEAT_PREFIX) for result in results):
            raise InputError(f"{run_path}: holds {len(results)} runs; animate draws one plan or one MPC run (its repeats overlaid)")
    runs = [read_run(result, with_plans=True) for result in results]
    movements = []
    for run in runs:
        label = f"repeat {int(run.attrs.get('repeat', 0))}" if run.mode == "mpc" else "plan"
        movements.append(Movement.of(run, label))
    return movements, runs[0]


def animate_run(run_path: Path, out: Path | None = None, speed: float = DEFAULT_SPEED, fps: int = DEFAULT_FPS) -> AnimationResult:
    """Write the animation of the run at ``run_path`` to ``out`` (default ``RUN/animation.gif``) atomically."""
    folder = run_path if run_path.is_dir() else run_path.parent
    out = out if out is not None else folder / DEFAULT_NAME
    check_options(out, speed, fps)
    check_not_input(out, [run_path], "--out")
    started = clock.perf_counter()
    movements, first = read_movements(run_path)
    pose = ArmPoser(first.config.model, str(run_path))
    duration = max(movement.duration for movement in movements)
    times = frame_times(duration, speed, fps)
    if len(times) > MAX_FRAMES:
        raise ConfigError("--speed", f"{speed:g} at {fps} fps makes {len(times)} frames of a {duration:.3g} s movement "
                          f"(at most {MAX_FRAMES}); raise --speed or lower --fps")
    gif = out.suffix.lower() == ".gif"
    durations = gif_durations_ms(len(times), fps)
    held = 0 if gif else round(HOLD_S * fps)
    with FigureStyle("paper").context():
        figure, update, moving = _scene(movements, first, pose, speed, fps)
        canvas = FigureCanvasAgg(figure)
        figure.set_dpi(DPI)
        update(float(times[-1]))
        canvas.draw()  # lay the figure out once, with every artist at its widest, then keep that layout
        figure.set_layout_engine("none")
        for artist in moving:
            artist.set_animated(True)
        canvas.draw()
        background = canvas.copy_from_bbox(figure.bbox)
        writer = _GifWriter(fps, durations) if gif else _Mp4Writer(fps)
        try:
            with atomic_path(out, streams=True) as temporary, writer.saving(figure, str(temporary), DPI):
                for at in times:
                    update(float(at))
                    canvas.restore_region(background)
                    for artist in moving:
                        figure.draw_artist(artist)
                    writer.grab_frame()
                for _ in range(held):
                    writer.grab_frame()
        except OSError as error:
            raise OutputError(f"cannot write {out}: {error.strerror or error}") from None
        except subprocess.CalledProcessError as error:
            reason = (error.stderr or "").strip().splitlines()[-1:] or [f"exit code {error.returncode}"]
            raise OutputError(f"cannot write {out}: ffmpeg failed ({reason[0]})") from None
    playback = sum(durations) / 1000 if gif else (len(times) + held) / fps
    return AnimationResult(out, len(times), duration, playback, clock.perf_counter() - started)


def _scene(movements: list[Movement], first: RunData, pose: ArmPoser, speed: float, fps: int):
    """The figure with every artist made once (the arm posed by ``pose``), the function that moves them to
    a time, and the moving artists."""
    figure = Figure(figsize=FigureStyle("paper").size("animation"), layout="constrained")
    axes = figure.add_subplot()
    target, radius = np.asarray(first.task["target"]), float(first.task["radius"])
    axes.add_patch(Circle(target, radius, facecolor=ROLE_COLOURS["target"], alpha=0.15, edgecolor=ROLE_COLOURS["target"],
                          label="target"))
    axes.plot(0.0, 0.0, "s", color=ROLE_COLOURS["start"], markersize=5, label="shoulder")
    mode = movements[0].mode
    arm_colours = shades(ROLE_COLOURS[mode], len(movements))
    plan_colours = shades(ROLE_COLOURS["plan"], len(movements))
    artists = []
    for index, (movement, colour, plan_colour) in enumerate(zip(movements, arm_colours, plan_colours)):
        first_of_kind = index == 0
        plan_line = ellipse = end_ellipse = None
        if movement.plans:
            (plan_line,) = axes.plot([], [], "--", color=plan_colour, alpha=0.6, lw=0.9, label="plan in use" if first_of_kind else None)
            end_ellipse = axes.add_patch(Ellipse((0, 0), 0, 0, fill=False, edgecolor=plan_colour, alpha=0.5, lw=0.8))
        if movement.plans or movement.hand_position_covariance is not None:
            ellipse = axes.add_patch(Ellipse((0, 0), 0, 0, fill=False, edgecolor=plan_colour, alpha=0.6 if movement.plans else 1.0, lw=1.0,
                                             label="planned 95 % ellipse" if first_of_kind else None))
        (path,) = axes.plot([], [], "-", color=colour, lw=1.0)
        (arm,) = axes.plot([], [], "-o", color=colour, lw=2.6, markersize=4, solid_capstyle="round",
                           label=f"arm, {movement.label}" if movement.mode == "mpc" else "arm (planned mean)")
        artists.append((movement, path, arm, ellipse, plan_line, end_ellipse))
    trail = _ellipse_trail(axes, movements[0], pose) if movements[0].hand_position_covariance is not None else []
    axes.set_xlim(*_limits(movements, pose, target, radius, 0))
    axes.set_ylim(*_limits(movements, pose, target, radius, 1))
    axes.set_aspect("equal", adjustable="box")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    what = "offline plan" if mode == "plan" else f"online MPC, {len(movements)} repeat{'s' if len(movements) > 1 else ''}"
    axes.set_title(f"{what}, {run_task_label(first)}")
    speed_text = "real time" if speed == 1 else f"{speed:g} × real time"
    decimals = max(3, math.ceil(-math.log10(speed / fps)))  # every frame's clock differs: no two frames are equal
    clock_text = axes.text(0.02, 0.98, "", transform=axes.transAxes, va="top", ha="left")
    axes.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=2, handler_map=LEGEND_HANDLERS)

    def update(at: float) -> None:
        for movement, path, arm, ellipse, plan_line, end_ellipse in artists:
            frame = frame_of(movement, pose, at)
            path.set_data(frame.path[:, 0], frame.path[:, 1])
            arm.set_data(frame.arm.points[:, 0], frame.arm.points[:, 1])
            _place(ellipse, frame.ellipse)
            _place(end_ellipse, frame.plan_end)
            if plan_line is not None:
                plan_line.set_data(*(frame.plan_path.T if frame.plan_path is not None else ([], [])))
        for passed_at, patch in trail:
            patch.set_visible(passed_at <= at)
        clock_text.set_text(f"t = {at:.{decimals}f} s ({speed_text})")

    moving = [artist for entry in artists for artist in entry[1:] if artist is not None]
    moving += [patch for _, patch in trail] + [clock_text]
    return figure, update, moving


def _ellipse_trail(axes, movement: Movement, pose: ArmPoser) -> list[tuple[float, Ellipse]]:
    """A plan's 95 % ellipses at :data:`ELLIPSE_POINTS` of its points, each shown once the hand has passed it."""
    points = np.unique(np.linspace(0, len(movement.time) - 1, ELLIPSE_POINTS).round().astype(int))
    trail = []
    for point in points:
        patch = axes.add_patch(Ellipse((0, 0), 0, 0, fill=False, edgecolor=ROLE_COLOURS["plan"], alpha=0.35, lw=0.6))
        _place(patch, (pose(movement.joints[point]).hand, movement.hand_position_covariance[point]))
        trail.append((float(movement.time[point]), patch))
    return trail


def _place(patch: Ellipse | None, where: tuple[np.ndarray, np.ndarray] | None) -> None:
    """Move ``patch`` to the 95 % ellipse of ``where`` = (centre, covariance), or hide it for None."""
    if patch is None:
        return
    if where is None:
        patch.set_visible(False)
        return
    centre, covariance = where
    width, height, angle = ellipse_geometry(covariance)
    patch.set_center(centre)
    patch.set_width(width)
    patch.set_height(height)
    patch.set_angle(angle)
    patch.set_visible(True)


def _limits(movements: list[Movement], pose: ArmPoser, target: np.ndarray, radius: float, axis: int) -> tuple[float, float]:
    """Axis limits (m) holding the shoulder, every pose of every movement, its plans and the target."""
    values = [0.0, target[axis] - radius, target[axis] + radius]
    for movement in movements:
        for joints in movement.joints:
            values.extend(pose(joints).points[:, axis])
        for plan in movement.plans:
            values.extend(plan.hand_position[:, axis])
    low, high = min(values), max(values)
    pad = 0.06 * (high - low) + 0.01
    return low - pad, high + pad
