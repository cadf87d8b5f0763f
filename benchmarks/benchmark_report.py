"""What the benchmarks share: the machine, a printed table, the targets and `benchmarks/results/NAME.json`.

A benchmark script makes one :class:`BenchmarkReport`, adds its rows, figures and targets, and exits
with :meth:`BenchmarkReport.finish`: 0 when every target is met, 1 when one is missed.
"""

from __future__ import annotations

import json
import operator
import os
import platform
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import casadi

RESULTS = Path(__file__).resolve().parent / "results"
COMPARISONS = {"<=": operator.le, ">=": operator.ge, "==": operator.eq}


def machine() -> dict:
    """The machine the figures were measured on."""
    try:
        with open("/proc/cpuinfo") as handle:
            processor = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), None)
    except OSError:
        processor = None
    return {
        "machine": platform.machine(),
        "processor": processor,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
    }


class BenchmarkReport:
    """The figures of one benchmark run, printed as they come and written as JSON by :meth:`finish`."""

    def __init__(self, name: str, header: str, row_format: str):
        """``header`` is the table's first line, printed before the first row; ``row_format`` a
        :meth:`str.format` template of one row over the keywords of :meth:`row`."""
        self.name, self.header, self.row_format = name, header, row_format
        self.machine = machine()
        self.date = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.rows: list[dict] = []
        self.figures: dict[str, dict] = {}
        self.targets: dict[str, dict] = {}
        host = self.machine
        print(f"machine: {host['machine']} ({host['processor']}), {host['cpus']} CPUs, "
              f"Python {host['python']}, casadi {host['casadi']}")

    def row(self, **values) -> None:
        """One task's figures: a table line and an entry of ``rows``."""
        if not self.rows:
            print(self.header)
        self.rows.append(values)
        print(self.row_format.format(**values))

    def figure(self, name: str, value: float, unit: str) -> None:
        """One summary figure (printed by the script's summary lines)."""
        self.figures[name] = {"value": value, "unit": unit}

    def target(self, name: str, value: float, op: str, limit: float, unit: str) -> None:
        """A figure with its limit (``value op limit`` passes), printed as a ``target`` line."""
        passed = bool(COMPARISONS[op](value, limit))
        self.targets[name] = {"value": value, "op": op, "limit": limit, "unit": unit, "pass": passed}
        print(f"target {name}: {value:.4g} {unit} (limit {op} {limit:g}) {'PASS' if passed else 'FAIL'}")

    def finish(self) -> int:
        """Write ``benchmarks/results/NAME.json`` atomically; the exit code: 1 if a target was missed, else 0."""
        document = {
            "benchmark": self.name,
            "date": self.date,
            "arguments": sys.argv[1:],
            "machine": self.machine,
            "rows": self.rows,
            "figures": self.figures,
            "targets": self.targets,
        }
        RESULTS.mkdir(parents=True, exist_ok=True)
        path = RESULTS / f"{self.name}.json"
        descriptor, temporary = tempfile.mkstemp(dir=RESULTS, prefix=f".{self.name}.", suffix=".tmp")
        try:
            with os.fdopen(descriptor, "w") as handle:
                handle.write(json.dumps(document, indent=2) + "\n")
            os.chmod(temporary, 0o644)  # mkstemp's 0600 would make the result private
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
        print(f"figures: {path}")
        return 0 if all(target["pass"] for target in self.targets.values()) else 1
