"""Convert a percent-format source (notebooks/src/NN_name.py) into a stripped notebook.

    python notebooks/src/py2nb.py notebooks/src/01_quickstart.py notebooks/01_quickstart.ipynb
"""

import sys, nbformat
src = open(sys.argv[1]).read()
cells = []
for block in src.split("# %%")[1:]:
    if block.startswith(" [markdown]"):
        body = block[len(" [markdown]"):].strip("\n")
        lines = [l[2:] if l.startswith("# ") else l.lstrip("#") for l in body.splitlines()]
        cells.append(nbformat.v4.new_markdown_cell("\n".join(lines).strip()))
    else:
        cells.append(nbformat.v4.new_code_cell(block.strip("\n")))
for i, c in enumerate(cells):
    c.id = f"cell-{i:02d}"  # stable ids: regenerating leaves unchanged notebooks unchanged
nb = nbformat.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbformat.write(nb, sys.argv[2])
