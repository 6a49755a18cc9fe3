"""The research notebooks run top to bottom (nbclient, the "python3" ipykernel of this env).

Every notebook in notebooks/ is executed in a fresh kernel with the Agg matplotlib backend and
a per-cell timeout; a cell that raises fails the test with the cell's traceback. The committed
notebooks carry no outputs and match their builder (notebooks/build_notebooks.py), so that
editing one without the other is caught.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))
EXPECTED = ["01_data.ipynb", "02_training_adaptation.ipynb", "03_interpolation.ipynb",
            "04_style_fitting.ipynb", "05_batch_synthesis.ipynb"]
CELL_TIMEOUT_S = 400


def _builder():
    spec = importlib.util.spec_from_file_location("build_notebooks",
                                                  NOTEBOOK_DIR / "build_notebooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_notebooks_present_without_outputs_and_match_builder():
    assert [p.name for p in NOTEBOOKS] == EXPECTED
    builder = _builder()
    cells_of = {"01_data.ipynb": builder.NB01, "02_training_adaptation.ipynb": builder.NB02,
                "03_interpolation.ipynb": builder.NB03, "04_style_fitting.ipynb": builder.NB04,
                "05_batch_synthesis.ipynb": builder.NB05}
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        assert nb.cells[0].cell_type == "markdown", f"{path.name} must open with prose"
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, (
                    f"{path.name} was committed with outputs: rebuild it with "
                    "python notebooks/build_notebooks.py"
                )
        assert [c.source for c in nb.cells] == [c.source for c in cells_of[path.name]], (
            f"{path.name} differs from notebooks/build_notebooks.py: edit the builder and rerun it"
        )


def _run(path: Path, work: Path, monkeypatch) -> None:
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAXGAIT_NOTEBOOK_WORK", str(work))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    monkeypatch.delenv("JAX_ENABLE_X64", raising=False)  # notebooks run as a user would
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    client.execute()  # raises CellExecutionError (with the cell's traceback) on any error
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any(o.output_type == "stream" for o in outputs), f"{path.name} printed nothing"


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """One scratch folder for all notebooks: 03-05 reuse the models notebook 02 trains there."""
    return tmp_path_factory.mktemp("notebooks")


def test_notebook_01_data(work, monkeypatch):
    _run(NOTEBOOK_DIR / "01_data.ipynb", work, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPECTED[1:])
def test_notebook_runs(name, work, monkeypatch):
    _run(NOTEBOOK_DIR / name, work, monkeypatch)
