"""Every notebook runs top to bottom on small settings (they import everything from the packages)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Small settings for CI; each notebook reads these with full-size defaults.
    monkeypatch.setenv("ODNN_NOTEBOOK_SAMPLES", "100")
    monkeypatch.setenv("PISTON_NOTEBOOK_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    assert os.environ["ODNN_NOTEBOOK_SAMPLES"] == "100"


def test_notebooks_exist() -> None:
    names = {p.name for p in NOTEBOOKS}
    assert "01_odnn_sensor.ipynb" in names
