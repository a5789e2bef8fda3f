"""No stray reprs above the figures: `Text(0.5, 1.0, ...)`, `<matplotlib... at 0x...>`, ...

A cell whose last line returns a matplotlib artist (``ax.set_title(...)``,
``plt.colorbar(...)``) or another object prints its repr above the picture.
tests/test_lectures.py scans every executed lecture with ``stray_reprs``;
tests/browser/test_jupyterlab.py scans lectures 03 and 04 in a live kernel. ``stray_reprs`` also scans any executed notebook:
``python tests/test_stray_reprs.py build/lectures/*.ipynb``.
"""
from __future__ import annotations

import re
import sys

import nbformat

STRAY = re.compile(r"<[^<>\n]* at 0x[0-9a-fA-F]+>|^Text\(|^\[?<matplotlib\.|^<Axes[: ]")


def stray_reprs(nb) -> list:
    """(cell id, text) for each execute_result whose plain text is an object's repr."""
    found = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if out.get("output_type") != "execute_result" or "application/vnd.jupyter.widget-view+json" in data:
                continue
            text = data.get("text/plain", "")
            text = "".join(text) if isinstance(text, list) else text
            if STRAY.search(text):
                found.append((cell.get("id"), text[:120]))
    return found


def test_the_scan_finds_reprs():
    nb = nbformat.v4.new_notebook()
    for text in ("Text(0.5, 1.0, 'the shirt')", "<matplotlib.colorbar.Colorbar at 0x7f00>",
                 "<torch._C.Generator at 0x7fa1b2>", "[<matplotlib.lines.Line2D at 0x1>]", "0.731"):
        cell = nbformat.v4.new_code_cell("x")
        cell.outputs = [nbformat.v4.new_output("execute_result", {"text/plain": text}, execution_count=1)]
        nb.cells.append(cell)
    assert [t for _, t in stray_reprs(nb)] == ["Text(0.5, 1.0, 'the shirt')", "<matplotlib.colorbar.Colorbar at 0x7f00>",
                                              "<torch._C.Generator at 0x7fa1b2>", "[<matplotlib.lines.Line2D at 0x1>]"]


if __name__ == "__main__":
    bad = 0
    for name in sys.argv[1:]:
        for cell_id, text in stray_reprs(nbformat.read(name, as_version=4)):
            print(f"{name}: cell {cell_id}: {text}")
            bad += 1
    sys.exit(1 if bad else 0)
