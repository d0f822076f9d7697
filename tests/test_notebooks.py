"""The tutorials in notebooks/ run from top to bottom, and are committed without outputs.

Each notebook is executed with nbclient on the ipykernel kernel in a temporary folder (where it
writes its files), with ``CI=true``, which the notebooks read to make their scenes smaller, their
solver settings lighter and their training runs a few iterations long; interactive viewers are
skipped without a display (``DISPLAY`` is removed).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
EXPECTED = ["01_quickstart", "02_train_a_prior", "03_benchmark", "04_in_a_pipeline"]


def test_the_tutorials_are_there():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = json.loads(path.read_text(encoding="utf-8"))
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, f"{path.name} cell {i} has outputs"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    pytest.importorskip("matplotlib")
    if path.stem == "02_train_a_prior" and importlib.util.find_spec("torch") is None:
        pytest.skip("02_train_a_prior trains with torch, which is not installed (the 'train' extra)")
    monkeypatch.setenv("CI", "true")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("EFEM_NP_RENDERER", raising=False)
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()                      # raises CellExecutionError, with the cell and traceback, on failure
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "the notebook drew no figure"
