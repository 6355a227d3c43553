"""Execute every notebook in notebooks/ (committed without outputs); an error fails the test.
The executions are ``extended`` (``make test-full``: 15-30 min of the 2-core machine each);
``make test`` checks that they are stripped, parse and use the public API only.

The kernels inherit the test environment (``make test``: the persistent XLA cache), so the
notebooks reuse what the test process compiled for the same functions (CDT39 fits, close-loop).
"""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NB_DIR = Path(__file__).parent.parent / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("*.ipynb"))


def test_notebooks_exist_and_are_stripped():
    assert len(NOTEBOOKS) >= 4, [p.name for p in NOTEBOOKS]
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert not cell.get("outputs"), f"{path.name}: committed with outputs"
                assert cell.get("execution_count") is None, f"{path.name}: execution counts"


def test_notebook_code_compiles_and_uses_the_public_api():
    """Every code cell is valid Python and imports cpasjax only through its public names (the
    end-to-end execution, minutes per notebook, runs in ``make test-full``)."""
    import ast

    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        src = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
        tree = ast.parse(src, filename=path.name)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cpasjax"):
                assert node.module == "cpasjax", f"{path.name}: from {node.module} import"
                assert all(not a.name.startswith("_") for a in node.names), path.name
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("cpasjax"):
                        assert a.name == "cpasjax", f"{path.name}: import {a.name}"
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                assert not node.attr.startswith("_"), f"{path.name}: {node.value.id}.{node.attr}"


@pytest.mark.extended
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path):
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(NB_DIR)}}
    )
    client.execute()
