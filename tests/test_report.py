"""The reproduction report generator on a small sweep: every number in it comes from the runs."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from fittsctl.errors import InputError
from fittsctl.report import reproduce
from tests.conftest import CONFIGS


@pytest.mark.slow
def test_report_of_a_small_sweep(tmp_path: Path, quick_sweep):
    # the session's quick sweep, already run: the report resumes it (and says so) instead of solving it again
    shutil.copytree(quick_sweep.out, tmp_path / "runs" / "sweep")
    report_path = tmp_path / "docs" / "REPRODUCTION.md"
    result = reproduce(quick_sweep.sweep_file, CONFIGS / "reach.yaml", tmp_path / "runs", report_path, workers=1, samples=200)
    text = report_path.read_text()

    for name in ("fitts", "shannon", "seed"):
        for mode in ("plan", "mpc"):
            line = result.reports[name].fits[mode]
            assert f"| {mode} | `{name}` " in text and f"| {line.a:.3f} ± " in text and f"| {line.b:.3f} ± " in text
    noise = result.noise
    assert f"| x | {noise['predicted_endpoint_std'][0] * 1e3:.2f} | {noise['empirical_endpoint_std'][0] * 1e3:.2f} |" in text
    assert "- plan: 4 of 4 plans converged (100%)." in text and "8 of 8 executions reached the target" in text
    assert [name for name, _, _ in result.stage_times] == [
        "sweep (plan and mpc)", "fit (every ID formula)", "plan of the example task", "check-noise of the example task",
        "plot", "local-optimum probe", "noise linearization comparison", "MPC replan covariance comparison",
    ]
    seed_error = result.linearization["seed"]["relative_error"]
    assert f"misses the end-point std by {seed_error[0]:+.1%} (x)" in text
    assert "0 run, 8 already complete" in text
    for link in re.findall(r"\]\(([^)]+\.png)\)", text):
        assert (report_path.parent / link).stat().st_size > 5000, link
    assert "nan" not in text.lower().replace("nanoseconds", "")
    for heading in ("## Convergence", "## Fitts' law", "## Kinematics", "## Monte Carlo check", "## Differences", "## Wall time"):
        assert heading in text


def test_every_input_is_checked_before_the_first_stage(tmp_path: Path):
    report_folder = tmp_path / "docs"
    report_folder.mkdir()
    for arguments, expected in (
        ({"report_path": report_folder}, "--report: .* is a folder"),
        ({"samples": 0}, "--samples: 0 must be between 2 and"),
        ({"workers": 0}, "--workers: 0 must be at least 1"),
        ({"task_file": tmp_path / "missing.yaml"}, "missing.yaml: file not found"),
    ):
        call = {"sweep_file": CONFIGS / "fitts-quick.yaml", "task_file": CONFIGS / "reach.yaml", "out_dir": tmp_path / "runs",
                "report_path": tmp_path / "R.md", "workers": 1, "samples": 100, **arguments}
        with pytest.raises(InputError, match=expected):
            reproduce(**call)
        assert not (tmp_path / "runs").exists()
