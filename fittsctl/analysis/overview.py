"""What ``fittsctl show`` reports about a path: a run, an MPC run or a sweep, as one JSON-able document
and as compact tables.

- A run (a plan, or one MPC repeat): the task, the outcome, timings, kinematics, IDs and end-point bound
  usage (the row of :func:`fittsctl.analysis.dataset.load_run`), the starts of multi-start planning and their
  distinct optima if it has ``/starts``, and the stored check-noise result, if any; an MPC repeat also its
  estimator, its true end point (inside the target, its error) and, with ``mpc.estimator: ekf``, the sensing
  settings and the end NEES.
- An MPC run folder: the figures of its ``summary.json`` (with the true success fraction and the end error).
- A sweep folder: its trials counted by the states of ``index.csv`` (``complete``, ``error``, ``missing``,
  ``corrupt``; computed from the run folders by the same function that writes the index), by mode (as the
  fit names them: a plan of formulation feedback is ``plan-feedback``, MPC with an EKF ``mpc-ekf``) and success, the failures with their reasons, and the fit of ``SWEEP/fit.json`` if it exists.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
from rich.console import RenderableType
from rich.table import Table
from rich.text import Text

from fittsctl.analysis.dataset import SCALARS, load_run, read_sweep_trials
from fittsctl.analysis.fitting import MODES, fit_mode
from fittsctl.errors import RunFormatError
from fittsctl.runs.storage import (
    REPEAT_PREFIX,
    RESULT_FILE,
    SUMMARY_FILE,
    MpcSummary,
    Starts,
    read_run,
)
from fittsctl.runs.sweep import SWEEP_FILE, index_row

FIT_FILE = "fit.json"
"""The fit a sweep may hold (``fittsctl fit SWEEP --out SWEEP/fit.json``)."""
STATES = ("complete", "error", "missing", "corrupt")
CHECK_NOISE_KEYS = (
    "samples", "seed", "predicted_endpoint_std", "empirical_endpoint_std", "relative_error",
    "inside_target_fraction", "max_state_std_relative_error", "formulation", "clipped_command_fraction",
)
CHECK_NOISE_UNITS = {"predicted_endpoint_std": "m", "empirical_endpoint_std": "m"}
"""Units shown beside the check-noise rows that have them (the rest are counts and fractions)."""


def overview(path: Path) -> dict:
    """The document ``fittsctl show`` prints for ``path``: ``kind`` is ``run``, ``mpc`` or ``sweep``.
    A path that is none of them raises :class:`RunFormatError`."""
    path = Path(path)
    if not path.exists():
        raise RunFormatError(f"{path}: no such file or folder")
    if path.is_file():
        return run_overview(path)
    if (path / SWEEP_FILE).is_file():
        return sweep_overview(path)
    if (path / SUMMARY_FILE).is_file():
        return mpc_overview(path)
    if (path / RESULT_FILE).is_file():
        return run_overview(path)
    if any(entry.name.startswith(REPEAT_PREFIX) for entry in path.iterdir()):
        raise RunFormatError(f"{path}: an incomplete MPC run (repeat folders but no {SUMMARY_FILE})")
    raise RunFormatError(f"{path}: not a fittsctl run, MPC or sweep folder (no {RESULT_FILE}, {SUMMARY_FILE} or {SWEEP_FILE})")


def _plain(value):
    """A number, array or text as JSON values: NaN and infinities become None."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def run_overview(path: Path) -> dict:
    """One run (a plan, or one MPC repeat): ``path`` is its folder or its ``result.h5``."""
    run = read_run(path)
    row = load_run(run.path).isel(trial=0)
    config = run.config
    scalars = {name: _plain(row[name].values) for name in SCALARS if name != "n_points"}
    check = run.check_noise
    return {
        "kind": "run",
        "path": str(run.path),
        "mode": fit_mode(run.mode, config.formulation, config.mpc.estimator),
        "task": {
            "name": config.name,
            "start_hand_m": _plain(run.trajectory.hand_position[0]),
            "target_m": list(config.target),
            "radius_m": config.radius,
            "distance_m": _plain(row["distance"].values),
            "velocity_accuracy_m_s": config.velocity_accuracy,
            "formulation": config.formulation,
            "nodes": config.intervals,
            "states": config.model.layout.n_states,
        },
        **scalars,
        "repeat": _plain(row["repeat"].values) if run.mode == "mpc" else None,
        "sensing": config.sensing.model_dump() if run.estimation is not None else None,
        "planning": _starts_overview(run.starts) if run.starts is not None else None,
        "check_noise": {key: _plain(check[key]) for key in CHECK_NOISE_KEYS if key in check} if check is not None else None,
    }


def _starts_overview(starts: Starts) -> dict:
    """Multi-start planning: the starts, how many converged, the selected one (-1: none converged) and per
    distinct optimum (0 the least-cost) its starts and the duration (s) and cost of its least-cost start."""
    per_optimum = []
    for optimum in range(int(np.max(starts.optimum, initial=-1)) + 1):
        members = np.flatnonzero(starts.optimum == optimum)
        best = members[np.argmin(starts.objective[members])]
        per_optimum.append({"optimum": optimum, "starts": len(members), "duration_s": float(starts.duration[best]),
                            "objective": float(starts.objective[best])})
    return {
        "starts": len(starts.duration), "converged": int(np.sum(starts.success)), "optima": len(per_optimum),
        "selected": starts.selected,
        "selected_optimum": int(starts.optimum[starts.selected]) if starts.selected >= 0 else None,
        "per_optimum": _plain(per_optimum),
    }


def mpc_overview(folder: Path) -> dict:
    """An MPC run folder: the figures of its ``summary.json``."""
    summary = MpcSummary.read(folder).to_json()
    summary.pop("output", None)
    return {"kind": "mpc", "path": str(folder), **_plain(summary)}


def sweep_overview(out_dir: Path) -> dict:
    """A sweep folder: its trials by state, mode and success, the failures, and the fit if stored."""
    sweep, trials = read_sweep_trials(out_dir)
    rows = [{**index_row(out_dir, trial), "mode": fit_mode(trial.mode, trial.task.formulation, trial.task.mpc.estimator)}
            for trial in trials]
    states = Counter(row["state"] for row in rows)
    by_mode = {}
    for mode in (mode for mode in MODES if any(row["mode"] == mode for row in rows)):
        mode_rows = [row for row in rows if row["mode"] == mode]
        complete = [row for row in mode_rows if row["state"] == "complete"]
        by_mode[mode] = {
            "trials": len(mode_rows),
            "complete": len(complete),
            "succeeded": sum(bool(row["success"]) for row in complete),
            "failed": sum(not row["success"] for row in complete),
        }
    failures = [
        {"trial_id": row["trial_id"], "mode": row["mode"], "state": row["state"], "reason": str(row.get("status", ""))}
        for row in rows
        if row["state"] in ("error", "corrupt") or (row["state"] == "complete" and not row["success"])
    ]
    return {
        "kind": "sweep",
        "path": str(out_dir),
        "name": sweep.name,
        "trials": len(trials),
        "grid": {key: len(values) for key, values in sweep.grid.items()},
        "states": {state: states.get(state, 0) for state in STATES},
        "modes": by_mode,
        "failures": failures,
        "fit": _stored_fit(out_dir / FIT_FILE),
    }


def _stored_fit(path: Path) -> dict | None:
    """a, b, R^2 per mode of a stored fit report; None without one; ``{"error"}`` if it cannot be read."""
    if not path.is_file():
        return None
    try:
        document = json.loads(path.read_text())
        fits = {}
        for mode, entry in document["fits"].items():
            if "error" in entry:
                fits[mode] = {"error": str(entry["error"]), "n_trials": entry.get("n_trials")}
            else:
                fits[mode] = {key: entry[key] for key in ("a", "b", "r2", "n_trials")}
        return {"id_formula": document.get("id_formula"), "fits": fits}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        return {"error": f"{path}: not a fittsctl fit report ({type(error).__name__})"}


# --- tables -------------------------------------------------------------------------------------


def _shown(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "0" if abs(value) < 1e-12 else f"{value:.{digits}g}"
    if isinstance(value, list):
        return "[" + ", ".join(_shown(item, digits) for item in value) + "]"
    return str(value)


def _pairs(title: str, pairs: list[tuple[str, object]]) -> Table:
    table = Table(title=Text(title), show_header=False, title_justify="left")
    table.add_column("what", style="bold")
    table.add_column("value", overflow="fold")
    for name, value in pairs:
        table.add_row(*_cells(name, _shown(value)))
    return table


def _cells(*texts: str) -> list[Text]:
    """Table cells as plain text: statuses and paths may hold ``[...]``, which is not markup."""
    return [Text(text) for text in texts]


def render(document: dict) -> list[RenderableType]:
    """The tables that show ``document`` (from :func:`overview`) to a person."""
    kind = document["kind"]
    if kind == "run":
        return _render_run(document)
    if kind == "mpc":
        return _render_mpc(document)
    return _render_sweep(document)


def _render_run(document: dict) -> list[RenderableType]:
    task = document["task"]
    title = f"{document['mode']} run" + (f" (repeat {document['repeat']})" if document["repeat"] is not None else "")
    pairs = [
        ("path", document["path"]), ("task", task["name"]), ("start hand (m)", task["start_hand_m"]), ("target (m)", task["target_m"]),
        ("radius (m)", task["radius_m"]), ("distance A (m)", task["distance_m"]), ("formulation", task["formulation"]),
        ("nodes N", task["nodes"]), ("success", document["success"]), ("status", document["status"]),
        ("duration (s)", document["duration_s"]), ("iterations", document["iterations"]),
        ("solve time (s)", document["solve_time_s"]), ("peak speed V_max (m/s)", document["peak_speed_m_s"]),
        ("T_max (normalized)", document["peak_time_normalized"]),
        ("ID fitts, shannon, paper-code (bits)", [document["id_fitts"], document["id_shannon"], document["id_paper_code"]]),
        ("position bound usage x, y", [document["position_bound_usage_x"], document["position_bound_usage_y"]]),
        ("velocity bound usage x, y", [document["velocity_bound_usage_x"], document["velocity_bound_usage_y"]]),
    ]
    if document["repeat"] is not None:
        pairs.append(("estimator", document["estimator"]))
        sensing = document["sensing"]
        if sensing is not None:
            pairs.append(("sensing std p (m), v (m/s), delay (s)",
                          [sensing["position_std"], sensing["velocity_std"], sensing["delay_s"]]))
        pairs += [("true end inside", document["true_end_inside"]), ("end error (mm)", _millimetres(document["end_error_m"]))]
        if sensing is not None:
            pairs.append((f"end NEES ({document['task']['states']} dof)", document["end_nees"]))
    tables: list[RenderableType] = [_pairs(title, pairs)]
    planning = document["planning"]
    if planning is not None:
        selected = ("none (no start converged)" if planning["selected"] < 0
                    else f"{planning['selected']} (optimum {planning['selected_optimum']})")
        tables.append(_pairs("multi-start planning", [
            ("starts S", planning["starts"]), ("converged", planning["converged"]), ("distinct optima", planning["optima"]),
            ("selected start", selected),
        ]))
        optima = Table(title="distinct optima (0 = least cost)", title_justify="left")
        for column in ("optimum", "starts", "duration (s)", "cost"):
            optima.add_column(column)
        for entry in planning["per_optimum"]:
            optima.add_row(*_cells(str(entry["optimum"]), str(entry["starts"]), _shown(entry["duration_s"]), _shown(entry["objective"])))
        tables.append(optima)
    check = document["check_noise"]
    if check is not None:
        rows = [(key.replace("_", " ") + (f" ({CHECK_NOISE_UNITS[key]})" if key in CHECK_NOISE_UNITS else ""), value)
                for key, value in check.items()]
        tables.append(_pairs("check-noise (Monte Carlo)", rows))
    return tables


def _millimetres(metres: float | None) -> float | None:
    return None if metres is None else 1000 * metres


def _statistic(entry: dict | None, scale: float = 1.0) -> str:
    """Mean ± std (n) of a summary statistic, its values times ``scale`` (1000: m shown in mm)."""
    if not entry:
        return "-"
    return f"{_shown(scale * entry['mean'])} ± {_shown(scale * entry['std'])} (n = {entry['n']})"


def _render_mpc(document: dict) -> list[RenderableType]:
    pairs = [
        ("path", document["path"]), ("task", document["task"]), ("seed", document["seed"]),
        ("reached", f"{document['reached']} of {document['repeats']} repeats"),
        ("duration (s)", _statistic(document["duration"])), ("peak speed (m/s)", _statistic(document["peak_speed"])),
        ("peak time (s)", _statistic(document["peak_speed_time_s"])),
        ("T_max (normalized)", _statistic(document["peak_speed_time_normalized"])),
        ("build time (s), warm", [document["build_time_s"], document["warm_build_time_s"]]),
        ("wall time (s)", document["wall_time_s"]),
        ("estimator", document["estimator"]),
        ("true success fraction", document["true_success_fraction"]),
        ("end error (mm), reached", _statistic(document["end_error"], 1000.0)),
    ]
    if document["estimator"] == "ekf":
        pairs.append(("end NEES (dof: the model's states)", _statistic(document["end_nees"])))
    repeats = Table(title="repeats", title_justify="left")
    for column in ("repeat", "reached", "status", "replans", "failed", "duration (s)", "V_max (m/s)", "T_max"):
        repeats.add_column(column)
    for entry in document["per_repeat"]:
        cells = _cells(
            str(entry["repeat"]), _shown(entry["reached"]), entry["status"], str(entry["replans"]), str(entry["failed_replans"]),
            _shown(entry["duration"]), _shown(entry["peak_speed"]), _shown(entry["peak_speed_time_normalized"]),
        )
        repeats.add_row(*cells)
    return [_pairs("mpc run", pairs), repeats]


SHOWN_FAILURES = 20


def _render_sweep(document: dict) -> list[RenderableType]:
    states = document["states"]
    grid = ", ".join(f"{key} ({count})" for key, count in document["grid"].items())
    head = _pairs(
        f"sweep {document['name']}",
        [("path", document["path"]), ("trials", document["trials"]), ("grid", grid)] + [(state, count) for state, count in states.items()],
    )
    modes = Table(title="by mode", title_justify="left")
    for column in ("mode", "trials", "complete", "succeeded", "failed"):
        modes.add_column(column)
    for mode, counts in document["modes"].items():
        modes.add_row(mode, *(str(counts[key]) for key in ("trials", "complete", "succeeded", "failed")))
    tables: list[RenderableType] = [head, modes]
    failures = document["failures"]
    if failures:
        shown = Table(title=f"failures ({len(failures)})", title_justify="left")
        shown.add_column("trial", no_wrap=True)
        shown.add_column("state")
        shown.add_column("reason", overflow="fold")
        for failure in failures[:SHOWN_FAILURES]:
            shown.add_row(*_cells(failure["trial_id"], failure["state"], failure["reason"]))
        if len(failures) > SHOWN_FAILURES:
            shown.add_row(*_cells(f"... and {len(failures) - SHOWN_FAILURES} more", "", "(--json lists all)"))
        tables.append(shown)
    fit = document["fit"]
    if fit is not None and "error" in fit:
        tables.append(_pairs("fit", [("fit.json", fit["error"])]))
    elif fit is not None:
        line = Table(title=Text(f"fit MD = a + b ID ({fit['id_formula']}), from {FIT_FILE}"), title_justify="left")
        for column in ("mode", "a (s)", "b (s/bit)", "R^2", "trials"):
            line.add_column(column)
        for mode, entry in fit["fits"].items():
            if "error" in entry:
                line.add_row(*_cells(mode, entry["error"], "", "", _shown(entry["n_trials"])))
            else:
                line.add_row(*_cells(mode, _shown(entry["a"]), _shown(entry["b"]), _shown(entry["r2"]), _shown(entry["n_trials"])))
        tables.append(line)
    return tables
