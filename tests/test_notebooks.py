"""Notebooks are jupytext pairs (.py + .ipynb) committed without outputs."""

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_paired_and_stripped(notebook):
    assert notebook.with_suffix(".py").exists(), "pair it: jupytext --set-formats ipynb,py:percent"
    cells = json.loads(notebook.read_text())["cells"]
    for cell in cells:
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, (
                "strip outputs before committing"
            )


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_matches_its_script(notebook):
    import jupytext

    script = jupytext.read(notebook.with_suffix(".py"))
    paired = jupytext.read(notebook)
    assert [c.source for c in script.cells] == [c.source for c in paired.cells], "run: jupytext --sync"
