"""Grading speed: a class of 200 submissions of lecture 03 with --jobs 2.

    python benchmarks/bench_grading.py [--students 200] [--jobs 2]

Target (2 cores): 200 submissions under 10 minutes of wall time. The
submissions are copies of the real lecture 03 notebook: two in three
solved with student-style code (tests/grading/lecture03_solutions.py), one
in three untouched, so both paths are timed. Prints the wall time, the time
per submission and the CPU seconds (grader + sandboxes), which are what to
compare on a shared machine.
"""
import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "grading"))

import lecture03_solutions as S  # noqa: E402

from vatutor.exercises import get  # noqa: E402
from vatutor.exercises.notebook import replace_exercises  # noqa: E402
from vatutor.grading.gradebook import grade_all, table  # noqa: E402
from vatutor.grading.grader import Grader  # noqa: E402
from vatutor.grading.submission import discover  # noqa: E402

LECTURE = ROOT / "lectures" / "03_body_models_and_lbs.ipynb"
SOLVED = {"03.rodrigues": S.RODRIGUES, "03.forward_kinematics": S.FORWARD_KINEMATICS, "03.lbs": S.LBS}


def student_notebook(solved: bool):
    nb = nbformat.read(LECTURE, as_version=4)
    return replace_exercises(nb, SOLVED) if solved else nb


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--students", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    exercises = [get(name) for name in SOLVED]
    n = args.students
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for i in range(n):
            nbformat.write(student_notebook(solved=i % 3 != 2), folder / f"student{i:03d}.ipynb")
        subs = discover([folder], layout="class")
        grader = Grader(exercises)
        t = time.perf_counter()
        grader.prepare()
        prep = time.perf_counter() - t
        t, c = time.perf_counter(), _cpu()
        one = grader.grade(subs[0])
        single, single_cpu = time.perf_counter() - t, _cpu() - c
        assert one.total == one.max_points, [e.feedback for e in one.exercises.values()]
        t, c = time.perf_counter(), _cpu()
        results = grade_all(grader, subs, jobs=args.jobs, progress=False)
        many, many_cpu = time.perf_counter() - t, _cpu() - c
    full = sum(r.total == r.max_points for r in results)
    assert full == sum(i % 3 != 2 for i in range(n)), f"{full} full-point submissions"
    print(table(results[:4], exercises))
    print(f"\nlecture 03 exercises: {', '.join(ex.name for ex in exercises)}")
    print(f"references + cases prepared once: {prep:.2f} s")
    print(f"one submission:               {single:.2f} s wall, {single_cpu:.2f} s CPU")
    print(f"{n} submissions, --jobs {args.jobs}:   {many:.1f} s wall ({many / n:.2f} s per "
          f"submission), {many_cpu:.0f} s CPU ({many_cpu / n:.2f} s per submission)")
    ok = many * 200 / n < 600
    print("target (200 in < 600 s, scaled): " + ("met" if ok else "!! OVER TARGET"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
