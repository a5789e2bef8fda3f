"""Every exercise of every lecture, through the real sandbox and channel.

The library's reference of each exercise must get full points and the
stub each lecture notebook ships 0, in the grader exactly as in check():
this is what `vatutor grade`, `pytest --submission` and `vatutor release`
run. (The in-process test in test_units.py missed that 0-d outputs crossed
the channel as shape (1,).) The reference is imported by the exercise cell,
with the grader's reference trap off (with it on, calling the reference
scores 0, as tested in test_commands.py).
"""
import json
from pathlib import Path

import pytest

from vatutor.grading.grader import Grader, lecture_exercises
from vatutor.grading.submission import load

LECTURES = Path(__file__).resolve().parents[2] / "lectures"
NOTEBOOKS = sorted(LECTURES.glob("[0-9][0-9]_*.ipynb"))


def reference_notebook(path, exercises):
    cells = [f"# Exercise {ex.name}\nfrom {ex.reference.__module__} import "
             f"{ex.reference.__name__} as {ex.function}" for ex in exercises]
    nb = {"cells": [{"cell_type": "code", "source": c, "metadata": {}, "outputs": [],
                     "execution_count": None} for c in cells],
          "metadata": {}, "nbformat": 4, "nbformat_minor": 5}
    path.write_text(json.dumps(nb))
    return path


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name[:2])
def test_reference_full_points_and_stub_zero_in_the_sandbox(path, tmp_path):
    exercises = lecture_exercises(path.name[:2])
    stub = load("stub", [path])
    assert {ex.name for ex in exercises} == set(stub.exercises), path.name
    ref = load("reference", [reference_notebook(tmp_path / "ref.ipynb", exercises)])
    grader = Grader(exercises, timeout=120, trap_references=False)
    good, bad = grader.grade(ref), grader.grade(stub)
    for ex in exercises:
        g, b = good.exercises[ex.name], bad.exercises[ex.name]
        assert g.points == ex.points, g.feedback
        assert b.points == 0 and "not implemented" in b.feedback, b.feedback
