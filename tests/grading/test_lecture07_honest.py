"""Lecture 07's exercises graded in the real notebook, through the sandbox, and through check().

Honest student solutions (tests/grading/lecture07_solutions.py, written from the notebook's text
alone) get full points; a warp with the wrong sign and a Cholesky factor applied untransposed lose
their own exercise and take the capstone, which calls them, down with them.
"""
from pathlib import Path

import nbformat
import pytest

import lecture07_solutions as S7
from vatutor.exercises.notebook import replace_exercises

NOTEBOOK = Path(__file__).resolve().parents[2] / "lectures" / "07_generative_avatars.ipynb"


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    from vatutor.exercises import get
    from vatutor.grading.gradebook import grade_all
    from vatutor.grading.grader import Grader
    from vatutor.grading.submission import discover
    root = tmp_path_factory.mktemp("lecture07")
    variants = {"solved": S7.SOLVED,
                "reversed_warp": {**S7.SOLVED, "07.shape_warp": S7.SHAPE_WARP_REVERSED},
                "untransposed_cholesky": {**S7.SOLVED, "07.gaussian_codes": S7.GAUSSIAN_CODES_UNTRANSPOSED}}
    for student, repl in variants.items():
        nbformat.write(replace_exercises(nbformat.read(NOTEBOOK, as_version=4), repl), root / f"{student}.ipynb")
    results = grade_all(Grader([get(n) for n in S7.SOLVED], timeout=120), discover([root]), jobs=1, progress=False)
    return {r.student: r.exercises for r in results}


def test_honest_solutions_get_full_points(graded):
    from vatutor.exercises import get
    assert set(graded["solved"]) == set(S7.SOLVED)
    for name, e in graded["solved"].items():
        assert e.points == get(name).points, (name, e.feedback)


def test_honest_solutions_pass_check():
    from vatutor.exercises import check
    ns = {}
    exec("import torch\nfrom vatutor.nn import positional_encoding\n", ns)
    for name, source in S7.SOLVED.items():         # in notebook order: the capstone calls the ones before
        exec(source, ns)
        report = check(name, ns[S7.FUNCTIONS[name]], quiet=True)
        assert report.passed and report.points > 0, report.text()
        # the one note says what the hidden cases are worth; none that it calls the library or would score 0
        assert all(n.startswith("these visible cases are worth") for n in report.notes), report.text()


def test_a_reversed_warp_fails_and_takes_the_capstone_down(graded):
    r = graded["reversed_warp"]
    assert r["07.shape_warp"].points == 0, r["07.shape_warp"].feedback
    assert r["07.generate_occupancy"].points == 0, r["07.generate_occupancy"].feedback
    assert r["07.gaussian_codes"].points == 2 and r["07.marker_distances"].points == 1


def test_an_untransposed_cholesky_factor_scores_partial_and_so_does_the_capstone(graded):
    r = graded["untransposed_cholesky"]
    # only the eps = 0 cases (the mean) pass, in gaussian_codes and in the capstone
    assert 0 < r["07.gaussian_codes"].points < 2, r["07.gaussian_codes"].feedback
    assert 0 < r["07.generate_occupancy"].points < 5, r["07.generate_occupancy"].feedback
    assert "eps = 0" not in "".join(line for line in r["07.generate_occupancy"].feedback.splitlines() if "FAIL" in line)
    assert r["07.shape_warp"].points == 3
