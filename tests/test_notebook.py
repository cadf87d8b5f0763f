"""``examples/quickstart.ipynb`` runs from top to bottom, as a user would run it (nbclient, a real kernel)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from tests.conftest import REPO

NOTEBOOK = REPO / "examples" / "quickstart.ipynb"


@pytest.mark.slow
def test_the_quickstart_notebook_runs_and_shows_its_results(tmp_path: Path):
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs]
    assert not [output for output in outputs if output.output_type == "error"]
    text = "".join(output.get("text", "") for output in outputs if output.output_type == "stream")
    assert "Solve_Succeeded: T = " in text and "4 trials:" in text and "0 failed" in text and "MD = " in text
    images = [output for output in outputs if "image/png" in output.get("data", {})]
    assert len(images) == 2  # the speed profiles and the Fitts figure
    assert (tmp_path / "quickstart" / "sweep" / "index.csv").is_file()  # written beside the notebook, nowhere else
