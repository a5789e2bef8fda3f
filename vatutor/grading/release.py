"""``vatutor release``: instructor notebooks -> student notebooks, validated.

    vatutor release lectures/03_body_models_and_lbs.ipynb --out release/

As nbgrader does: in every cell, each region between a ``BEGIN SOLUTION``
and an ``END SOLUTION`` line (``### BEGIN SOLUTION``, ``## BEGIN SOLUTION``,
``### BEGIN SOLUTION (hint)`` ..., markers included) becomes ``# YOUR CODE
HERE`` / ``raise NotImplementedError()`` at the marker's indentation in code
cells and ``YOUR ANSWER HERE`` in markdown cells; a cell marked as a
solution only in its metadata (``nbgrader.solution: true``, no markers)
becomes that stub as a whole; ``BEGIN HIDDEN TESTS`` ... ``END HIDDEN
TESTS`` regions are removed. Outputs and execution counts are cleared.

Then, like nbgrader's ``validate`` and ``validate --invert``, both versions
are graded in the sandbox: every exercise must get full points with the
instructor's solution and zero with the released stub. A notebook that
fails is not written (so no solution can leak); the exit code is then 1.
``--out`` may not be the source's folder: sources are never overwritten.
"""
from __future__ import annotations

import copy
import json
import re
import sys
import tempfile
from pathlib import Path

BEGIN = re.compile(r"^(?P<indent>\s*)#*\s*BEGIN SOLUTION\b.*$")
END = re.compile(r"^\s*#*\s*END SOLUTION\b.*$")
BEGIN_HIDDEN = re.compile(r"^\s*#*\s*BEGIN HIDDEN TESTS\b.*$")
END_HIDDEN = re.compile(r"^\s*#*\s*END HIDDEN TESTS\b.*$")
CODE_STUB = ("# YOUR CODE HERE", "raise NotImplementedError()")
ANSWER_STUB = "YOUR ANSWER HERE"


class ReleaseError(ValueError):
    pass


def strip_solutions(source: str, where: str = "cell", markdown: bool = False) -> str:
    """The student version of one cell's source."""
    out, inside, hidden = [], None, False
    for n, line in enumerate(source.split("\n"), 1):
        if inside is None and not hidden:
            m = BEGIN.match(line)
            if m:
                inside = m.group("indent")
                out += [ANSWER_STUB] if markdown else [f"{inside}{s}" for s in CODE_STUB]
            elif BEGIN_HIDDEN.match(line):
                hidden = True
            elif END.match(line) or END_HIDDEN.match(line):
                raise ReleaseError(f"{where}, line {n}: an END marker without its BEGIN")
            else:
                out.append(line)
        elif inside is not None:
            if END.match(line):
                inside = None
            elif BEGIN.match(line):
                raise ReleaseError(f"{where}, line {n}: BEGIN SOLUTION inside another one")
        elif END_HIDDEN.match(line):
            hidden = False
    if inside is not None:
        raise ReleaseError(f"{where}: 'BEGIN SOLUTION' has no 'END SOLUTION'")
    if hidden:
        raise ReleaseError(f"{where}: 'BEGIN HIDDEN TESTS' has no 'END HIDDEN TESTS'")
    return "\n".join(out)


def _has_markers(src: str) -> bool:
    return any(BEGIN.match(line) or BEGIN_HIDDEN.match(line) for line in src.split("\n"))


def student_version(nb: dict, name: str = "notebook") -> dict:
    """A copy of ``nb`` with solutions replaced and outputs cleared."""
    nb = copy.deepcopy(nb)
    for i, cell in enumerate(nb.get("cells", [])):
        src = cell.get("source", "")
        src = "".join(src) if isinstance(src, list) else src
        kind = cell.get("cell_type")
        solution = bool((cell.get("metadata") or {}).get("nbgrader", {}).get("solution"))
        where = f"{name}, cell {i + 1}"
        if kind == "code":
            if solution and not _has_markers(src):
                cell["source"] = "\n".join(CODE_STUB)
            else:
                cell["source"] = strip_solutions(src, where)
            cell["outputs"] = []
            cell["execution_count"] = None
        elif kind == "markdown":
            if solution and not _has_markers(src):
                cell["source"] = ANSWER_STUB
            elif _has_markers(src):
                cell["source"] = strip_solutions(src, where, markdown=True)
        cell.get("metadata", {}).pop("execution", None)
    return nb


def leaks(nb: dict) -> list:
    """Cells of a released notebook that still hold a solution (1-based indices)."""
    bad = []
    for i, cell in enumerate(nb.get("cells", [])):
        src = cell.get("source", "")
        src = "".join(src) if isinstance(src, list) else src
        solution = bool((cell.get("metadata") or {}).get("nbgrader", {}).get("solution"))
        stubbed = "NotImplementedError" in src or ANSWER_STUB in src
        if _has_markers(src) or (solution and not stubbed):
            bad.append(i + 1)
    return bad


def register(subparsers) -> None:
    p = subparsers.add_parser("release", help="write student notebooks from instructor ones",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", help="instructor notebooks")
    p.add_argument("--out", required=True, help="folder for the student notebooks")
    p.add_argument("--spec", action="append", default=[], help="an instructor spec module (.py)")
    p.add_argument("--timeout", type=float, default=60.0, help="time budget per exercise, CPU seconds")
    p.add_argument("--no-validate", action="store_true",
                   help="skip grading the solution and the stub")
    p.set_defaults(run=run)


def run(args) -> int:
    from vatutor.exercises import _core as core
    for spec in args.spec:
        core.load_spec(spec)
    out = Path(args.out)
    problems = 0
    for src in map(Path, args.sources):
        dest = out / src.name
        if dest.resolve() == src.resolve() or out.resolve() == src.resolve().parent:
            print(f"FAIL {src}: --out {out} is the source's own folder; the release would "
                  f"overwrite the instructor notebook (choose another folder)")
            problems += 1
            continue
        try:
            nb = json.loads(src.read_text(encoding="utf-8"))
            student = student_version(nb, src.name)
        except (OSError, ValueError) as e:
            print(f"FAIL {src}: {e}")
            problems += 1
            continue
        text = json.dumps(student, indent=1, ensure_ascii=False) + "\n"
        leaked = leaks(student)
        if leaked:
            print(f"FAIL {src}: cells {', '.join(map(str, leaked))} still hold a solution; "
                  f"not written")
            problems += 1
            continue
        if not args.no_validate:
            with tempfile.TemporaryDirectory() as tmp:
                trial = Path(tmp) / src.name
                trial.write_text(text, encoding="utf-8")
                bad = validate(src, trial, specs=args.spec, timeout=args.timeout)
            if bad:
                print(f"not written: {dest} ({bad} problem(s))")
                problems += bad
                continue
        out.mkdir(parents=True, exist_ok=True)
        dest.write_text(text, encoding="utf-8")
        print(f"wrote {dest}")
    print("release: OK" if not problems else f"release: {problems} problem(s)")
    return 1 if problems else 0


def validate(source, released, *, specs=(), timeout: float = 60.0, out=print) -> int:
    """Grade the solution and the stub; print one line per exercise; return #failures."""
    from vatutor.exercises import _core as core

    from .grader import Grader
    from .submission import load
    solution, stub = load("solution", [source]), load("stub", [released])
    problems = 0
    names = []
    for name in solution.exercises:
        try:
            names.append(core.get(name))
        except KeyError as e:
            out(f"  FAIL {name}: {e.args[0]}")
            problems += 1
    if not names:
        out(f"  FAIL {Path(source).name}: no known exercise cells to validate")
        return problems + 1
    grader = Grader(names, timeout=timeout, specs=specs, fork=False)   # two sandboxes: no server needed
    good, bad = grader.grade(solution), grader.grade(stub)
    for ex in names:
        s, t = good.exercises[ex.name], bad.exercises[ex.name]
        if s.points < ex.points:
            problems += 1
            out(f"  FAIL {ex.name}: the solution does not pass:\n" + _indent(s.feedback))
        elif t.points > 0:
            problems += 1
            out(f"  FAIL {ex.name}: the released stub already scores {t.points:g} points")
        else:
            out(f"  ok   {ex.name}: solution passes ({ex.points:g} points), stub fails")
    return problems


def _indent(text: str) -> str:
    return "\n".join("      " + line for line in text.splitlines())


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(prog="vatutor release")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    a = parser.parse_args(["release", *sys.argv[1:]])
    sys.exit(a.run(a))
