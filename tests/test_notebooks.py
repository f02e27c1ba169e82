"""The notebooks in notebooks/ run top to bottom on the installed package, and are stored without outputs."""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow  # notebooks: each runs a kernel top to bottom

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))


def test_there_are_notebooks():
    assert NOTEBOOKS, f"no notebooks in {NOTEBOOK_DIR}: the tests below would pass vacuously"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_stored_without_outputs(path: Path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code_cells = [c for c in nb.cells if c.cell_type == "code"]
    assert code_cells, f"{path.name} has no code cells"
    for i, cell in enumerate(code_cells):
        assert cell.outputs == [], f"{path.name}: code cell {i} was saved with outputs; clear them"
        assert cell.execution_count is None, f"{path.name}: code cell {i} was saved with an execution count"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path: Path, tmp_path: Path):
    """Execute every cell in a fresh kernel, working directory tmp_path (nothing written to the repo).

    nbclient raises CellExecutionError on the first cell that fails.
    """
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": tmp_path}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, f"{path.name}: {errors[0].ename}: {errors[0].evalue}"
    assert all(c.execution_count is not None for c in nb.cells if c.cell_type == "code"), "a cell did not run"
    assert sorted(p.name for p in tmp_path.iterdir()) == [], f"{path.name} wrote into its working directory"
    if path.name.startswith("05_"):  # its text describes the static-vs-dynamic figure: the cell must show it
        cell = next(c for c in nb.cells if c.cell_type == "code" and "plot_static_vs_dynamic" in c.source)
        assert any("image/png" in o.get("data", {}) for o in cell.outputs), "the comparison figure is not shown"


REPO = NOTEBOOK_DIR.parent


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_cites_only_shipped_files(path: Path):
    """Every file a notebook names (limbmodel/..., docs/..., urdf/...) exists; no section of an unshipped spec."""
    nb = nbformat.read(path, as_version=4)
    text = "\n".join(c.source for c in nb.cells)
    for cited in re.findall(r"\b((?:limbmodel|docs|urdf)/[\w/.-]*\w)", text):
        assert (REPO / cited).exists(), f"{path.name} cites {cited}, which is not in the repository"
    assert "spec §" not in text and "spec (§" not in text, f"{path.name} cites a section of the unshipped spec"
