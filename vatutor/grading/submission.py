"""Reading submissions: which code of a student's notebook is graded.

Three kinds of code are taken from a notebook: the exercise cells (found by
their ``# Exercise NN.name`` heading line, see
:func:`vatutor.exercises.notebook.find_exercise_cells`), the top-level
``import`` statements of the other code cells, and their top-level
*definitions*: ``def``, ``class`` and assignments whose right-hand side
calls nothing (``EPS = 1e-6``, ``AXES = (0, 1)``), so a helper function
written in another cell works in the grader as it did in the notebook.
Nothing else runs (no calls, no demos, no training). Everything here only
parses (``ast``); student code is never executed in this process.

Which files belong to which student is :mod:`.layouts`' business; this
module turns one student's notebooks into a :class:`Submission`. When two
of them define the same exercise, the notebook named like the released
lecture wins over a stray copy (``Untitled.ipynb``), then one whose cell is
not the untouched stub, then the newest file; the feedback says so.
"""
from __future__ import annotations

import ast
import dataclasses
import json
import re
from pathlib import Path

from vatutor.exercises.notebook import cell_source, find_exercise_cells

_MAGIC = re.compile(r"^\s*[%!]")
_STUB = re.compile(r"^\s*raise\s+NotImplementedError", re.MULTILINE)


@dataclasses.dataclass
class ExerciseSource:
    name: str
    source: str
    where: str                  # "alice.ipynb, cell 7"
    syntax_error: str = ""      # a message for the student, if the cell does not parse
    path: Path | None = None


@dataclasses.dataclass
class Submission:
    """The gradable code of one student."""
    student: str
    paths: list
    imports: list = dataclasses.field(default_factory=list)     # statement sources
    helpers: list = dataclasses.field(default_factory=list)     # (where, source) definitions
    exercises: dict = dataclasses.field(default_factory=dict)   # name -> ExerciseSource
    errors: list = dataclasses.field(default_factory=list)      # unreadable notebooks
    notes: list = dataclasses.field(default_factory=list)       # non-fatal remarks
    timestamp: float | None = None                              # submission time (epoch s)
    late_source: str = ""                                       # where the time came from
    lms: dict = dataclasses.field(default_factory=dict)         # roster / LMS fields

    @property
    def unreadable(self) -> bool:
        """True when no notebook of the submission could be read at all."""
        return bool(self.errors) and not self.exercises and not self.imports


def strip_magics(source: str) -> str:
    """IPython ``%magic`` and ``!shell`` lines become blank (line numbers are kept)."""
    return "\n".join("" if _MAGIC.match(line) else line for line in source.split("\n"))


def read_notebook(path) -> dict:
    """The notebook at ``path`` as a dict; ValueError with a clear message if it is not one."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path.name} is not a text file (not UTF-8)") from None
    try:
        nb = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path.name} is not a valid notebook: its JSON is broken at "
                         f"line {e.lineno}, column {e.colno} ({e.msg}); was it edited "
                         f"outside Jupyter or saved half-way?") from None
    if not isinstance(nb, dict) or not isinstance(nb.get("cells"), list):
        raise ValueError(f"{path.name} is not a notebook: it has no list of cells")
    return nb


def _calls_something(node) -> bool:
    """True if evaluating ``node`` calls anything (lambda bodies are not evaluated)."""
    stack = [node]
    while stack:
        n = stack.pop()
        if isinstance(n, (ast.Call, ast.Await, ast.Yield, ast.YieldFrom, ast.NamedExpr)):
            return True
        if isinstance(n, ast.Lambda):
            stack.extend(n.args.defaults + [d for d in n.args.kw_defaults if d is not None])
            continue
        stack.extend(ast.iter_child_nodes(n))
    return False


def _definitions(source: str):
    """(imports, definitions) of one non-exercise cell: statement sources, in order."""
    clean = strip_magics(source)
    try:
        tree = ast.parse(clean)
    except SyntaxError:
        return [], []
    imports, defs = [], []
    for node in tree.body:
        seg = ast.get_source_segment(clean, node, padded=True) or ""
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            if not (isinstance(node, ast.ImportFrom) and node.module == "__future__"):
                imports.append(seg.strip())
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if node.decorator_list:   # decorators run at definition time: keep their lines
                first = min(d.lineno for d in node.decorator_list)
                seg = "\n".join(clean.split("\n")[first - 1:node.end_lineno])
            defs.append(seg)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if (all(isinstance(t, (ast.Name, ast.Tuple)) for t in targets)
                    and not _calls_something(node.value)):
                defs.append(seg.strip())
    return [s for s in imports if s], [s for s in defs if s.strip()]


def _syntax_error(source: str, where: str) -> str:
    try:
        ast.parse(strip_magics(source))
    except SyntaxError as e:
        text = (e.text or "").rstrip("\n")
        line = f"\n    {text.strip()}" if text.strip() else ""
        return f"syntax error in {where}, line {e.lineno}: {e.msg}{line}"
    return ""


def _matches_release(path: Path, exercise: str, released) -> bool:
    """Is ``path`` named like the released notebook of ``exercise``'s lecture?

    Canvas and Moodle prefixes and a resubmission suffix ``-1`` are allowed.
    """
    stem = re.sub(r"-\d+$", "", path.stem)
    lecture = exercise.split(".", 1)[0]
    names = [n for n in released if n.split("_", 1)[0] == lecture]
    if names:
        return any(stem == n or stem.endswith("_" + n) for n in names)
    return bool(re.search(rf"(^|_){lecture}_", stem))


def load(student: str, notebooks, released=()) -> Submission:
    """Parse ``notebooks`` (paths) into the :class:`Submission` of ``student``.

    released: stems of the released lecture notebooks ("03_body_models_and_lbs"),
        to prefer over stray copies when two notebooks define one exercise.
    """
    sub = Submission(student, [Path(p) for p in notebooks])
    candidates = {}   # exercise -> [(rank key, ExerciseSource)]
    for order, path in enumerate(sub.paths):
        try:
            nb = read_notebook(path)
        except (OSError, ValueError) as e:
            sub.errors.append(str(e))
            continue
        cells = find_exercise_cells(nb)
        exercise_idx = {c.index for c in cells}
        for i, cell in enumerate(nb["cells"]):
            if (i not in exercise_idx and isinstance(cell, dict)
                    and cell.get("cell_type") == "code"):
                imports, defs = _definitions(cell_source(cell))
                for stmt in imports:
                    if stmt not in sub.imports:
                        sub.imports.append(stmt)
                for d in defs:
                    sub.helpers.append((f"{path.name}, cell {i + 1}", d))
        try:
            mtime = path.stat().st_mtime
        except OSError:
            mtime = 0.0
        for c in cells:
            where = f"{path.name}, cell {c.index + 1} (Exercise {c.name})"
            src = ExerciseSource(c.name, strip_magics(c.source), where,
                                 _syntax_error(c.source, where), path)
            stub = bool(_STUB.search(c.source))
            key = (_matches_release(path, c.name, released), not stub, mtime, -order)
            candidates.setdefault(c.name, []).append((key, src))
    for name, options in candidates.items():
        options.sort(key=lambda kv: kv[0], reverse=True)
        sub.exercises[name] = options[0][1]
        if len({o[1].path for o in options}) > 1:
            others = ", ".join(o[1].path.name for o in options[1:])
            sub.notes.append(f"Exercise {name} is defined in several notebooks; graded the one "
                             f"in {options[0][1].path.name} (also in: {others})")
    sub.exercises = dict(sorted(sub.exercises.items()))
    if not sub.paths:
        sub.notes.append("no notebook found in the submission")
    elif not sub.exercises and not sub.errors:
        sub.notes.append("no exercise cells found: an exercise cell has a comment line "
                         "like '# Exercise 03.lbs (3 points)'")
    return sub


def discover(paths, **kwargs) -> list:
    """Submissions named by ``paths``; see :func:`vatutor.grading.layouts.discover`."""
    from .layouts import discover as _discover
    return _discover(paths, **kwargs)
