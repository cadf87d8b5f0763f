"""The ``fittsctl`` command line: thin Typer wrappers over the importable stage functions.

Exit codes: 0 success, 2 bad input (one line on stderr naming file, key and value), 3 a solver or
trial failure (the run folder is still written). ``--json`` puts exactly one JSON document on
stdout; everything else, IPOPT's own output included, goes to stderr.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager, redirect_stdout
from datetime import datetime, timezone
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from fittsctl import __version__
from fittsctl.config import load_sweep_config, load_task
from fittsctl.errors import ConfigError, InputError

EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_INTERRUPTED = 2, 3, 130

app = typer.Typer(
    name="fittsctl",
    help="Stochastic optimal control of a muscle-driven arm, and the Fitts' law speed-accuracy trade-off.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# markup off: messages carry file names, statuses and error texts that may contain "[...]"
stderr = Console(stderr=True, highlight=False, soft_wrap=True, markup=False)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fittsctl {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """fittsctl: plan, execute and analyse reaching movements under signal-dependent motor noise."""


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    stderr.print(f"fittsctl: error: {' '.join(message.split())}")
    return typer.Exit(code)


def guarded(command: Callable) -> Callable:
    """Whatever a command's own handling lets through ends as one line and exit 2, never a traceback: bad
    input, an operating-system error (a name too long, a folder where a file should be), a name that is
    not UTF-8, a hand-edited file nested too deep to read."""

    @functools.wraps(command)
    def run(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except InputError as error:
            raise fail(str(error)) from None
        except OSError as error:
            where = f"{os.fsdecode(error.filename)}: " if error.filename else ""
            raise fail(f"{where}{error.strerror or error}") from None
        except UnicodeError:
            raise fail("a file or folder name, or a text, is not valid UTF-8") from None
        except RecursionError:
            raise fail("an input is nested too deeply to read") from None
        except KeyboardInterrupt:
            raise fail("interrupted: what was complete is kept", EXIT_INTERRUPTED) from None

    return run


@contextmanager
def stdout_to_stderr(enabled: bool) -> Iterator[None]:
    """Send stdout to stderr: Python's ``sys.stdout`` (through which CasADi prints IPOPT's log) and
    file descriptor 1 (anything a C library writes directly)."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def default_out(task_path: Path) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{task_path.stem}-{stamp}"


TaskArgument = Annotated[Path, typer.Argument(help="Task YAML file (see configs/reach.yaml).", show_default=False)]
ModelOption = Annotated[
    Optional[Path], typer.Option("--model", help="Model YAML file; replaces the task's 'model' key.")
]
OutOption = Annotated[Optional[Path], typer.Option("--out", help="Run folder to write [default: runs/TASK-TIMESTAMP].")]
SetOption = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a config key: --set solver.max_iter=500 (repeatable; value read as YAML)."),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON summary on stdout.")]
ForceOption = Annotated[bool, typer.Option("--force", help="Overwrite a non-empty --out folder.")]
RunPathsArgument = Annotated[
    list[Path], typer.Argument(help="Sweep folders, run folders or result.h5 files (searched recursively).", show_default=False)
]
MinIdOption = Annotated[float, typer.Option("--min-id", help="Skip trials with ID <= this (bits).")]
MaxDurationOption = Annotated[
    Optional[float], typer.Option("--max-duration", help="Skip trials slower than this (s); the seed used 1.")
]


@app.command()
@guarded
def plan(
    task: TaskArgument,
    model: ModelOption = None,
    out: OutOption = None,
    set_: SetOption = None,
    json_output: JsonOption = False,
    force: ForceOption = False,
) -> None:
    """Solve one offline stochastic reaching plan and write its run folder."""
    from fittsctl.plan import run_plan

    config = load_task(task, model, set_ or [])
    out_dir = out or default_out(task)
    if not json_output:
        stderr.print(f"planning {config.name}: N = {config.intervals}, target {list(config.target)} m, radius {config.radius} m")
    with stdout_to_stderr(json_output):
        run = run_plan(config, out_dir, force)
    summary = run.summary()
    if json_output:
        typer.echo(json.dumps(summary))
    else:
        solution = run.solution
        verdict = "converged" if solution.success else "FAILED"
        stderr.print(
            f"{verdict} ({solution.return_status}): T = {solution.duration:.4f} s, {solution.iterations} iterations, "
            f"solve {solution.solve_time_s:.2f} s, build {run.build_time_s:.2f} s"
        )
        stderr.print(f"wrote {summary['output']}")
        _say_kept(run.out_dir, run.kept)
    if not run.solution.success:
        raise typer.Exit(EXIT_FAILURE)


@app.command()
@guarded
def mpc(
    task: TaskArgument,
    model: ModelOption = None,
    out: OutOption = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Noise seed (mpc.seed).")] = None,
    repeats: Annotated[Optional[int], typer.Option("--repeats", help="Independent noisy executions (mpc.repeats).")] = None,
    set_: SetOption = None,
    json_output: JsonOption = False,
    force: ForceOption = False,
) -> None:
    """Execute the task by online MPC on the noisy arm; one run folder per repeat and a summary.json."""
    from fittsctl.mpc import run_mpc

    overrides = list(set_ or [])
    overrides += [f"mpc.seed={seed}"] if seed is not None else []
    overrides += [f"mpc.repeats={repeats}"] if repeats is not None else []
    config = load_task(task, model, overrides)
    out_dir = out or default_out(task)
    if not json_output:
        stderr.print(
            f"mpc {config.name}: target {list(config.target)} m, radius {config.radius} m, "
            f"{config.mpc.repeats} repeat(s), seed {config.mpc.seed}, t_iter {config.mpc.replan_interval} s"
        )
    with stdout_to_stderr(json_output):
        run = run_mpc(config, out_dir, force)
    if json_output:
        typer.echo(json.dumps(run.summary.to_json()))
    else:
        for entry in run.summary.per_repeat:
            stderr.print(
                f"repeat {entry.repeat}: {entry.status}, duration {entry.duration:.3f} s, "
                f"{entry.replans} replans, peak speed {entry.peak_speed:.2f} m/s"
            )
        stderr.print(f"wrote {run.out_dir}/summary.json and {len(run.executions)} repeat folder(s)")
        _say_kept(run.out_dir, run.kept)
    if not run.reached:
        raise typer.Exit(EXIT_FAILURE)


@app.command()
@guarded
def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep YAML file (see configs/fitts.yaml).", show_default=False)],
    out: Annotated[Optional[Path], typer.Option("--out", help="Sweep folder [default: runs/SWEEPNAME].")] = None,
    workers: Annotated[
        Optional[int], typer.Option("--workers", help="Worker processes [default: SLURM_CPUS_PER_TASK or the usable CPUs].")
    ] = None,
    shard: Annotated[
        Optional[str],
        typer.Option("--shard", help="Run trials with index % N == I, as I/N [default: from SLURM_ARRAY_TASK_ID/COUNT, else 0/1]."),
    ] = None,
    list_trials: Annotated[bool, typer.Option("--list", help="Print the (shard's) trial ids and exit.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Redo the shard's trials, complete or not.")] = False,
    set_: SetOption = None,
    json_output: JsonOption = False,
) -> None:
    """Run a grid of tasks (plan and/or mpc) as resumable, shardable, parallel run folders."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from fittsctl.sweep import run_sweep
    from fittsctl.trials import default_shard, default_workers, enumerate_trials, parse_shard, select_shard

    try:
        config = load_sweep_config(sweep_file, set_ or [])
        trials = enumerate_trials(config, sweep_file)
        chosen_shard = parse_shard(shard) if shard is not None else default_shard()
        if list_trials:
            for trial in select_shard(trials, chosen_shard):
                typer.echo(trial.trial_id)
            return
        worker_count = workers if workers is not None else default_workers()
        if worker_count < 1:
            raise ConfigError("--workers", f"{worker_count} must be at least 1")
        out_dir = out or Path("runs") / config.name
        progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=stderr, transient=json_output,
        )
        bar = progress.add_task(f"{config.name} shard {chosen_shard[0]}/{chosen_shard[1]}", total=None, failed=0)

        def on_progress(done: int, failed: int, total: int) -> None:
            progress.update(bar, completed=done, total=total, failed=failed)

        with progress, stdout_to_stderr(json_output):
            run = run_sweep(config, trials, out_dir, worker_count, chosen_shard, force, on_progress)
    except KeyboardInterrupt:
        raise fail("interrupted: complete trials are kept; run the same command again to resume", EXIT_INTERRUPTED) from None
    summary = run.summary()
    if json_output:
        typer.echo(json.dumps(summary))
    else:
        stderr.print(
            f"{summary['selected']} trials in shard {summary['shard']} ({summary['trials']} in the sweep): "
            f"{summary['skipped_complete']} already complete, {summary['ran']} run, {summary['failed']} failed"
        )
        if summary["elsewhere"]:
            stderr.print(f"{summary['elsewhere']} trial(s) were being run or finished by another run over this folder")
        for error in summary["errors"]:
            stderr.print(f"error in {error['trial_id']}: {error['error']}")
        _say_kept(run.out_dir, run.kept)
        stderr.print(f"results: {summary['out']}/trials/, index {summary['index']}")
    if run.failed:
        raise typer.Exit(EXIT_FAILURE)


def _say_kept(folder: Path, kept: list[str]) -> None:
    """Name what ``--force`` left in place because fittsctl did not write it."""
    if kept:
        shown = ", ".join(kept[:5]) + (f" and {len(kept) - 5} more" if len(kept) > 5 else "")
        stderr.print(f"kept in {folder} (not written by fittsctl): {shown}")


def _percent(value: float | None, signed: bool = True) -> str:
    """A ratio as a percentage; ``n/a`` where it is undefined (a zero-noise plan's relative errors)."""
    return "n/a" if value is None else f"{value:{'+' if signed else ''}.1%}"


def _number(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or value != value else f"{value:.{digits}f}"


@app.command()
@guarded
def fit(
    paths: RunPathsArgument,
    id_formula: Annotated[
        Optional[list[str]],
        typer.Option("--id-formula", help="fitts: log2(2A/W); shannon: log2(A/W+1); seed: log2(A/(2r)). [default: fitts]"),
    ] = None,
    mode: Annotated[str, typer.Option("--mode", help="plan, mpc or all.")] = "all",
    min_id: MinIdOption = 0.0,
    max_duration: MaxDurationOption = None,
    json_output: JsonOption = False,
    out: Annotated[Optional[Path], typer.Option("--out", help="Write the JSON report to this file.")] = None,
    csv_path: Annotated[Optional[Path], typer.Option("--csv", help="Write the per-trial table to this CSV file.")] = None,
) -> None:
    """Fit Fitts' law MD = a + b ID and the paper's kinematic metrics over run folders (no solving)."""
    import csv
    import io

    from rich.table import Table

    from fittsctl.fitting import ID_FORMULAS, MODES, FitOptions, fit_records, read_records
    from fittsctl.outputs import write_text_atomic

    formulas = sorted(set(id_formula or ["fitts"]))
    if len(formulas) > 1:
        raise fail(f"--id-formula: one formula per fit, got {', '.join(formulas)}")
    if formulas[0] not in ID_FORMULAS:
        raise fail(f"--id-formula: {formulas[0]!r} is not one of {', '.join(ID_FORMULAS)}")
    if mode not in (*MODES, "all"):
        raise fail(f"--mode: {mode!r} is not plan, mpc or all")
    modes = MODES if mode == "all" else (mode,)
    records = read_records(paths, modes)
    if not records:
        raise fail(f"no {' or '.join(modes)} runs found under {', '.join(map(str, paths))}")
    report = fit_records(records, FitOptions(formulas[0], min_id, max_duration, modes))
    document = report.to_json()

    table = Table(title=f"Fitts' law MD = a + b ID, ID = {document['id_expression']}")
    for column in ("mode", "trials", "skipped", "a (s)", "b (s/bit)", "R^2", "paper a, b, R^2", "in human range a, b"):
        table.add_column(column)
    for name, entry in document["fits"].items():
        if "error" in entry:
            table.add_row(name, str(entry["n_trials"]), str(entry["n_skipped"]), entry["error"], "", "", "", "")
            continue
        paper = entry["paper"]
        table.add_row(
            name, str(entry["n_trials"]), str(entry["n_skipped"]),
            f"{entry['a']:.3f} ± {_number(entry['a_stderr'])}", f"{entry['b']:.3f} ± {_number(entry['b_stderr'])}",
            f"{entry['r2']:.3f}", f"{paper['a']}, {paper['b']}, {paper['r2']}",
            f"{entry['in_human_range']['a']}, {entry['in_human_range']['b']}",
        )
    kinematics = Table(title="kinematics (mean over used trials)")
    for column in ("mode", "MD (s)", "V_max (m/s)", "T_max (normalized)", "t_delay (paper; human ~0.08)"):
        kinematics.add_column(column)
    for name, metrics in document["metrics"].items():
        kinematics.add_row(
            name,
            _number((metrics["duration_s"] or {}).get("mean")),
            _number((metrics["peak_speed_m_s"] or {}).get("mean")),
            _number((metrics["peak_time_normalized"] or {}).get("mean")),
            f"{_number(metrics['t_delay'])} ({document['reference']['paper_t_delay'][name]})",
        )
    stderr.print(table)
    stderr.print(kinematics)
    for skipped in document["skipped"]:
        stderr.print(f"skipped {skipped['mode']} {skipped['path']}: {skipped['reason']}")

    text = json.dumps(document, indent=2) + "\n"
    if out is not None:
        write_text_atomic(out, text)
    if csv_path is not None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=list(report.rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(report.rows)
        write_text_atomic(csv_path, buffer.getvalue())
    if json_output:
        typer.echo(json.dumps(document))
    if report.errors:
        for name, message in report.errors.items():
            stderr.print(f"fittsctl: cannot fit {name}: {message}")
        raise typer.Exit(EXIT_FAILURE)


@app.command()
@guarded
def plot(
    paths: RunPathsArgument,
    kind: Annotated[
        Optional[list[str]],
        typer.Option("--kind", help="fitts, velocity, activations, trajectory, states, check-noise or all (repeatable). [default: all]"),
    ] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Folder for the figures [default: PATH/figures].")] = None,
    file_format: Annotated[str, typer.Option("--format", help="png, pdf or svg.")] = "png",
    dpi: Annotated[int, typer.Option("--dpi", help="Resolution of raster output, 10 to 1200.")] = 150,
    id_formula: Annotated[str, typer.Option("--id-formula", help="ID formula of the fitts figure (as for fit).")] = "fitts",
    min_id: MinIdOption = 0.0,
    max_duration: MaxDurationOption = None,
) -> None:
    """Draw the paper's figures from run folders (headless); prints the files written, one per line."""
    from fittsctl.fitting import ID_FORMULAS, FitOptions
    from fittsctl.plotting import DPI_RANGE, FORMATS, KINDS, plot_runs

    kinds = kind or ["all"]
    for name in kinds:
        if name not in (*KINDS, "all"):
            raise fail(f"--kind: {name!r} is not one of {', '.join((*KINDS, 'all'))}")
    if file_format not in FORMATS:
        raise fail(f"--format: {file_format!r} is not one of {', '.join(FORMATS)}")
    if not DPI_RANGE[0] <= dpi <= DPI_RANGE[1]:
        raise fail(f"--dpi: {dpi} is out of range ({DPI_RANGE[0]} to {DPI_RANGE[1]})")
    if id_formula not in ID_FORMULAS:
        raise fail(f"--id-formula: {id_formula!r} is not one of {', '.join(ID_FORMULAS)}")
    out_dir = out or ((paths[0] if paths[0].is_dir() else paths[0].parent) / "figures")
    try:
        written = plot_runs(paths, kinds, out_dir, file_format, dpi, FitOptions(id_formula, min_id, max_duration))
    except OSError as error:
        raise fail(f"--out: cannot create or write {out_dir}: {error.strerror}") from None
    for path in written:
        typer.echo(str(path))


@app.command("check-noise")
@guarded
def check_noise(
    run: Annotated[Path, typer.Argument(help="A plan run folder (or its result.h5).", show_default=False)],
    samples: Annotated[int, typer.Option("--samples", help="Monte Carlo executions.")] = 1000,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the Monte Carlo draws.")] = 0,
    json_output: JsonOption = False,
) -> None:
    """Monte Carlo check of the propagated covariance of a plan; stores /check_noise in its result.h5."""
    from fittsctl.noise_check import check_noise as run_check, store_noise_check

    if not run.exists():
        raise fail(f"{run}: no such file or folder")
    folder = run if run.is_dir() else run.parent
    try:
        check = run_check(folder, samples, seed)
        store_noise_check(folder, check)
    except OSError as error:
        raise fail(f"cannot write {folder / 'result.h5'}: {error.strerror}") from None
    summary = check.summary()
    if json_output:
        typer.echo(json.dumps(summary))
    else:
        predicted, empirical, error = summary["predicted_endpoint_std"], summary["empirical_endpoint_std"], summary["relative_error"]
        stderr.print(
            f"{samples} executions: end-point std x {empirical[0] * 1e3:.2f} mm (predicted {predicted[0] * 1e3:.2f}, "
            f"{_percent(error[0])}), y {empirical[1] * 1e3:.2f} mm (predicted {predicted[1] * 1e3:.2f}, {_percent(error[1])}); "
            f"inside the target circle {summary['inside_target_fraction']:.1%}; "
            f"largest state std error along the plan {_percent(summary['max_state_std_relative_error'], signed=False)}"
        )
        stderr.print(f"stored /check_noise in {folder / 'result.h5'}")


@app.command()
@guarded
def reproduce(
    sweep_file: Annotated[Path, typer.Argument(help="The sweep to reproduce.")] = Path("configs/fitts.yaml"),
    task: Annotated[Path, typer.Option("--task", help="The example task for check-noise and the single-run figures.")] = Path("configs/reach.yaml"),
    out: Annotated[Path, typer.Option("--out", help="Folder for all the runs.")] = Path("runs/reproduce"),
    report: Annotated[Path, typer.Option("--report", help="The Markdown report to write (figures beside it in figures/).")] = Path("docs/REPRODUCTION.md"),
    workers: Annotated[Optional[int], typer.Option("--workers", help="Sweep worker processes [default: as for sweep].")] = None,
    samples: Annotated[int, typer.Option("--samples", help="Monte Carlo executions of check-noise.")] = 2000,
) -> None:
    """Run the whole experiment, the checks and the figures, and write the reproduction report."""
    from fittsctl.report import reproduce as run_reproduction
    from fittsctl.trials import default_workers

    try:
        result = run_reproduction(sweep_file, task, out, report, default_workers() if workers is None else workers, samples)
    except OSError as error:
        raise fail(f"cannot write {error.filename or report}: {error.strerror}") from None
    for name, seconds, note in result.stage_times:
        stderr.print(f"{name}: {seconds:.1f} s ({note})")
    typer.echo(str(report))
