"""The ``fittsctl`` command line: thin Typer wrappers over the importable stage functions.

Exit codes: 0 success, 2 bad input (one line on stderr naming file, key and value), 3 a solver or
trial failure (the run folder is still written), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM). ``--json`` puts exactly one JSON document on
stdout; everything else, IPOPT's own output included, goes to stderr.
"""

from __future__ import annotations

import enum
import functools
import json
import logging
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, redirect_stdout
from datetime import datetime, timezone
from pathlib import Path
from typing import Annotated, Literal, Optional, get_args

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from typer import _click  # Typer's own copy of Click
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from fittsctl import __version__
from fittsctl.config import DEPRECATED_NAMES, load_sweep_config, load_task
from fittsctl.errors import ConfigError, InputError
from fittsctl.runs.workers import Terminated, sigterm_received, stop_on_sigterm, was_terminated

EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_TERMINATED = 2, 3, 130, Terminated.exit_code

VALUE_NAMES = {Path: "PATH", int: "INTEGER", float: "NUMBER", str: "TEXT"}
"""How ``--help`` names a value by its type (a choice lists the choices)."""


def value_name(param: TyperOption | TyperArgument) -> str:
    """An option's or argument's value in plain words, as ``--help`` and docs/CLI.md show it: ``PATH``,
    ``INTEGER``, ``NUMBER``, ``TEXT``, or the choices as ``a | b | c`` (spaced, so that a narrow column
    wraps between choices, never inside one); ``""`` for a flag."""
    descriptor = param.type_descriptor
    if getattr(param, "is_flag", False):
        return ""
    if descriptor.choices is not None:
        return choices_metavar(str(getattr(choice, "value", choice)) for choice in descriptor.choices)
    value_type = get_args(descriptor.annotation)[0] if descriptor.is_list else descriptor.annotation
    return VALUE_NAMES.get(value_type, "VALUE")


def choices_metavar(choices: Iterable[str]) -> str:
    """Choices as ``--help`` shows them: ``a | b | c``."""
    return " | ".join(choices)


class PlainArgument(TyperArgument):
    """An argument named in capitals (its metavar, ``TASK``, ``PATHS...``) with no type beside it, in the usage
    line and in ``--help``: Typer 0.29 writes ``{task}`` and ``<list[Path]>``."""

    def display_type_rich(self, ctx: _click.Context) -> None:
        return None

    def get_usage_pieces(self, ctx: _click.Context) -> list[str]:
        return [self.metavar if self.required else f"[{self.metavar}]"]


class _PlainHelp:
    """The app's commands and groups, with ``--help`` in plain words. Typer 0.29 shows a flag's type as
    ``<bool>``, a list option's as ``<list[str]>`` and choices as ``<a|b|c>``, which the narrow type column
    folds mid-word, and keeps the docstring's line breaks after its first paragraph: every option without a
    metavar of its own gets :func:`value_name`, every argument is a :class:`PlainArgument`, and each paragraph
    of the help is one line, for the terminal to wrap."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.help = "\n\n".join(" ".join(paragraph.split()) for paragraph in (self.help or "").split("\n\n")) or None

    def get_params(self, ctx: _click.Context) -> list[TyperOption | TyperArgument]:
        """The parameters, ``--help`` and Typer's completion options included, each made plain (:func:`_plain`)."""
        params = super().get_params(ctx)
        for param in params:
            _plain(param)
        return params


def _plain(param: TyperOption | TyperArgument) -> None:
    """Make ``param`` plain in ``--help`` (:class:`_PlainHelp`); doing it again changes nothing."""
    if isinstance(param, TyperArgument):
        param.__class__ = PlainArgument
        if param.metavar is None:
            param.metavar = param.name.upper() + ("..." if param.nargs != 1 else "")
    elif param.metavar is None:
        param.metavar = value_name(param)


class PlainHelpCommand(_PlainHelp, TyperCommand):
    """A command of :data:`app` (see :class:`_PlainHelp`)."""


class PlainHelpGroup(_PlainHelp, TyperGroup):
    """A group of commands of :data:`app` (see :class:`_PlainHelp`)."""


class _Typer(typer.Typer):
    """A Typer app whose commands are :class:`PlainHelpCommand` and which is a :class:`PlainHelpGroup`."""

    def __init__(self, **kwargs):
        super().__init__(cls=PlainHelpGroup, **kwargs)

    def command(self, name: str | None = None, **kwargs):
        return super().command(name, cls=PlainHelpCommand, **kwargs)


app = _Typer(
    name="fittsctl",
    help="Stochastic optimal control of a muscle-driven arm, and the Fitts' law speed-accuracy trade-off.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
# markup off: messages carry file names, statuses and error texts that may contain "[...]"
stderr = Console(stderr=True, highlight=False, soft_wrap=True, markup=False)


def run() -> None:
    """The console entry point: :data:`app`, with a usage error (an unknown option, a value that is not
    one of the choices, a missing argument) as one line and exit 2 like every other bad input, and SIGTERM
    (SLURM at a time limit or preemption, ``kill``) handled as Ctrl-C is, with exit 143."""
    stop_on_sigterm()
    try:
        code = app(prog_name="fittsctl", standalone_mode=False)
    except getattr(_click.exceptions, "NoArgsIsHelpError", ()) as error:  # plain `fittsctl`: the help
        error.show()
        sys.exit(error.exit_code)
    except _click.exceptions.ClickException as error:
        command = f" (see {error.ctx.command_path} --help)" if getattr(error, "ctx", None) else ""
        message = error.format_message().replace("Value error, ", "")
        stderr.print(f"fittsctl: error: {' '.join(message.split())}{command}")
        sys.exit(EXIT_BAD_INPUT)
    except typer.Abort:  # Ctrl-C or SIGTERM outside a command's own handling
        if sigterm_received():
            stderr.print("fittsctl: error: terminated")
            sys.exit(EXIT_TERMINATED)
        sys.exit(EXIT_INTERRUPTED)
    if sigterm_received() and code != EXIT_TERMINATED:  # outside a command's own handling, or swallowed inside CasADi
        stderr.print("fittsctl: error: terminated")
        sys.exit(EXIT_TERMINATED)
    sys.exit(code if isinstance(code, int) else 0)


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


QUIET, NORMAL, VERBOSE = 0, 1, 2
_verbosity = NORMAL


def set_verbosity(quiet: bool, verbose: bool) -> None:
    """``-q`` keeps only errors on stderr, ``-v`` adds detail; stdout (results, ``--json``) never changes."""
    global _verbosity
    if quiet and verbose:
        raise fail("-q/--quiet and -v/--verbose exclude each other")
    _verbosity = QUIET if quiet else VERBOSE if verbose else NORMAL
    if not any(isinstance(handler, _SayHandler) for handler in _science_log.handlers):
        _science_log.addHandler(_SayHandler())
    _science_log.setLevel(logging.INFO)


class _SayHandler(logging.Handler):
    """The science modules' notices (logger ``fittsctl``: a compile, no C compiler) printed as :func:`say` does."""

    def emit(self, record: logging.LogRecord) -> None:
        say(record.getMessage(), NORMAL if record.levelno >= logging.INFO else VERBOSE)


_science_log = logging.getLogger("fittsctl")


def say(text: str, level: int = NORMAL) -> None:
    """A message on stderr at ``level`` (NORMAL or VERBOSE); errors go through :func:`fail`."""
    if _verbosity >= level:
        stderr.print(text)


def guarded(command: Callable) -> Callable:
    """Whatever a command's own handling lets through ends as one line and exit 2, never a traceback: bad
    input, an operating-system error (a name too long, a folder where a file should be), a name that is
    not UTF-8, a hand-edited file nested too deep to read; Ctrl-C ends as one line and exit 130, SIGTERM
    (:class:`fittsctl.runs.workers.Terminated`) as one line and exit 143."""

    @functools.wraps(command)
    def run(*args, **kwargs):
        set_verbosity(quiet=False, verbose=False)  # a command without -q/-v speaks normally, whatever ran before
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
        except KeyboardInterrupt as error:
            if was_terminated(error):
                raise fail("terminated (SIGTERM): what was complete is kept", EXIT_TERMINATED) from None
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


def print_tables(console: Console, *renderables) -> None:
    """Rich tables on a terminal; into a log file or a pipe, plain fixed-width text as wide as each table needs
    (such a console is 80 columns wide, and rich would fold or cut the columns to fit)."""
    if console.is_terminal:
        console.print(*renderables)
        return
    for renderable in renderables:
        if isinstance(renderable, Table):
            renderable.box = box.ASCII
        plain = dict(file=console.file, highlight=False, markup=False, no_color=True)
        width = Console(width=100_000, **plain).measure(renderable).maximum
        Console(width=max(width, 1), **plain).print(renderable)


def default_out(task_path: Path) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{task_path.stem}-{stamp}"


TaskArgument = Annotated[
    Path, typer.Argument(help="Task YAML file (`fittsctl init` writes examples: reach.yaml).", show_default=False)
]
ModelOption = Annotated[
    Optional[Path], typer.Option("--model", help="Model YAML file; replaces the task's 'model' key.")
]
OutOption = Annotated[
    Optional[Path], typer.Option("--out", help="Run folder to write.", show_default="runs/TASK-TIMESTAMP")
]
SetOption = Annotated[
    Optional[list[str]],
    typer.Option(
        "--set", metavar="KEY=VALUE", help="Override a config key: --set solver.max_iter=500 (repeatable; value read as YAML)."
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON summary on stdout.")]
ForceOption = Annotated[bool, typer.Option("--force", help="Overwrite a non-empty --out folder.")]
RunPathsArgument = Annotated[
    list[Path], typer.Argument(help="Sweep folders, run folders or result.h5 files (searched recursively).", show_default=False)
]
MinIdOption = Annotated[float, typer.Option("--min-id", help="Skip trials with ID <= this (bits).")]
MaxDurationOption = Annotated[
    Optional[float], typer.Option("--max-duration", help="Skip trials slower than this (s); the paper's MATLAB code used 1.", show_default="no limit")
]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="Print only errors on stderr.")]
VerboseOption = Annotated[bool, typer.Option("--verbose", "-v", help="Print more detail on stderr.")]
ModeChoice = Literal["plan", "plan-feedback", "mpc", "mpc-ekf", "all"]
IdFormulaChoice = Literal["fitts", "shannon", "paper-code", "effective"]

ID_FORMULA_METAVAR = choices_metavar(get_args(IdFormulaChoice))


def choice_value(option: str, value: str, choices: tuple[str, ...]) -> str:
    """``value`` of a choice option, accepting the old names of :data:`fittsctl.config.DEPRECATED_NAMES` with a
    one-line notice (they are not listed in ``--help`` or completion): the option is a plain string for that."""
    if value in DEPRECATED_NAMES:
        say(f"note: {option} {value} is deprecated; use {DEPRECATED_NAMES[value]}")
        value = DEPRECATED_NAMES[value]
    if value not in choices:
        raise fail(f"Invalid value for '{option}': {value!r} is not one of {', '.join(map(repr, choices))}.")
    return value


def _color_by_choices(incomplete: str) -> list[str]:
    """Shell completion of ``--color-by``: its named choices (a task key is the user's to type)."""
    return [choice for choice in get_args(ColorByChoice) if choice.startswith(incomplete)]


def _id_formulas(incomplete: str) -> list[str]:
    return [name for name in get_args(IdFormulaChoice) if name.startswith(incomplete)]


AllowDuplicatesOption = Annotated[
    bool, typer.Option("--allow-duplicates", help="Merge runs found twice (copies of one sweep, the same config) instead of refusing.")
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
    quiet: QuietOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Solve one offline stochastic reaching plan and write its run folder.

    Example: fittsctl plan configs/reach.yaml --set radius=0.02 --out runs/reach-r2
    """
    from fittsctl.runs.stages import run_plan

    set_verbosity(quiet, verbose)
    config = load_task(task, model, set_ or [])
    out_dir = out or default_out(task)
    if not json_output:
        say(f"planning {config.name}: N = {config.intervals}, target {list(config.target)} m, radius {config.radius} m")
        say(f"start hand {_point(config.start_hand_m)} m, A = {config.distance_m * 100:.1f} cm, "
            f"formulation {config.formulation}", VERBOSE)
    with stdout_to_stderr(json_output):
        run = run_plan(config, out_dir, force)
    summary = run.summary()
    if json_output:
        typer.echo(json.dumps(summary))
    else:
        solution = run.solution
        verdict = "converged" if solution.success else "FAILED"
        say(
            f"{verdict} ({solution.return_status}): T = {solution.duration:.4f} s, {solution.iterations} iterations, "
            f"solve {solution.solve_time_s:.2f} s, build {run.build_time_s:.2f} s"
        )
        guess = solution.first_guess
        if guess is not None and guess.source != "initial_guess":
            say(f"first guess: {guess.source} (radius {guess.radius_m:g} m; {guess.iterations} iterations, "
                f"{guess.solve_time_s:.2f} s)")
        if summary["hint"]:
            say(f"hint: {summary['hint']}")
        say(f"objective {solution.objective:.6g}", VERBOSE)
        say(f"wrote {summary['output']}")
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
    quiet: QuietOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Execute the task by online MPC on the noisy arm; one run folder per repeat and a summary.json.

    Example: fittsctl mpc configs/reach.yaml --repeats 3 --seed 7 --out runs/reach-mpc
    """
    from fittsctl.control.mpc import check_mpc_task
    from fittsctl.runs.stages import run_mpc

    set_verbosity(quiet, verbose)
    overrides = list(set_ or [])
    overrides += [f"mpc.seed={seed}"] if seed is not None else []
    overrides += [f"mpc.repeats={repeats}"] if repeats is not None else []
    config = load_task(task, model, overrides)
    set_formulation = any(text.partition("=")[0].strip() == "formulation" for text in overrides)
    check_mpc_task(config, "--set" if set_formulation else str(task))
    out_dir = out or default_out(task)
    if not json_output:
        sensing = config.sensing
        say(
            f"mpc {config.name}: target {list(config.target)} m, radius {config.radius} m, "
            f"{config.mpc.repeats} repeat(s), seed {config.mpc.seed}, t_iter {config.mpc.replan_interval} s"
            + (f", EKF on the hand sensed with std {sensing.position_std:g} m, {sensing.velocity_std:g} m/s and "
               f"delay {sensing.delay_s:g} s" if config.mpc.estimator == "ekf" else "")
        )
    with stdout_to_stderr(json_output):
        run = run_mpc(config, out_dir, force)
    if json_output:
        typer.echo(json.dumps(run.summary.to_json()))
    else:
        for entry in run.summary.per_repeat:
            say(
                f"repeat {entry.repeat}: {entry.status}, duration {entry.duration:.3f} s, "
                f"{entry.replans} replans, peak speed {entry.peak_speed:.2f} m/s"
                + (f"; true end point {'inside' if entry.true_end_inside else 'OUTSIDE'} the target, "
                   f"{entry.end_error * 1e3:.1f} mm from its centre"
                   + (f", end NEES {entry.end_nees:.2f}" if entry.end_nees is not None else "") if entry.estimator == "ekf" else "")
            )
            say(
                f"  first plan {entry.first_plan_iterations} iterations in {entry.first_plan_solve_time_s:.2f} s; "
                f"replan iterations {entry.replan_iterations}, {entry.failed_replans} failed", VERBOSE,
            )
        say(f"wrote {run.out_dir}/summary.json and {len(run.executions)} repeat folder(s)")
        _say_kept(run.out_dir, run.kept)
    if not run.reached:
        raise typer.Exit(EXIT_FAILURE)


@app.command()
@guarded
def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep YAML file (`fittsctl init` writes examples: fitts.yaml, fitts-quick.yaml).", show_default=False)],
    out: Annotated[Optional[Path], typer.Option("--out", help="Sweep folder.", show_default="runs/SWEEPNAME")] = None,
    workers: Annotated[
        Optional[int],
        typer.Option("--workers", help="Worker processes.", show_default="SLURM_CPUS_PER_TASK, else the usable CPUs"),
    ] = None,
    shard: Annotated[
        Optional[str],
        typer.Option(
            "--shard", metavar="I/N", help="Run only the trials with index % N == I, given as I/N.",
            show_default="from SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT, else 0/1",
        ),
    ] = None,
    list_trials: Annotated[bool, typer.Option("--list", help="Print the (shard's) trial ids and exit.")] = False,
    force: Annotated[
        bool,
        typer.Option("--force", help="Redo the shard's trials, complete or not, taking over a folder of a different sweep; refused while another process runs in the folder."),
    ] = False,
    set_: SetOption = None,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Also print a line per finished trial.")] = False,
) -> None:
    """Run a grid of tasks (plan and/or mpc) as resumable, shardable, parallel run folders.

    On a terminal a live bar shows the progress; in a log file (SLURM) plain lines do: when each worker has
    built its problem, then every 30 s or 10 % of the shard's trials, and at the end. Ctrl-C (exit 130) and
    SIGTERM (exit 143: SLURM's time limit or preemption) stop the workers and write index.csv; the same
    command resumes.

    Example: fittsctl sweep configs/fitts.yaml --out runs/fitts --workers 2
    """
    from fittsctl.runs.progress import SweepProgressView
    from fittsctl.runs.sweep import run_sweep
    from fittsctl.runs.trials import default_shard, default_workers, enumerate_trials, parse_shard, select_shard

    set_verbosity(quiet, verbose)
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
        label = f"{config.name} shard {chosen_shard[0]}/{chosen_shard[1]}"
        view = SweepProgressView(label, worker_count, stderr, quiet=quiet or json_output, verbose=verbose)
        with view, stdout_to_stderr(json_output):
            run = run_sweep(config, trials, out_dir, worker_count, chosen_shard, force, view.update)
    except KeyboardInterrupt as error:
        stopped, code = ("terminated (SIGTERM)", EXIT_TERMINATED) if was_terminated(error) else ("interrupted", EXIT_INTERRUPTED)
        raise fail(f"{stopped}: complete trials are kept; run the same command again to resume", code) from None
    summary = run.summary()
    if json_output:
        typer.echo(json.dumps(summary))
    else:
        say(
            f"{summary['selected']} trials in shard {summary['shard']} ({summary['trials']} in the sweep): "
            f"{summary['skipped_complete']} already complete, {summary['ran']} run, {summary['failed']} failed"
        )
        if summary["elsewhere"]:
            say(f"{summary['elsewhere']} trial(s) were being run or finished by another run over this folder")
        for error in summary["errors"]:
            stderr.print(f"error in {error['trial_id']}: {error['error']}")
        _say_kept(run.out_dir, run.kept)
        say(f"results: {summary['out']}/trials/, index {summary['index']}")
    if run.failed:
        raise typer.Exit(EXIT_FAILURE)


def _say_kept(folder: Path, kept: list[str]) -> None:
    """Name what ``--force`` left in place because fittsctl did not write it."""
    if kept:
        shown = ", ".join(kept[:5]) + (f" and {len(kept) - 5} more" if len(kept) > 5 else "")
        say(f"kept in {folder} (not written by fittsctl): {shown}")


def _point(values) -> str:
    return "(" + ", ".join(f"{value:.3f}" for value in values) + ")"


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
        str,
        typer.Option(
            "--id-formula", metavar=ID_FORMULA_METAVAR, autocompletion=_id_formulas,
            help="fitts: log2(2A/W); shannon: log2(A/W+1); paper-code: log2(A/(2r)), the paper's MATLAB code's; effective: log2(A_e/W_e+1), W_e = 4.133 SD of the end points.",
        ),
    ] = "fitts",
    mode: Annotated[
        ModeChoice,
        typer.Option(
            "--mode",
            help="Which runs to fit: plan (open-loop plans), plan-feedback (plans of formulation feedback), mpc (on the true state), mpc-ekf (MPC with mpc.estimator ekf), or all.",
        ),
    ] = "all",
    min_id: MinIdOption = 0.0,
    max_duration: MaxDurationOption = None,
    planning: Annotated[
        Literal["selected", "mean", "best"],
        typer.Option(
            "--planning",
            help="A plan's MD when it has /starts (planning.starts > 1): selected (the plan reported), mean (over the converged starts) or best (the least-cost converged start).",
        ),
    ] = "selected",
    mpc_success: Annotated[
        Literal["stop", "true"],
        typer.Option(
            "--mpc-success",
            help="Which MPC repeats are used: stop (reached by the stop test, on the estimate with an EKF) or true (reached and the true end point inside the target).",
        ),
    ] = "stop",
    json_output: JsonOption = False,
    out: Annotated[Optional[Path], typer.Option("--out", help="Write the JSON report to this file (- for standard output).")] = None,
    csv_path: Annotated[
        Optional[Path],
        typer.Option("--csv", help="Write the per-trial table (trial_id, units in the column names) to this CSV file (- for standard output)."),
    ] = None,
    allow_duplicates: AllowDuplicatesOption = False,
    quiet: QuietOption = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Also list every skipped trial and why.")] = False,
) -> None:
    """Fit Fitts' law MD = a + b ID, apart for trials whose accuracy bound is active and inactive, Welford's
    two-part model, the throughput and the paper's kinematic metrics over run folders (no solving); for
    plans with random starts, their planning variability against ID and radius.

    Example: fittsctl fit runs/fitts --id-formula shannon --csv runs/fitts/fit-trials.csv
    """
    from fittsctl.analysis.fitting import MODES, FitOptions, fit_records, r2_text, read_records
    from fittsctl.runs.outputs import check_not_input, csv_text, is_standard_output, write_text_atomic

    planning_labels = {
        "starts_at_best_fraction": "starts at best optimum", "optima": "distinct optima",
        "duration_std_over_starts_s": "MD std (s)", "duration_mean_over_starts_s": "MD mean (s)",
    }
    set_verbosity(quiet, verbose)
    id_formula = choice_value("--id-formula", id_formula, get_args(IdFormulaChoice))
    modes = MODES if mode == "all" else (mode,)
    options = FitOptions(id_formula, min_id, max_duration, modes, planning, mpc_success)
    to_stdout = [name for name, path in (("--out", out), ("--csv", csv_path)) if path is not None and is_standard_output(path)]
    if len(to_stdout) + json_output > 1:
        raise fail(f"{' and '.join(to_stdout + ['--json'] * json_output)} would each write to standard output; choose one")
    for option, path in (("--out", out), ("--csv", csv_path)):
        if path is not None:
            check_not_input(path, paths, option)
    records = read_records(paths, modes, allow_duplicates=allow_duplicates)
    if not records:
        raise fail(f"no {' or '.join(modes)} runs found under {', '.join(map(str, paths))}")
    report = fit_records(records, options)
    document = report.to_json()

    table = Table(
        title=f"Fitts' law MD = a + b ID, ID = {document['id_expression']}; then the trials whose accuracy bound is "
        f"active (position usage >= {document['active_usage']}) and inactive"
    )
    for column in ("mode", "trials", "skipped", "bound active", "a (s)", "b (s/bit)", "R^2", "paper a, b, R^2", "in human range a, b"):
        table.add_column(column)
    subsets = {"all": document["fits"]} | {
        state: {name: entry[state] for name, entry in document["fits_by_bound"].items()} for state in ("active", "inactive")
    }
    for name in document["fits"]:
        for subset, fits in subsets.items():
            entry = fits[name]
            label = name if subset == "all" else f"  {subset}"
            active = str(entry["n_bound_active"]) if subset == "all" else ""
            if "error" in entry:
                table.add_row(label, str(entry["n_trials"]), str(entry["n_skipped"]), active, entry["error"], "", "", "", "")
                continue
            paper = entry["paper"]
            r2 = r2_text(entry["r2"], entry["distinct_ids"])
            table.add_row(
                label, str(entry["n_trials"]), str(entry["n_skipped"]), active,
                f"{entry['a']:.3f} ± {_number(entry['a_stderr'])}", f"{entry['b']:.3f} ± {_number(entry['b_stderr'])}",
                r2, f"{paper['a']}, {paper['b']}, {paper['r2']}" if subset == "all" and paper else "",
                f"{entry['in_human_range']['a']}, {entry['in_human_range']['b']}",
            )
    two_part = Table(title="two-part model MD = a + b_A log2(A) - b_W log2(W); throughput TP = ID_e / MD")
    for column in ("mode", "n", "a (s)", "b_A (s/bit)", "b_W (s/bit)", "R^2", "b_A != b_W (2 SE)", "TP (bits/s)"):
        two_part.add_column(column)
    for name, fit_entry in document["two_part"].items():
        throughput = document["throughput"][name]
        tp = f"{throughput['mean']:.2f} ± {throughput['std']:.2f} (n {throughput['n']})" if throughput else "-"
        if "error" in fit_entry:
            two_part.add_row(name, "", fit_entry["error"], "", "", "", "", tp)
            continue
        two_part.add_row(
            name, str(fit_entry["n"]), f"{fit_entry['a']:.3f} ± {fit_entry['a_stderr']:.3f}",
            f"{fit_entry['b_A']:.3f} ± {fit_entry['b_A_stderr']:.3f}", f"{fit_entry['b_W']:.3f} ± {fit_entry['b_W_stderr']:.3f}",
            f"{fit_entry['r2']:.3f}", str(fit_entry["slopes_differ"]), tp,
        )
    kinematics = Table(
        title=f"kinematics (mean over used trials; MPC repeats used: {document['options']['mpc_success']}); "
        "MPC: fraction of all repeats reached and truly inside, end error over the used repeats"
    )
    for column in ("mode", "MD (s)", "V_max (m/s)", "T_max (normalized)", "t_delay (paper; human ~0.08)", "truly inside", "end error (m)"):
        kinematics.add_column(column)
    for name, metrics in document["metrics"].items():
        paper_delay = document["reference"]["paper_t_delay"].get(name)
        kinematics.add_row(
            name,
            _number((metrics["duration_s"] or {}).get("mean")),
            _number((metrics["peak_speed_m_s"] or {}).get("mean")),
            _number((metrics["peak_time_normalized"] or {}).get("mean")),
            _number(metrics["t_delay"]) + (f" ({paper_delay})" if paper_delay is not None else ""),
            _number(metrics.get("true_inside_fraction"), 2),
            _number((metrics.get("end_error_m") or {}).get("mean"), 4),
        )
    variability = Table(
        title=f"planning variability over the starts (mean over used trials with /starts; MD = {document['planning']}): "
        "slope (r) against ID, mean slope against the radius at fixed distance"
    )
    for column in ("mode", "statistic", "n", "mean", "per bit (r)", "per m (distances)"):
        variability.add_column(column)
    for name, entry in document["fits"].items():
        for statistic, label in planning_labels.items():
            values = entry.get("planning", {}).get(statistic)
            if values is None:
                continue
            against_id, against_radius = values["against_id"], values["against_radius"]
            variability.add_row(
                name, label, str(values["n_trials"]), _number(values["mean"]),
                f"{_number(against_id['slope_per_bit'])} ({_number(against_id['r'], 2)})",
                f"{_number(against_radius['mean_slope_per_m'])} ({len(against_radius['by_distance'])})",
            )
    if _verbosity >= NORMAL:
        print_tables(stderr, table, two_part, kinematics, *([variability] if variability.row_count else []))
    for warning in document["warnings"]:
        say(f"warning: {warning}")
    for skipped in document["skipped"]:
        where = f"{skipped['sweep']}/{skipped['path']}" if skipped["sweep"] else skipped["path"]
        say(f"skipped {skipped['mode']} {where}: {skipped['reason']}", VERBOSE)
    if document["skipped"] and _verbosity == NORMAL:
        say(f"{len(document['skipped'])} trial(s) skipped (-v lists them; the JSON report has them all)")
    for name, verdict in document["verdict"].items():
        say(f"{name}: {verdict['text']}")

    text = json.dumps(document, indent=2) + "\n"
    if out is not None:
        write_text_atomic(out, text, streams=True)
    if csv_path is not None:
        write_text_atomic(csv_path, csv_text(list(report.rows[0]), report.rows), streams=True)
    if json_output:
        typer.echo(json.dumps(document))
    if report.errors:
        for name, message in report.errors.items():
            stderr.print(f"fittsctl: cannot fit {name}: {message}")
        raise typer.Exit(EXIT_FAILURE)


PlotKindChoice = Literal["fitts", "two-part", "velocity", "starts", "activations", "feedback", "trajectory", "states", "estimation", "check-noise", "all"]
PlotKind = enum.Enum("PlotKind", {name: name for name in get_args(PlotKindChoice)}, type=str)
"""The figure kinds as an enum, for the repeatable ``--kind`` of plot (Typer takes no list of Literals)."""
FigureFormatChoice = Literal["png", "pdf", "svg"]
FigureStyleChoice = Literal["paper", "notebook"]
ColorByChoice = Literal["distance", "radius", "mode"]


@app.command()
@guarded
def plot(
    paths: RunPathsArgument,
    kind: Annotated[
        Optional[list[PlotKind]],
        typer.Option("--kind", help="Figure to draw (repeatable); all: every kind that applies.", show_default="all"),
    ] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Folder for the figures.", show_default="PATH/figures")] = None,
    file_format: Annotated[FigureFormatChoice, typer.Option("--format", help="File format of the figures.")] = "png",
    dpi: Annotated[int, typer.Option("--dpi", help="Resolution of raster output, 10 to 1200.")] = 150,
    style: Annotated[
        FigureStyleChoice,
        typer.Option("--style", help="paper: journal column widths, 8 pt text, thin lines, no figure title; notebook: larger, with grids and titles."),
    ] = "paper",
    figsize: Annotated[
        Optional[str],
        typer.Option(
            "--figsize", metavar="W,H", help="Size of every figure as W,H in inches, each 1 to 20.", show_default="the style's size per kind"
        ),
    ] = None,
    title: Annotated[
        Optional[str], typer.Option("--title", help="Title of every figure.", show_default="none in paper style, the task in words in notebook style")
    ] = None,
    id_formula: Annotated[
        str, typer.Option("--id-formula", metavar=ID_FORMULA_METAVAR, autocompletion=_id_formulas,
                          help="ID formula of the fitts figure (as for fit).")
    ] = "fitts",
    min_id: MinIdOption = 0.0,
    max_duration: MaxDurationOption = None,
    allow_duplicates: AllowDuplicatesOption = False,
    color_by: Annotated[
        str,
        typer.Option("--color-by", metavar="distance | radius | mode | KEY", autocompletion=_color_by_choices,
                     help="Colour of the fitts figure's points: distance (marker by radius) or radius, one panel per mode; "
                          "mode: all modes in one panel; or a numeric task key such as a grid key (model.skeleton.m2), "
                          "coloured as the distance."),
    ] = "distance",
) -> None:
    """Draw the paper's figures from run folders (headless); prints the files written, one per line.

    Example: fittsctl plot runs/fitts --kind fitts --kind two-part --color-by distance --style paper --format pdf
    """
    from fittsctl.analysis.fitting import FitOptions
    from fittsctl.report.plot_style import FigureStyle, parse_figsize
    from fittsctl.report.plotting import DPI_RANGE, plot_runs

    id_formula = choice_value("--id-formula", id_formula, get_args(IdFormulaChoice))
    if not DPI_RANGE[0] <= dpi <= DPI_RANGE[1]:
        raise fail(f"--dpi: {dpi} is out of range ({DPI_RANGE[0]} to {DPI_RANGE[1]})")
    figure_style = FigureStyle(style, parse_figsize(figsize) if figsize is not None else None)
    kinds = [name.value for name in kind] if kind else ["all"]
    out_dir = out or ((paths[0] if paths[0].is_dir() else paths[0].parent) / "figures")
    try:
        written = plot_runs(
            paths, kinds, out_dir, file_format, dpi, FitOptions(id_formula, min_id, max_duration), figure_style, title,
            allow_duplicates, color_by,
        )
    except OSError as error:
        raise fail(f"--out: cannot create or write {out_dir}: {error.strerror}") from None
    for path in written:
        typer.echo(str(path))


@app.command()
@guarded
def animate(
    run: Annotated[
        Path, typer.Argument(help="A plan run folder, an MPC run folder (its repeats overlaid) or one repeat folder.", show_default=False)
    ],
    out: Annotated[
        Optional[Path], typer.Option("--out", help="The animation: a .gif, or an .mp4 with ffmpeg on PATH.", show_default="RUN/animation.gif")
    ] = None,
    speed: Annotated[
        float, typer.Option("--speed", help="Playback speed, 0.01 to 10: 1 is real time, 0.25 four times slower (a reach lasts a fraction of a second).")
    ] = 0.25,
    fps: Annotated[int, typer.Option("--fps", help="Frames per second of playback, 1 to 50.")] = 25,
) -> None:
    """Animate a run: the arm as a stick figure, the target, the hand path and the planned 95 % ellipses.

    Example: fittsctl animate runs/reach-mpc --speed 1 --out reach-real-time.gif
    """
    from fittsctl.report.animation import animate_run

    result = animate_run(run, out, speed, fps)
    say(f"{result.frames} frames: {result.movement_s:.3f} s of movement in {result.playback_s:.2f} s of playback "
        f"(the last frame held), written in {result.write_s:.1f} s")
    typer.echo(str(result.path))


@app.command()
@guarded
def show(
    path: Annotated[
        Path, typer.Argument(help="A run folder or result.h5, an MPC run folder, or a sweep folder.", show_default=False)
    ],
    json_output: Annotated[bool, typer.Option("--json", help="Print one JSON document on stdout instead of tables.")] = False,
) -> None:
    """Summarize a run (task, outcome, timings, peak speed, bound usage, check-noise), an MPC run (its
    summary.json) or a sweep (trials by state and mode, failures, the stored fit), reading only.

    Example: fittsctl show runs/fitts
    """
    from fittsctl.analysis.overview import overview, render

    document = overview(path)
    if json_output:
        typer.echo(json.dumps(document))
    else:
        print_tables(Console(highlight=False, markup=False, soft_wrap=True), *render(document))


ExportFormatChoice = Literal["netcdf", "csv"]


@app.command()
@guarded
def export(
    sweep_folder: Annotated[Path, typer.Argument(help="A sweep folder (holding sweep.yaml).", show_default=False)],
    to: Annotated[
        ExportFormatChoice,
        typer.Option("--to", help="netcdf: the whole tidy dataset (h5netcdf); csv: its per-run scalars, one row per run.", show_default=False),
    ],
    file: Annotated[
        Path, typer.Argument(help="The file to write (atomically; replaced if it exists), or - for standard output.", show_default=False)
    ],
) -> None:
    """Write a sweep's tidy dataset (one row per plan or MPC repeat) to a netCDF or CSV file; prints the file.

    Example: fittsctl export runs/fitts --to netcdf runs/fitts/fitts.nc
    """
    from fittsctl.analysis.dataset import export_sweep
    from fittsctl.runs.outputs import is_standard_output

    dataset = export_sweep(sweep_folder, to, file)
    absent = len(json.loads(dataset.attrs["absent_trials"]))
    where = "standard output" if is_standard_output(file) else file
    say(f"{dataset.sizes['trial']} rows written to {where} ({dataset.attrs['trials_in_sweep']} trials in the sweep, {absent} absent)")
    if not is_standard_output(file):
        typer.echo(str(file))


@app.command()
@guarded
def models(json_output: JsonOption = False) -> None:
    """List the built-in models (the model YAML's kind): their joints, muscles, states and controls, as in the
    example model file of each (``fittsctl init`` writes them; a lab's own file may differ in its muscles).

    Example: fittsctl models
    """
    from fittsctl.cli.example_configs import example_models

    document = [
        {"kind": layout.kind, "file": name, "about": about, "joints": list(layout.joint_names),
         "muscles": list(layout.muscle_names), "states": list(layout.state_names), "controls": layout.control,
         "parameters": parameters}
        for name, layout, about, parameters in example_models()
    ]
    if json_output:
        typer.echo(json.dumps(document))
        return
    for model in document:
        typer.echo(f"{model['kind']}  ({model['file']}): {model['about']}")
        typer.echo(f"    {len(model['joints'])} joints: {', '.join(model['joints'])}")
        typer.echo(f"    {len(model['muscles'])} muscles ({model['controls']} controls): {', '.join(model['muscles'])}")
        typer.echo(f"    {len(model['states'])} states: {', '.join(model['states'])}")
        typer.echo(f"    {model['parameters']} parameters (the model file's numbers; each sweepable as model.KEY)")
    typer.echo("casadi: your own arm as a folder of saved CasADi functions (docs/MODELS.md); fittsctl model check DIR checks one")


@app.command("check-noise")
@guarded
def check_noise(
    run: Annotated[Path, typer.Argument(help="A plan run folder (or its result.h5).", show_default=False)],
    samples: Annotated[int, typer.Option("--samples", help="Monte Carlo executions.")] = 1000,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the Monte Carlo draws.")] = 0,
    json_output: JsonOption = False,
    quiet: QuietOption = False,
) -> None:
    """Monte Carlo check of the propagated covariance of a plan; stores /check_noise in its result.h5.

    Example: fittsctl check-noise runs/reach-r2 --samples 2000
    """
    from fittsctl.analysis.noise_check import check_noise as run_check, store_noise_check

    set_verbosity(quiet, False)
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
        closed_loop = summary["formulation"] == "feedback"
        clipped = f"; commands clipped to [0, 1] {summary['clipped_command_fraction']:.2%}" if closed_loop else ""
        say(
            f"{samples} {'closed-loop ' if closed_loop else ''}executions: end-point std x {empirical[0] * 1e3:.2f} mm "
            f"(predicted {predicted[0] * 1e3:.2f}, "
            f"{_percent(error[0])}), y {empirical[1] * 1e3:.2f} mm (predicted {predicted[1] * 1e3:.2f}, {_percent(error[1])}); "
            f"inside the target circle {summary['inside_target_fraction']:.1%}; "
            f"largest state std error along the plan {_percent(summary['max_state_std_relative_error'], signed=False)}"
            f"{clipped}"
        )
        say(f"stored /check_noise in {folder / 'result.h5'}")


@app.command()
@guarded
def init(
    folder: Annotated[Path, typer.Argument(help="Folder for the example configs (created if needed).")] = Path("configs"),
    force: Annotated[bool, typer.Option("--force", help="Overwrite example configs already there.")] = False,
) -> None:
    """Write the example configs (the arm model, an example reach and the Fitts sweeps) into a folder.

    Example: fittsctl init my-study && fittsctl plan my-study/reach.yaml
    """
    from fittsctl.cli.example_configs import write_example_configs

    for path in write_example_configs(folder, force):
        typer.echo(str(path))


@app.command("config")
@guarded
def config_command(
    file: Annotated[
        Optional[Path], typer.Argument(help="A task or sweep YAML file (told apart by its keys).", show_default=False)
    ] = None,
    model: ModelOption = None,
    set_: SetOption = None,
    keys: Annotated[bool, typer.Option("--keys", help="List every config key instead: dotted name, type, default, unit.")] = False,
    json_output: Annotated[
        bool, typer.Option("--json", help="Print JSON instead of YAML: the resolved config, or with --keys one object per key.")
    ] = False,
) -> None:
    """Print the resolved, validated config of a task or sweep file as YAML (what a run folder's config.yaml
    holds: defaults filled in, the model file and --set applied), or list every config key.

    Example: fittsctl config configs/reach.yaml --set radius=0.02 --set solver.max_iter=500
    """
    from fittsctl.cli.config_reference import keys_json, keys_text
    from fittsctl.config import SweepConfig, load_config

    if keys:
        if file is not None or model is not None or set_:
            raise fail("--keys lists the keys of every config file: give it no FILE, --model or --set")
        typer.echo(json.dumps(keys_json()) if json_output else keys_text(), nl=json_output)
        return
    if file is None:
        raise fail("give a task or sweep FILE, or --keys (see fittsctl config --help)")
    resolved = load_config(file, model, set_ or [])
    if isinstance(resolved, SweepConfig):
        from fittsctl.runs.trials import enumerate_trials

        enumerate_trials(resolved, file)  # every trial's task validated, as fittsctl sweep does first
    typer.echo(json.dumps(resolved.model_dump(mode="json")) if json_output else resolved.to_yaml(), nl=json_output)


@app.command()
@guarded
def reproduce(
    sweep_file: Annotated[Path, typer.Argument(help="The sweep to reproduce.")] = Path("configs/fitts.yaml"),
    task: Annotated[Path, typer.Option("--task", help="The example task for check-noise and the single-run figures.")] = Path("configs/reach.yaml"),
    out: Annotated[Path, typer.Option("--out", help="Folder for all the runs.")] = Path("runs/reproduce"),
    report: Annotated[Path, typer.Option("--report", help="The Markdown report to write (figures beside it in figures/).")] = Path("docs/REPRODUCTION.md"),
    workers: Annotated[Optional[int], typer.Option("--workers", help="Sweep worker processes.", show_default="as for sweep")] = None,
    samples: Annotated[int, typer.Option("--samples", help="Monte Carlo executions of check-noise.")] = 2000,
    width: Annotated[Path, typer.Option("--width", help="The width experiment's sweep (run into OUT/width).")] = Path("configs/fitts-width.yaml"),
    skip_width: Annotated[bool, typer.Option("--skip-width", help="Do not run the width experiment; the report says so.")] = False,
    feedback: Annotated[Path, typer.Option("--feedback", help="The sweep of open-loop and feedback plans (run into OUT/feedback).")] = Path("configs/fitts-feedback.yaml"),
    feedback_task: Annotated[Path, typer.Option("--feedback-task", help="The example reach planned both ways and checked in closed loop.")] = Path("configs/reach.yaml"),
    skip_feedback: Annotated[bool, typer.Option("--skip-feedback", help="Do not run the feedback experiment; the report says so.")] = False,
    planning: Annotated[Path, typer.Option("--planning", help="The multi-start sweep of planning variability (run into OUT/planning).")] = Path("configs/fitts-planning.yaml"),
    skip_planning: Annotated[bool, typer.Option("--skip-planning", help="Do not run the planning-variability experiment; the report says so.")] = False,
    sensing: Annotated[Path, typer.Option("--sensing", help="The sweep of MPC with sensing and an EKF (run into OUT/sensing at each delay and with the true state).")] = Path("configs/fitts-sensing.yaml"),
    sensing_task: Annotated[Path, typer.Option("--sensing-task", help="The example reach executed by MPC with sensing.")] = Path("configs/reach-sensing.yaml"),
    skip_sensing: Annotated[bool, typer.Option("--skip-sensing", help="Do not run the sensing experiment; the report says so.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Run the whole experiment, the width, feedback, planning-variability and sensing experiments, the checks and the figures, and write the reproduction report.

    Example: fittsctl reproduce configs/fitts.yaml --task configs/reach.yaml --width configs/fitts-width.yaml --out runs/reproduce
    """
    from fittsctl.report.reproduction import reproduce as run_reproduction
    from fittsctl.runs.trials import default_workers

    set_verbosity(quiet, False)
    try:
        result = run_reproduction(
            sweep_file, task, out, report, default_workers() if workers is None else workers, samples,
            width_file=None if skip_width else width, feedback_file=None if skip_feedback else feedback,
            feedback_task_file=feedback_task, planning_file=None if skip_planning else planning,
            sensing_file=None if skip_sensing else sensing, sensing_task_file=sensing_task,
        )
    except OSError as error:
        raise fail(f"cannot write {error.filename or report}: {error.strerror}") from None
    for name, seconds, note in result.stage_times:
        say(f"{name}: {seconds:.1f} s ({note})")
    typer.echo(str(report))


cache_app = _Typer(
    help="Show or empty the cache of compiled NLP functions ($FITTSCTL_CACHE_DIR, else ~/.cache/fittsctl).\n\n"
         "Example: fittsctl cache info",
    no_args_is_help=True,
)
app.add_typer(cache_app, name="cache")


@cache_app.command("info")
@guarded
def cache_info(json_output: JsonOption = False) -> None:
    """Show the cache folder, the C compiler and its flags, and the compiled libraries: what each is for
    (formulation, N, model, Hessian, flags, created) and its size.

    Example: fittsctl cache info
    """
    from fittsctl.ocp.compilation import cache_contents, compiler, compiler_flags, library_info

    contents = cache_contents()
    document = {
        "folder": str(contents.folder),
        "compiler": compiler(),
        "flags": compiler_flags(),
        "libraries": [library_info(library) for library in contents.libraries if library.exists()],
        "total_bytes": contents.size_bytes,
    }
    if json_output:
        typer.echo(json.dumps(document))
        return
    typer.echo(f"cache folder: {document['folder']}")
    found = " ".join(document["compiler"] + document["flags"]) if document["compiler"] else "none found (the NLP runs in the virtual machine)"
    typer.echo(f"C compiler: {found}")
    for library in document["libraries"]:
        typer.echo(f"  {library['name']}  {library['bytes'] / 1e6:.1f} MB")
        typer.echo(f"      {library['about']}")
    typer.echo(f"{len(document['libraries'])} libraries, {contents.size_bytes / 1e6:.1f} MB")


@cache_app.command("clear")
@guarded
def cache_clear() -> None:
    """Remove the compiled libraries fittsctl recorded as its own (they are compiled again when next needed);
    any other file in the cache folder stays, and is listed.

    Example: fittsctl cache clear
    """
    from fittsctl.ocp.compilation import clear_cache

    cleared = clear_cache()
    typer.echo(f"removed {cleared.removed} libraries from {cleared.folder}")
    if cleared.left:
        names = [name if name.isprintable() else ascii(name) for name in cleared.left]
        shown = ", ".join(names[:5]) + (" ..." if len(names) > 5 else "")
        typer.echo(f"left {len(names)} file{'s' if len(names) != 1 else ''} fittsctl did not write: {shown}")


model_app = _Typer(
    help="Check a model of your own: a folder of saved CasADi functions with its model.yaml (docs/MODELS.md).\n\n"
         "Example: fittsctl model check my-arm/",
    no_args_is_help=True,
)
app.add_typer(model_app, name="model")


@model_app.command("check")
@guarded
def model_check(
    model: Annotated[Path, typer.Argument(help="A model folder (its model.yaml) or a model YAML of any kind.", show_default=False)],
    json_output: JsonOption = False,
) -> None:
    """Load a model and report its sizes and names, whether its dynamics are finite and hold the middle of its
    joint range at rest with commands in [0.001, 1], what each muscle does there (the joint accelerations per
    unit command), its hand at q = 0, and what will not work with it. A folder that cannot be used (a missing
    function, wrong sizes, free symbols, a file this CasADi cannot read) exits 2 naming the file; a model that
    loads but fails a check exits 3.

    Example: fittsctl model check my-arm/
    """
    from fittsctl.analysis.model_check import inspect_model
    from fittsctl.config import load_model

    config = load_model(model)
    report = inspect_model(config)
    layout = config.layout
    if json_output:
        typer.echo(json.dumps({
            "kind": layout.kind, **report.layout_text, "parameters": report.parameters, "posture_rad": list(report.posture_rad),
            "finite": report.finite, "rest_solved": report.rest_solved, "rest_commands": list(report.rest_commands),
            "acceleration_per_command": report.acceleration_per_command.tolist(), "hand_at_zero_m": list(report.hand_at_zero_m),
            "limits": report.limits, "problems": report.problems,
        }))
    else:
        typer.echo(f"{layout.kind} model: {report.parameters} parameters")
        for key, text in report.layout_text.items():
            typer.echo(f"  {key}: {text}")
        posture = ", ".join(f"{angle:.4g}" for angle in report.posture_rad)
        typer.echo(f"  at rest at the middle of the joint range ({posture} rad): f finite: {'yes' if report.finite else 'NO'}; "
                   f"held at rest: {'yes' if report.rest_solved else 'NO'}")
        typer.echo(f"  joint accelerations per unit command there (rad/s^2; {', '.join(layout.joint_names)}):")
        for name, row in zip(layout.muscle_names, report.acceleration_per_command):
            typer.echo(f"    {name}: " + ", ".join(f"{value:+.4g}" for value in row))
        typer.echo(f"  hand at q = 0: ({report.hand_at_zero_m[0]:.4g}, {report.hand_at_zero_m[1]:.4g}) m")
        for limit in report.limits:
            typer.echo(f"  limit: {limit}")
        for problem in report.problems:
            typer.echo(f"  problem: {problem}")
    if report.problems:
        raise typer.Exit(3)


@model_app.command("import-biomod")
@guarded
def model_import_biomod(
    biomod: Annotated[Path, typer.Argument(help="A biorbd model file (.bioMod) of a planar arm with muscles.", show_default=False)],
    hand_marker: Annotated[str, typer.Option("--hand-marker", help="The marker of the file that is the hand.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", help="The model folder to write (its model.yaml and functions).", show_default=False)],
    control: Annotated[Literal["activation", "excitation"], typer.Option(
        "--control", help="The controls: the muscles' activations, or excitations through biorbd's activation dynamics.")] = "activation",
    joint_damping: Annotated[Optional[float], typer.Option("--joint-damping", help="Viscous joint damping (N m s/rad) added to the "
                                                           "torques, a parameter of the folder; none by default.", show_default=False)] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing folder.")] = False,
) -> None:
    """Write a model folder (docs/MODELS.md) from a .bioMod: biorbd's own muscle torques and forward dynamics, the
    hand at a marker, the joint ranges and muscle names of the file, expanded to SX and saved as CasADi functions
    with their model.yaml, usable as --model DIR/model.yaml. Needs the biorbd extra (pip install "fittsctl[biorbd]");
    without it, exit 2 saying so. Prints the model.yaml's path.

    Example: fittsctl model import-biomod examples/models/arm2d.bioMod --hand-marker hand --out arm2d
    """
    import yaml

    from fittsctl.config import load_model
    from fittsctl.model_folder import ROLES, file_sha256
    from fittsctl.models.biomod import import_biomod
    from fittsctl.runs.outputs import check_not_input, write_folder_atomic

    check_not_input(out, [biomod], "--out")
    imported = import_biomod(biomod, hand_marker, control, joint_damping)
    written = {"model.yaml", *imported.functions}
    if out.is_dir() and force and not {entry.name for entry in out.iterdir()} <= written:
        others = sorted(entry.name for entry in out.iterdir() if entry.name not in written)
        raise ConfigError("--out", f"{out} holds files an import does not write ({', '.join(others[:5])}); --force replaces only a model folder")

    def write(folder: Path) -> None:
        for name, function in imported.functions.items():
            function.save(str(folder / name))
        files = imported.model["functions"]
        digests = {role: file_sha256(folder / files[role]) for role in ROLES if files.get(role)}
        (folder / "model.yaml").write_text(yaml.safe_dump({**imported.model, "function_sha256": digests}, sort_keys=False), encoding="utf-8")
        load_model(folder)  # what fittsctl will read of it, before it replaces anything

    write_folder_atomic(out, write, force)
    typer.echo(str(out / "model.yaml"))
