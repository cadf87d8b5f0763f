"""The ``sweep`` stage: the trials of a grid (:mod:`fittsctl.runs.trials`), run as ordinary run folders.

Each trial is one run folder under ``DIR/trials/``; a complete one is skipped, so an interrupted
sweep resumes where it stopped. ``--shard I/N`` runs the trials with ``index % N == I``; shards share
``DIR`` without sharing a result file (each rewrites ``sweep.yaml`` and ``index.csv`` atomically), and
a trial is claimed before it runs (:mod:`fittsctl.runs.claims`), so two runs over one folder share the
work. Each sweep process also holds a claim of its own on the folder while it runs there, so that
``--force`` (which takes over a folder of a different sweep) refuses while another live process works in
it; a folder that is not a sweep's (a plan run folder, say) is refused with or without ``--force``.
Trials run in worker processes (:mod:`fittsctl.runs.workers`), each of which builds its NLP once.
``DIR/index.csv`` is rebuilt from the run folders after every run, also after Ctrl-C or SIGTERM, which stop
the workers and release the claims of the trials they left unfinished. A trial that cannot write (a full
disk) stops the sweep: what is complete is kept, and the error is one line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from fittsctl.config import SweepConfig, load_sweep_config
from fittsctl.errors import ConfigError, InputError, OutputError, RunFormatError
from fittsctl.metrics import ID_FORMULAS, id_column, index_of_difficulty
from fittsctl.ocp.problem import check_solver_settings, compile_ahead, expect_solves
from fittsctl.runs.claims import RunClaim, TrialClaim, live_claims, release_claims_of, remove_stale_run_claims
from fittsctl.runs.stages import run_mpc
from fittsctl.runs.outputs import (
    MANIFEST_FILE,
    csv_text,
    is_temporary,
    make_folder,
    manifest_kind,
    read_manifest,
    remove_entry,
    remove_owned,
    remove_stale_temporaries,
    subfolder,
    write_manifest,
    write_text_atomic,
)
from fittsctl.runs.stages import run_plan
from fittsctl.runs.storage import (
    RESULT_FILE,
    SUMMARY_FILE,
    SWEEP_FILE,
    SWEEP_TRIALS,
    MpcSummary,
    is_complete,
    mpc_run_complete,
    read_error,
    read_result_attributes,
    write_error,
)
from fittsctl.runs.trials import Trial, default_workers, enumerate_trials, select_shard
from fittsctl.runs.workers import Terminated, WorkerPool, raise_if_terminated, sigterm_received

CLAIMS_DIR = "claims"
INDEX_FILE = "index.csv"


def trial_folder(out_dir: Path, trial: Trial) -> Path:
    """The run folder of ``trial``: a plain name inside ``DIR/trials``."""
    return subfolder(out_dir / SWEEP_TRIALS, trial.trial_id)


def trial_complete(folder: Path, trial: Trial) -> bool:
    """A plan trial is complete when its ``result.h5`` is; an mpc trial when its summary and every
    repeat's ``result.h5`` are."""
    if trial.mode == "plan":
        return is_complete(folder)
    return mpc_run_complete(folder, trial.task.mpc.first_repeat, trial.task.mpc.repeats)


@dataclass(frozen=True)
class TrialOutcome:
    trial_id: str
    success: bool
    status: str
    wall_time_s: float
    error: str | None = None
    """An exception's one-line message, recorded in the trial's ``error.json``."""
    fatal: str | None = None
    """A failure that stops the sweep (the trial could not write: a full disk, say)."""
    elsewhere: bool = False
    """Another run holds the trial's claim, or finished it meanwhile: not run here."""
    worker_pid: int = 0
    """The process that ran the trial (each worker builds its NLP on its first trial)."""
    kind: str = ""
    """The trial's kind (:func:`trial_kind`), whose trials take alike times."""


def trial_kind(trial: Trial) -> str:
    """What a trial's time depends on most, for the ETA: its mode, ``-feedback`` for a plan of formulation
    feedback, ``-ekf`` for MPC with the EKF (``plan``, ``plan-feedback``, ``mpc``, ``mpc-ekf``): an MPC trial
    takes about 20 plans' time, a feedback plan several open-loop plans'."""
    task = trial.task
    if trial.mode == "mpc":
        return "mpc-ekf" if task.mpc.estimator == "ekf" else "mpc"
    return trial.mode if task.formulation == "open-loop" else f"{trial.mode}-{task.formulation}"


@dataclass(frozen=True)
class SweepProgress:
    """The state of a shard after a trial finished (``outcome``), or at the start (``outcome`` None)."""

    done: int
    """Selected trials complete: skipped as complete before the run, or finished since."""
    failed: int
    total: int
    """Trials selected in this shard."""
    ran: int
    """Trials finished by this run so far (not counting those found complete)."""
    outcome: TrialOutcome | None = None
    remaining: dict[str, int] = dataclasses.field(default_factory=dict)
    """Selected trials not finished yet, by kind (:func:`trial_kind`); empty: kinds not known (one kind)."""


def run_trial(trial: Trial, out_dir: Path, redo_before: float | None = None) -> TrialOutcome:
    """Run one trial (see :func:`_run_trial`), recording the process that ran it and the trial's kind."""
    return dataclasses.replace(_run_trial(trial, out_dir, redo_before), worker_pid=os.getpid(), kind=trial_kind(trial))


def _run_trial(trial: Trial, out_dir: Path, redo_before: float | None) -> TrialOutcome:
    """Run one trial into its folder, after claiming it. A complete trial is left alone (another run
    finished it meanwhile) unless ``redo_before`` is given and its results are older than that time
    (``--force``: redo what was there when this sweep started, not what a concurrent run just wrote).
    Never raises but for an interrupt: an exception becomes a recorded ``error.json``; a write failure a
    fatal outcome. The claim is released however the trial ends, also when an interrupt comes while it is taken."""
    started = time.perf_counter()
    folder = trial_folder(out_dir, trial)
    claim = TrialClaim(out_dir / CLAIMS_DIR, trial.trial_id)
    try:
        try:
            if not claim.acquire():
                return TrialOutcome(trial.trial_id, False, "claimed by another run", 0.0, elsewhere=True)
        except OSError as error:
            return TrialOutcome(trial.trial_id, False, "error", 0.0, fatal=f"cannot claim {claim.path}: {error.strerror}")
        if trial_complete(folder, trial) and (redo_before is None or _completed_at(folder, trial) >= redo_before):
            return TrialOutcome(trial.trial_id, True, "completed by another run", 0.0, elsewhere=True)
        if folder.is_dir():
            remove_owned(folder)  # an incomplete earlier attempt; anything else in the folder stays
        if trial.mode == "plan":
            run = run_plan(trial.task, folder, force=True, hint=False)
            success, status = run.solution.success, run.solution.return_status
        else:
            run = run_mpc(trial.task, folder, force=True)
            success = run.reached
            status = f"{run.summary.reached}/{run.summary.repeats} reached"
        _stop_if_terminated(folder)
        return TrialOutcome(trial.trial_id, success, status, time.perf_counter() - started)
    except OutputError as error:
        return TrialOutcome(trial.trial_id, False, "error", time.perf_counter() - started, fatal=str(error))
    except Exception as error:  # noqa: BLE001 - a trial's failure must never end the sweep
        _stop_if_terminated(folder)
        message = f"{type(error).__name__}: {error}".strip().splitlines()[0]
        try:
            make_folder(folder)
            write_error(folder, trial.trial_id, message, traceback.format_exc())
        except InputError as write_failure:
            return TrialOutcome(trial.trial_id, False, "error", time.perf_counter() - started, message, fatal=str(write_failure))
        return TrialOutcome(trial.trial_id, False, "error", time.perf_counter() - started, message)
    finally:
        claim.release()


def _stop_if_terminated(folder: Path) -> None:
    """After a trial in this process: if SIGTERM came meanwhile, a solve may have ended early as a failure (CasADi
    swallows what a signal handler raises inside IPOPT), so the trial's outputs are removed, to be run again,
    and :class:`~fittsctl.runs.workers.Terminated` stops the sweep."""
    if sigterm_received():
        if folder.is_dir():
            remove_owned(folder)
        raise Terminated


def prepare_sweep_folder(out_dir: Path, sweep: SweepConfig, trials: list[Trial], force: bool,
                         run_claim: RunClaim | None = None) -> list[str]:
    """Create ``out_dir`` with its manifest and ``sweep.yaml``, and take ``run_claim`` (this run's claim on it).

    A folder that is not a sweep's (its manifest names another kind of run, or it holds other files) is
    refused, also with ``force``. A folder holding a different sweep is refused, or with ``force`` taken
    over: trial folders fittsctl wrote that are not trials of the new sweep are removed. ``force`` refuses
    while another live process runs in the folder (:func:`fittsctl.runs.claims.live_claims`). Every check runs
    before anything is written, and again once ``run_claim`` is held (a run that started meanwhile).
    Returns what was kept because fittsctl did not write it (paths relative to ``out_dir``)."""
    resolved = sweep.to_yaml()
    existing = out_dir / SWEEP_FILE
    if out_dir.exists() and not out_dir.is_dir():  # --out itself may be a symlink to a folder (scratch space)
        raise ConfigError("--out", f"{out_dir} exists and is not a folder")
    for folder in (out_dir / SWEEP_TRIALS, out_dir / CLAIMS_DIR):
        if folder.is_symlink() or folder.exists() and not folder.is_dir():
            raise ConfigError("--out", f"{folder} exists and is not a folder fittsctl made")
    kind = manifest_kind(out_dir)
    if kind is not None and kind != "sweep":
        what = _RUN_KINDS.get(kind, f"a fittsctl folder of kind {kind!r}")
        raise ConfigError("--out", f"{out_dir} is {what}, not a sweep folder; use another --out (--force takes over only a sweep)")
    # a temporary file is another fittsctl writing this folder's manifest at this moment (shards starting together)
    entries = [entry for entry in out_dir.iterdir() if not is_temporary(entry.name)] if out_dir.is_dir() else []
    if entries and not existing.is_file() and not read_manifest(out_dir):
        raise ConfigError("--out", f"{out_dir} is not empty and holds no fittsctl sweep; use another --out")
    previous = _check_takeover(out_dir, resolved, force)
    make_folder(out_dir)
    remove_stale_temporaries(out_dir)
    write_manifest(out_dir, "sweep", [SWEEP_FILE, INDEX_FILE, SWEEP_TRIALS, CLAIMS_DIR])
    make_folder(out_dir / SWEEP_TRIALS)
    make_folder(out_dir / CLAIMS_DIR)
    remove_stale_run_claims(out_dir / CLAIMS_DIR)
    if run_claim is not None:
        run_claim.acquire()
        previous = _check_takeover(out_dir, resolved, force)
    if previous != resolved:
        write_text_atomic(existing, resolved)  # before the removal: a run starting now sees the new sweep
    kept: list[str] = []
    if force:  # also after a takeover that was interrupted before it had removed everything
        current = {trial.trial_id for trial in trials}
        for entry in sorted((out_dir / SWEEP_TRIALS).iterdir()):
            if entry.name in current:
                continue
            written_by_fittsctl = entry.is_dir() and not entry.is_symlink() and (entry / MANIFEST_FILE).is_file()
            if written_by_fittsctl and not remove_entry(entry):
                continue
            kept.append(str(entry.relative_to(out_dir)))
    return kept


_RUN_KINDS = {
    "plan": "a plan run folder", "mpc": "an MPC run folder", "mpc-repeat": "a repeat folder of an MPC run",
    "trial": "a trial folder of a sweep",
}
"""What a manifest's ``kind`` says a folder holds, for the message that refuses it as a sweep folder."""


def _check_takeover(out_dir: Path, resolved: str, force: bool) -> str | None:
    """The sweep.yaml text in ``out_dir`` (None without one), after refusing a different sweep without ``force``,
    and with ``force`` any other live process at work in the folder."""
    existing = out_dir / SWEEP_FILE
    try:
        previous = existing.read_text() if existing.is_file() else None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError("--out", f"cannot read {existing}: {error}") from None
    if previous is not None and previous != resolved and not force:
        raise ConfigError("--out", f"{out_dir} holds a different sweep (its sweep.yaml differs); use another --out or --force")
    if force:
        working = live_claims(out_dir / CLAIMS_DIR)
        if working:
            raise ConfigError("--out", f"{out_dir} is being run by {working[0].describe()}; wait for it or stop it before --force")
    return previous


@dataclass
class SweepRun:
    """What one ``run_sweep`` call did."""

    out_dir: Path
    total: int
    shard: tuple[int, int]
    selected: int
    skipped: int
    outcomes: list[TrialOutcome]
    """Trials run here (or found claimed or completed by another run)."""
    failed_complete: int
    wall_time_s: float
    kept: list[str]
    """Entries of the sweep folder that ``--force`` left because fittsctl did not write them."""

    @property
    def ran(self) -> list[TrialOutcome]:
        return [outcome for outcome in self.outcomes if not outcome.elsewhere]

    @property
    def elsewhere(self) -> list[TrialOutcome]:
        return [outcome for outcome in self.outcomes if outcome.elsewhere]

    @property
    def failed(self) -> int:
        """Selected trials whose recorded result is a failure (run now or skipped as complete)."""
        return sum(not outcome.success for outcome in self.ran) + self.failed_complete

    def summary(self) -> dict:
        return {
            "out": str(self.out_dir),
            "index": str(self.out_dir / INDEX_FILE),
            "trials": self.total,
            "shard": f"{self.shard[0]}/{self.shard[1]}",
            "selected": self.selected,
            "skipped_complete": self.skipped,
            "ran": len(self.ran),
            "elsewhere": len(self.elsewhere),
            "succeeded": sum(outcome.success for outcome in self.ran),
            "failed": self.failed,
            "errors": [{"trial_id": o.trial_id, "error": o.error} for o in self.outcomes if o.error],
            "kept": self.kept,
            "wall_time_s": self.wall_time_s,
        }


def run_sweep(
    sweep: SweepConfig,
    trials: list[Trial],
    out_dir: Path,
    workers: int,
    shard: tuple[int, int] = (0, 1),
    force: bool = False,
    on_progress: Callable[[SweepProgress], None] | None = None,
) -> SweepRun:
    """Run the shard's incomplete trials (all of them with ``force``) on ``workers`` processes.

    ``on_progress`` is called at the start and as each trial finishes. The index is rebuilt at the end,
    also after Ctrl-C or SIGTERM (the interrupted trials are then simply incomplete, their claims released).
    This run's claim on the folder is held from before the compile to the end. A trial that cannot write
    stops the sweep with an :class:`OutputError` that says how many trials are complete.
    """
    started = time.perf_counter()
    redo_before = time.time() if force else None
    selected = select_shard(trials, shard)
    for settings in {trial.task.solver.model_dump_json(): trial.task.solver for trial in selected}.values():
        check_solver_settings(settings)  # an option IPOPT refuses is bad input, not a failure of every trial
    run_claim = RunClaim(out_dir / CLAIMS_DIR)
    try:
        kept = prepare_sweep_folder(out_dir, sweep, trials, force, run_claim)
        pending = [trial for trial in selected if force or not trial_complete(trial_folder(out_dir, trial), trial)]
        pending_ids = {trial.trial_id for trial in pending}
        complete = [trial for trial in selected if trial.trial_id not in pending_ids]
        failed_complete = sum(not _recorded_success(trial_folder(out_dir, trial), trial) for trial in complete)
        outcomes: list[TrialOutcome] = []
        fatal: list[str] = []
        remaining: dict[str, int] = {}
        for trial in pending:
            remaining[trial_kind(trial)] = remaining.get(trial_kind(trial), 0) + 1

        def report(outcome: TrialOutcome) -> bool:
            """Record one outcome; False stops the sweep."""
            outcomes.append(outcome)
            if outcome.fatal:
                fatal.append(outcome.fatal)
                return False
            if outcome.kind in remaining:
                remaining[outcome.kind] -= 1
            if on_progress:
                failed = failed_complete + sum(not o.success and not o.elsewhere for o in outcomes)
                on_progress(SweepProgress(len(complete) + len(outcomes), failed, len(selected), len(outcomes), outcome, dict(remaining)))
            return True

        if on_progress:
            on_progress(SweepProgress(len(complete), failed_complete, len(selected), 0, remaining=dict(remaining)))
        try:
            _run_trials(pending, out_dir, workers, redo_before, report)
        finally:
            try:
                write_index(out_dir, trials)
            except OutputError as error:
                fatal.append(str(error))
    finally:
        run_claim.release()
    if fatal:
        kept_trials = sum(trial_complete(trial_folder(out_dir, trial), trial) for trial in trials)
        raise OutputError(f"{fatal[0]}; the sweep stopped, {kept_trials} of {len(trials)} trials are complete and kept")
    return SweepRun(out_dir, len(trials), shard, len(selected), len(complete), outcomes, failed_complete,
                    time.perf_counter() - started, kept)


def _run_trials(pending: list[Trial], out_dir: Path, workers: int, redo_before: float | None,
                report: Callable[[TrialOutcome], bool]) -> None:
    """Run ``pending`` here (one worker, or one trial) or on a pool, until ``report`` returns False. However the
    pool stops (a fatal outcome, Ctrl-C, SIGTERM), the claims its killed workers held are released after it."""
    if workers <= 1 or len(pending) <= 1:
        expect_solves((trial.task, trial.mode) for trial in pending)  # compiled first if they repay it
        raise_if_terminated()
        try:
            for trial in pending:
                if not report(run_trial(trial, out_dir, redo_before)):
                    return
        finally:
            release_claims_of(out_dir / CLAIMS_DIR, {os.getpid()})
        return
    compile_ahead((trial.task, trial.mode) for trial in pending)  # once here, not once per worker
    raise_if_terminated()  # a SIGTERM that the compile swallowed
    pool = WorkerPool(min(workers, len(pending)))
    try:
        pool.run(run_trial, [(trial, out_dir, redo_before) for trial in pending], report)
    finally:
        release_claims_of(out_dir / CLAIMS_DIR, pool.pids)


def _completed_at(folder: Path, trial: Trial) -> float:
    """When a complete trial's last file was written (epoch seconds)."""
    return (folder / (RESULT_FILE if trial.mode == "plan" else SUMMARY_FILE)).stat().st_mtime


def _recorded_success(folder: Path, trial: Trial) -> bool:
    try:
        if trial.mode == "plan":
            return read_result_attributes(folder).success
        return MpcSummary.read(folder).success
    except RunFormatError:
        return False


INDEX_COLUMNS = [
    "index", "trial_id", "mode", "target_x_m", "target_y_m", "radius_m", "distance_m", *(f"{id_column(name)}_bits" for name in ID_FORMULAS),
    "state", "success", "status", "duration_s", "iterations", "solve_time_s", "wall_time_s", "repeats_reached",
    "repeats_true_inside", "path",
]
_TASK_COLUMNS = INDEX_COLUMNS.index("state")
"""The index, id, mode and task geometry lead; the grid keys follow them."""


def index_row(out_dir: Path, trial: Trial) -> dict:
    """One row of ``index.csv``: the trial, its geometry and grid values, and its state read from its folder."""
    folder = trial_folder(out_dir, trial)
    task = trial.task
    row = {
        "index": trial.index, "trial_id": trial.trial_id, "mode": trial.mode, "path": str(folder.relative_to(out_dir)),
        "target_x_m": task.target[0], "target_y_m": task.target[1], "radius_m": task.radius, "distance_m": task.distance_m,
    }
    row.update({f"{id_column(name)}_bits": index_of_difficulty(name, task.distance_m, task.radius) for name in ID_FORMULAS})
    row.update({key: _grid_text(value) for key, value in trial.values.items() if key not in _GEOMETRY_KEYS})
    if trial_complete(folder, trial):
        row["state"] = "complete"
        try:
            if trial.mode == "plan":
                result = read_result_attributes(folder)
                row.update(
                    success=result.success, status=result.status, duration_s=result.duration,
                    iterations=result.iterations, solve_time_s=result.solve_time_s, wall_time_s=result.wall_time_s,
                )
            else:
                summary = MpcSummary.read(folder)
                repeats = summary.per_repeat
                row.update(
                    success=summary.success,
                    status="; ".join(sorted({entry.status for entry in repeats})),
                    duration_s=summary.duration["mean"] if summary.duration else math.nan,
                    iterations=sum(entry.iterations for entry in repeats),
                    solve_time_s=sum(entry.solve_time_s for entry in repeats),
                    wall_time_s=summary.wall_time_s,
                    repeats_reached=summary.reached,
                    repeats_true_inside=sum(bool(entry.reached and entry.true_end_inside is not False) for entry in repeats),
                )
        except RunFormatError as error:
            row.update(state="corrupt", success=False, status=str(error))
    elif (error := read_error(folder)) is not None:
        row.update(state="error", success=False, status=error)
    else:
        row["state"] = "missing"
    return row


_GEOMETRY_KEYS = ("target", "radius")
"""Grid keys that the geometry columns already show (as numbers, not JSON text)."""


def _grid_text(value) -> int | float | str:
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) else json.dumps(value)


def write_index(out_dir: Path, trials: list[Trial]) -> Path:
    """Rebuild ``index.csv`` from the run folders: one row per trial, complete or not, with the task's
    geometry (target in m, A, the IDs in bits) and each grid key's value."""
    grid_keys = [key for key in (trials[0].values if trials else []) if key not in _GEOMETRY_KEYS]
    columns = INDEX_COLUMNS[:_TASK_COLUMNS] + grid_keys + INDEX_COLUMNS[_TASK_COLUMNS:]
    path = out_dir / INDEX_FILE
    write_text_atomic(path, csv_text(columns, (index_row(out_dir, trial) for trial in trials)))
    return path


def run_sweep_file(sweep_file: Path, out_dir: Path | None = None, workers: int | None = None,
                   overrides: Iterable[str] = ()) -> SweepRun:
    """The whole sweep of ``sweep_file`` (``--set``-style ``overrides``) into ``out_dir`` (default
    ``runs/NAME``), as ``fittsctl sweep`` runs it without a shard: for scripts and notebooks."""
    sweep = load_sweep_config(Path(sweep_file), list(overrides))
    trials = enumerate_trials(sweep, Path(sweep_file))
    out = Path(out_dir) if out_dir is not None else Path("runs") / sweep.name
    return run_sweep(sweep, trials, out, workers if workers is not None else default_workers())
