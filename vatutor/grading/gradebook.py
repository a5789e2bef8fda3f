"""``vatutor grade``: grade many submissions into a gradebook, feedback and LMS files.

    vatutor grade subs/ --lecture 03 --out grades.csv [--jobs 2] [--roster roster.csv]
        [--format csv|canvas|moodle] [--feedback-dir feedback/] [--due 2026-03-01T23:59]
        [--all-or-nothing] [--update] [--spec my_spec.py] [--released release/]

The exercise set comes from the instructor: ``--lecture`` (``03,08`` or
repeated), ``--exercise``, the ``--spec`` modules, or ``--released``
notebooks; never from what the students happened to submit. Layouts and
rosters: :mod:`.layouts`. Points are per case (partial credit) unless
``--all-or-nothing``.

OUT (``--format csv``): ``student, <exercise...>, total, max[, late_hours]``,
one row per student; ``canvas`` / ``moodle`` write those LMS's import files.
JSON (``--feedback``, default OUT with ``.json``): the whole gradebook (see
:mod:`.export`), with the grader version, each exercise's spec version and
the time; ``--update`` merges this run into it (regrade one student or one
exercise, keep the rest). ``--feedback-dir``: one HTML and one markdown
page per student.

``--jobs N`` grades N submissions at once: each runs in its own sandbox
process; the threads here only send inputs and judge the returned arrays
(references are computed once, before the pool starts). A submission that
breaks the grader itself still gets a row (zeros and the error).
"""
from __future__ import annotations

import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

FORMATS = ("csv", "canvas", "moodle")


def register(subparsers) -> None:
    p = subparsers.add_parser("grade", help="grade notebooks into a gradebook (CSV + JSON)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("submissions", nargs="+", help="notebooks, student folders or class folders")
    p.add_argument("--out", required=True, help="the gradebook to write (CSV)")
    p.add_argument("--format", choices=FORMATS, default="csv",
                   help="csv (default), canvas or moodle (their grade import files)")
    p.add_argument("--assignment", default="vatutor",
                   help="Canvas column name, e.g. 'Lecture 03 (12345)'")
    p.add_argument("--feedback", help="gradebook JSON (default: OUT with .json)")
    p.add_argument("--feedback-dir", help="write one HTML + markdown feedback page per student")
    p.add_argument("--roster", help="CSV of students (student, name, canvas_id, moodle_id, ...)")
    p.add_argument("--layout", choices=("auto", "class", "student"), default="auto",
                   help="force how folders are read (default: detect)")
    p.add_argument("--released", action="append", default=[],
                   help="released notebooks (files or a folder): their exercises are graded, "
                        "and their names pick a student's lecture notebook over stray copies")
    p.add_argument("--jobs", type=int, default=1, help="submissions graded at once")
    p.add_argument("--timeout", type=float, default=60.0,
                   help="time budget per exercise, CPU seconds of the sandbox (default 60; a wall-time backstop of 4x + 30 s stops code that sleeps)")
    p.add_argument("--memory", type=int, default=2048,
                   help="memory limit of student code, MB (default 2048)")
    p.add_argument("--spec", action="append", default=[], help="an instructor spec module (.py)")
    p.add_argument("--exercise", action="append", default=[],
                   help="grade these exercises (03.lbs, or 03.lbs,03.rodrigues)")
    p.add_argument("--lecture", action="append", default=[],
                   help="grade every exercise of these lectures (03, or 03,08)")
    p.add_argument("--all-or-nothing", action="store_true",
                   help="an exercise's points only when all its cases pass (default: per case)")
    p.add_argument("--due", help="deadline (ISO time, UTC if no zone): adds a late_hours column")
    p.add_argument("--update", action="store_true",
                   help="merge into the existing gradebook JSON instead of replacing it")
    p.add_argument("--no-fork-server", action="store_true",
                   help="start a fresh python per submission instead of forking sandboxes from "
                        "one that imported torch once (slower; the same grades)")
    p.add_argument("--quiet", action="store_true", help="no table at the end")
    p.set_defaults(run=run)


def _error(message) -> int:
    print(f"vatutor grade: {message}", file=sys.stderr)
    return 2


def _released_stems(paths) -> list:
    from vatutor.cli import lectures_dir
    stems = [p.stem for p in paths]
    try:
        stems += [p.stem for p in lectures_dir().glob("*.ipynb")]
    except FileNotFoundError:
        pass
    return stems


def run(args) -> int:
    from vatutor.exercises import _core as core

    from . import export
    from .grader import Grader, exercises_for, released_notebooks
    from .layouts import LayoutError, Roster, discover, parse_time
    out = Path(args.out)
    if out.suffix.lower() == ".json":
        return _error("--out is the CSV gradebook (the JSON is written next to it, or where "
                      "--feedback says); give a .csv name")
    feedback = Path(args.feedback) if args.feedback else out.with_suffix(".json")
    if feedback.resolve() == out.resolve():
        return _error(f"--out and --feedback are the same file ({out})")
    try:
        due = parse_time(args.due) if args.due else None
        specs = [core.load_spec(spec) for spec in args.spec]
        released = released_notebooks(args.released)
        roster = Roster.read(args.roster) if args.roster else None
        subs = discover(args.submissions, roster=roster, released=_released_stems(released),
                        layout=args.layout)
        exercises = exercises_for(subs, args.exercise, args.lecture, specs, released)
    except KeyError as e:
        return _error(e.args[0] if e.args else e)
    except (OSError, ImportError, ValueError) as e:
        return _error(e)
    if not subs:
        return _error("no submissions found")
    grader = Grader(exercises, timeout=args.timeout, memory_mb=args.memory, specs=args.spec,
                    all_or_nothing=args.all_or_nothing, fork=not args.no_fork_server)
    t0 = time.monotonic()
    try:
        results = grade_all(grader, subs, jobs=args.jobs)
    finally:
        grader.close()
    wall = time.monotonic() - t0
    book = export.book_of(results, exercises, grader, due, args.all_or_nothing)
    if args.update and feedback.exists():
        try:
            old = json.loads(feedback.read_text())
            new_ids = sorted(set(export.students(book)) - set(export.students(old)))
            if new_ids:
                print(f"vatutor grade: note: {', '.join(new_ids)} not in {feedback} before; "
                      f"added (use --layout student to grade one student's folder)",
                      file=sys.stderr)
            book = export.merge(old, book)
        except (ValueError, KeyError) as e:
            return _error(f"cannot update {feedback}: it is not a vatutor gradebook ({e})")
    export.write_json(feedback, book)
    if args.format == "canvas":
        export.write_canvas(out, book, args.assignment)
    elif args.format == "moodle":
        export.write_moodle(out, book)
    else:
        export.write_csv(out, book, late=due is not None)
    pages = export.write_feedback_pages(args.feedback_dir, book) if args.feedback_dir else []
    if not args.quiet:
        print(table_of_book(book))
    extra = f", {len(pages)} feedback pages in {args.feedback_dir}" if pages else ""
    per = wall / max(len(results), 1)
    print(f"graded {len(results)} submission(s) in {wall:.1f} s ({per:.2f} s each) -> "
          f"{out}, {feedback}{extra}")
    return 0


def table_of_book(book) -> str:
    """A plain-text score table of a gradebook: one row per student."""
    from . import export
    names = export.exercise_names(book)
    rows = [["student", *names, "total"]]
    rows.append(["(max)", *(_num(e["max"]) for e in book[export.META]["exercises"]),
                 _num(export.max_points(book))])
    for s in export.students(book):
        rows.append([s, *(_num(export.cell(book, s, n)) for n in names),
                     _num(export.total(book, s))])
    return _format(rows)


def _format(rows) -> str:
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                       for i, (c, w) in enumerate(zip(row, widths))) for row in rows]
    lines.insert(2, "-" * len(lines[0]))
    return "\n".join(lines)


def grade_all(grader, submissions, jobs: int = 1, progress: bool = True) -> list:
    """Grade every submission (``jobs`` at once); results in submission order."""
    from tqdm.auto import tqdm
    grader.prepare()
    results = {}
    bar = tqdm(total=len(submissions), desc="grading", unit="submission", disable=not progress)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(_safe_grade, grader, s): s.student for s in submissions}
        for f in as_completed(futures):
            results[futures[f]] = f.result()
            bar.update(1)
    bar.close()
    return [results[s.student] for s in submissions]


def _safe_grade(grader, sub):
    from .grader import SubmissionResult
    try:
        return grader.grade(sub)
    except Exception as e:  # noqa: BLE001 - one bad submission never stops the others
        res = SubmissionResult(sub.student, {}, notes=[f"internal grader error: {e!r}"],
                               submission=sub)
        for ex in grader.exercises:
            grader._fail(res, ex, f"internal grader error: {e!r}")
        return res


def table(results, exercises) -> str:
    """A plain-text score table: one row per student."""
    names = [ex.name for ex in exercises]
    rows = [["student", *names, "total"]]
    rows.append(["(max)", *(_num(ex.points) for ex in exercises),
                 _num(sum(ex.points for ex in exercises))])
    for r in results:
        rows.append([r.student, *(_num(r.exercises[n].points) for n in names), _num(r.total)])
    return _format(rows)


def _num(x: float) -> str:
    return f"{round(float(x), 2):g}"
