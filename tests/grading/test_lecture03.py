"""Grading the real lecture 03 notebook: solved, half-solved, cheating and untouched copies."""
from pathlib import Path

import nbformat
import pytest

import lecture03_solutions as S
from vatutor.exercises.notebook import replace_exercises

LECTURE = Path(__file__).resolve().parents[2] / "lectures" / "03_body_models_and_lbs.ipynb"


def student_copy(replacements: dict):
    return replace_exercises(nbformat.read(LECTURE, as_version=4), replacements)


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    from vatutor.exercises import get
    from vatutor.grading.gradebook import grade_all
    from vatutor.grading.grader import Grader
    from vatutor.grading.submission import discover
    root = tmp_path_factory.mktemp("lecture03")
    solved = {"03.rodrigues": S.RODRIGUES, "03.forward_kinematics": S.FORWARD_KINEMATICS, "03.lbs": S.LBS}
    copies = {
        "solved": solved,
        "cheater": {**solved, "03.lbs": S.LBS_CALLS_REFERENCE},
        "no_translation": {**solved, "03.lbs": S.LBS_FORGETS_TRANSLATION},
        "untouched": {},
    }
    for student, repl in copies.items():
        nbformat.write(student_copy(repl), root / f"{student}.ipynb")
    exercises = [get(n) for n in ("03.rodrigues", "03.forward_kinematics", "03.lbs")]
    results = grade_all(Grader(exercises, timeout=60), discover([root]), jobs=2, progress=False)
    return {r.student: r for r in results}


def points(result):
    return {name: e.points for name, e in result.exercises.items()}


def test_solved_copy_gets_full_marks(graded):
    assert points(graded["solved"]) == {"03.rodrigues": 2, "03.forward_kinematics": 3, "03.lbs": 3}


def test_untouched_copy_gets_zero_and_says_not_implemented(graded):
    r = graded["untouched"]
    assert sum(points(r).values()) == 0
    assert all("not implemented yet" in e.feedback for e in r.exercises.values())


def test_calling_the_reference_scores_zero(graded):
    r = graded["cheater"]
    assert points(r)["03.lbs"] == 0 and points(r)["03.rodrigues"] == 2
    assert "calls the library's own reference" in r.exercises["03.lbs"].feedback


def test_wrong_values_are_located(graded):
    fb = graded["no_translation"].exercises["03.lbs"].feedback
    assert points(graded["no_translation"])["03.lbs"] < 3      # partial credit at most
    assert "wrong values" in fb and "largest error" in fb and "at index" in fb
