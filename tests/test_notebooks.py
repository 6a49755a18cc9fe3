"""The research notebooks run top to bottom and are committed with the outputs they produce.

Every notebook in notebooks/ is executed in a fresh kernel (nbclient, the "python3" ipykernel
of this env) with a per-cell timeout, in one scratch folder (03-06 reuse the models 02 trains);
a cell that raises, an ``assert`` cell included, fails the test with the cell's traceback. The
committed file must hold the outputs of every cell that shows something when run, and teach
the public API only (``jaxgait.X``, ``jaxgait.internal``, ``jaxgait.render``).

To refresh the committed outputs after editing a notebook (in Jupyter or as JSON), run::

    JAXGAIT_WRITE_NOTEBOOKS=1 python -m pytest -q tests/test_notebooks.py
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import nbclient
import nbformat
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))
EXPECTED = ["01_data.ipynb", "02_training_adaptation.ipynb", "03_interpolation.ipynb",
            "04_style_fitting.ipynb", "05_batch_synthesis.ipynb", "06_speed_profiles.ipynb"]
CELL_TIMEOUT_S = 400
MAX_BYTES = 1_500_000  # a notebook with its pictures must stay readable on a code host
PRIVATE_IMPORT = re.compile(r"^\s*(from|import)\s+jaxgait(\.\w+)*\._", re.MULTILINE)


def _kinds(cell) -> set[str]:
    """What a reader sees of a cell's outputs: text, pictures, other results."""
    kinds = set()
    for o in cell.get("outputs", []):
        if o.output_type == "stream":
            kinds.add("text")
        elif o.output_type in ("execute_result", "display_data"):
            kinds.add("picture" if "image/png" in o.get("data", {}) else "result")
    return kinds


def _read(path: Path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    return nb


def test_notebooks_committed_with_outputs_and_public_imports():
    assert [p.name for p in NOTEBOOKS] == EXPECTED
    for path in NOTEBOOKS:
        nb = _read(path)
        size = path.stat().st_size
        assert size < MAX_BYTES, f"{path.name} is {size / 1e6:.1f} MB: use smaller figures"
        assert nb.cells[0].cell_type == "markdown", f"{path.name} must open with prose"
        code = [c for c in nb.cells if c.cell_type == "code"]
        counts = [c.execution_count for c in code]
        assert counts == list(range(1, len(code) + 1)), (
            f"{path.name} was not committed as one top-to-bottom run (execution counts "
            f"{counts}): refresh it as this module's docstring says"
        )
        for cell in code:
            assert not PRIVATE_IMPORT.search(cell.source), (
                f"{path.name} imports a private jaxgait module: use jaxgait.X or "
                f"jaxgait.internal\n{cell.source}"
            )
            assert not [o for o in cell.outputs if o.output_type == "error"], path.name
            shown = "".join(o.get("text", "") for o in cell.outputs if o.output_type == "stream")
            assert "ConvergenceWarning" not in shown, (
                f"{path.name} shows a solver that did not converge:\n{shown[:600]}")
        assert any("image/png" in o.get("data", {}) for c in code for o in c.outputs), (
            f"{path.name} holds no pictures"
        )
        assert any("assert " in c.source for c in code), f"{path.name} checks no number it shows"


def _execute(path: Path, work: Path, monkeypatch):
    monkeypatch.setenv("JAXGAIT_NOTEBOOK_WORK", str(work))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    monkeypatch.delenv("JAX_ENABLE_X64", raising=False)  # notebooks run as a user would
    nb = _read(path)  # its first code cell says %matplotlib inline: pictures as in Jupyter
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", record_timing=False,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    client.execute()  # raises CellExecutionError (with the cell's traceback) on any error
    return nb


def _run(name: str, work: Path, monkeypatch) -> None:
    path = NOTEBOOK_DIR / name
    committed = _read(path)
    ran = _execute(path, work, monkeypatch)
    if os.environ.get("JAXGAIT_WRITE_NOTEBOOKS"):
        nbformat.write(ran, path)
        return
    for i, (new, old) in enumerate(zip(ran.cells, committed.cells)):
        if new.cell_type == "code":
            missing = _kinds(new) - _kinds(old)
            assert not missing, (
                f"{name} cell {i} shows {sorted(missing)} when run but its committed outputs do "
                f"not: refresh the notebook as this module's docstring says\n{new.source}"
            )


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """One scratch folder for all notebooks: 03-06 reuse the models notebook 02 trains there."""
    return tmp_path_factory.mktemp("notebooks")


def test_notebook_01_data(work, monkeypatch):
    _run("01_data.ipynb", work, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPECTED[1:])
def test_notebook_runs(name, work, monkeypatch):
    _run(name, work, monkeypatch)
