"""Every notebook in notebooks/ executes from top to bottom."""

from __future__ import annotations

import tempfile
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    # run where a user opens it: in notebooks/ (Jupyter's working folder is the notebook's)
    client = NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    before = set(Path(tempfile.gettempdir()).glob("flypose-notebook-*"))
    client.execute()
    assert set(Path(tempfile.gettempdir()).glob("flypose-notebook-*")) == before  # nothing left behind
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    assert any(o.get("output_type") in ("display_data", "execute_result") and "image/png" in o.get("data", {})
               for c in nb.cells for o in c.get("outputs", [])), "the plot cell shows no image"


def test_there_are_notebooks():
    assert NOTEBOOKS
