"""fittsctl: stochastic optimal control of a muscle-driven arm and the Fitts' law speed-accuracy trade-off.

The notebook API (imported on first use, so that ``import fittsctl`` stays fast):

- ``load_task(path)``: a task YAML file as a validated :class:`fittsctl.config.TaskConfig`;
  ``task.with_changes(radius=0.02)`` is a changed copy, validated like the YAML.
- ``solve_plan(task)``, ``solve_mpc(task)``: solve in memory, without writing a folder.
- ``run_sweep_file(path, out_dir)``: a whole sweep, as ``fittsctl sweep`` runs it.
- ``load_run(path)``, ``load_sweep(path, mode=None)``: run and sweep folders as ``xarray.Dataset``;
  ``per_trial(dataset).to_dataframe()`` is the table of scalars, one row per run.
- ``fit_runs(paths)``, ``plot_runs(paths, kinds, out_dir)``: ``fittsctl fit`` and ``fittsctl plot``.
"""

from __future__ import annotations

import importlib

__version__ = "0.2.0.dev0"

_EXPORTS = {
    "load_task": "fittsctl.config",
    "solve_plan": "fittsctl.ocp.plan",
    "solve_mpc": "fittsctl.control.mpc",
    "load_run": "fittsctl.analysis.dataset",
    "load_sweep": "fittsctl.analysis.dataset",
    "per_trial": "fittsctl.analysis.dataset",
    "run_sweep_file": "fittsctl.runs.sweep",
    "fit_runs": "fittsctl.analysis.fitting",
    "plot_runs": "fittsctl.report.plotting",
}
__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'fittsctl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
