"""Finding exercise cells in a notebook.

An exercise cell starts with a heading comment::

    # Exercise 03.lbs (3 points)
    def lbs(points, weights, transforms):
        raise NotImplementedError

The heading may be on any line of a code cell (a ``%%time`` line or a
comment may come first), but must be a line of its own starting with
``#``; the first heading of a cell counts. The points are optional in the
heading (the spec's points are what count).
"""
from __future__ import annotations

import dataclasses
import re

HEADING = re.compile(
    r"^\s*#\s*Exercise\s+(?P<name>\d{2}\.[A-Za-z_][\w]*)\s*(?:\((?P<points>[\d.]+)\s*points?\))?",
    re.IGNORECASE)


@dataclasses.dataclass
class ExerciseCell:
    name: str            # "03.lbs"
    points: float | None  # from the heading, if given
    index: int           # cell index in the notebook
    source: str          # the cell's code


def cell_source(cell) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def exercise_heading(source: str):
    """The regex match of the first exercise heading line of ``source``, or None."""
    for line in source.splitlines():
        m = HEADING.match(line)
        if m:
            return m
    return None


def find_exercise_cells(nb: dict) -> list:
    """All exercise cells of a notebook (a dict as read from JSON), in order.

    nb: {"cells": [{"cell_type": "code", "source": str | list[str]}, ...]}
    Returns a list of :class:`ExerciseCell`; a name that appears twice keeps
    its last cell (as re-running a notebook would).
    """
    found = {}
    for i, cell in enumerate(nb.get("cells", [])):
        if not isinstance(cell, dict) or cell.get("cell_type") != "code":
            continue
        src = cell_source(cell)
        m = exercise_heading(src)
        if m:
            pts = float(m.group("points")) if m.group("points") else None
            found[m.group("name")] = ExerciseCell(m.group("name"), pts, i, src)
    return sorted(found.values(), key=lambda c: c.index)
