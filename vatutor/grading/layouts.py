"""Which files belong to which student: submission layouts and the roster.

Layouts understood (``discover`` tells them apart; ``layout=`` forces one):

====================  =====================================================  ================
layout                on disk                                                student id
====================  =====================================================  ================
class folder          ``subs/alice/*.ipynb``, ``subs/bob.ipynb``             folder / file name
student folders       ``vatutor grade subs/*`` (several folders passed)      each folder's name
one student folder    ``vatutor grade subs/alice`` (notebooks named like     the folder's name
                      the released lecture, or ``submitted/<student>``)
flat notebooks        ``alice.ipynb bob.ipynb``                              file name
nbgrader exchange     ``course/submitted/<student>/<assignment>/*.ipynb``    ``<student>``
                      (pass ``course/`` or ``course/submitted/``)
Canvas bulk download  ``smithalice_12345_678901_03_lbs.ipynb`` (``_LATE_``,   roster, else
                      resubmissions ``..._03_lbs-1.ipynb``: the latest kept)  ``smithalice``
Moodle bulk download  ``Alice Smith_12345_assignsubmission_file_/x.ipynb``   roster, else
                      (folders or flat files)                                ``Alice Smith``
====================  =====================================================  ================

A roster (``--roster roster.csv``) has a header with ``student`` (the id
written to the gradebook) and any of ``name``, ``email``, ``canvas_id``,
``moodle_id``, ``sis_id``, ``sis_login``, ``section`` and ``aliases``
(``;``-separated other names). A submission matches an entry by the id, the
Canvas user id, the Moodle participant id, an alias, or the name (also
written ``smithalice`` as Canvas does). Every roster entry gets a row, also
without a submission. Two submissions that map to one student id are an
error naming both paths, never a merge; every folder gets a row, also one
holding only a PDF.
"""
from __future__ import annotations

import csv
import dataclasses
import re
from datetime import datetime, timezone
from pathlib import Path

from .submission import Submission, load

CANVAS = re.compile(r"^(?P<login>[a-z0-9]+?)(?P<late>_late)?_(?P<uid>\d+)_(?P<sid>\d+)_"
                    r"(?P<file>.+?)(?:-(?P<n>\d+))?(?P<ext>\.[^.]+)?$", re.IGNORECASE)
MOODLE = re.compile(r"^(?P<name>.+?)_(?P<pid>\d+)_assignsubmission_(?:file|onlinetext)_?"
                    r"(?P<file>.*)$")
SKIP_DIRS = {".ipynb_checkpoints", "__pycache__", "__MACOSX"}


class LayoutError(ValueError):
    """Submissions cannot be told apart (two map to one student)."""


@dataclasses.dataclass
class RosterEntry:
    student: str
    name: str = ""
    email: str = ""
    canvas_id: str = ""
    moodle_id: str = ""
    sis_id: str = ""
    sis_login: str = ""
    section: str = ""
    aliases: tuple = ()


def _norm(text: str) -> str:
    return re.sub(r"[^a-z0-9]", "", text.lower())


class Roster:
    """Students of the class, read from a CSV file (see the module docstring)."""

    def __init__(self, entries):
        self.entries = list(entries)
        ids = [e.student for e in self.entries]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise LayoutError(f"the roster lists student id(s) {', '.join(dup)} more than once")

    @classmethod
    def read(cls, path) -> "Roster":
        path = Path(path)
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            raise LayoutError(f"the roster {path} has no students")
        fields = {k.strip().lower(): k for k in rows[0] if k}
        key = fields.get("student") or fields.get("id")
        if key is None:
            raise LayoutError(f"the roster {path} needs a 'student' column (the id written to "
                              f"the gradebook); it has: {', '.join(rows[0])}")
        entries = []
        for row in rows:
            get = lambda c: (row.get(fields[c]) or "").strip() if c in fields else ""  # noqa: E731
            if not (row.get(key) or "").strip():
                continue
            entries.append(RosterEntry(
                student=row[key].strip(), name=get("name"), email=get("email"),
                canvas_id=get("canvas_id"), moodle_id=get("moodle_id"), sis_id=get("sis_id"),
                sis_login=get("sis_login"), section=get("section"),
                aliases=tuple(a.strip() for a in get("aliases").split(";") if a.strip())))
        return cls(entries)

    def match(self, key: str, uid: str = "", kind: str = "") -> RosterEntry | None:
        """The entry a submission named ``key`` (with an LMS id ``uid``) belongs to."""
        for e in self.entries:
            if uid and uid in ((e.canvas_id,) if kind == "canvas" else
                               (e.moodle_id,) if kind == "moodle" else (e.canvas_id, e.moodle_id)):
                return e
        nk = _norm(key)
        for e in self.entries:
            names = [e.student, e.sis_id, e.sis_login, e.email.split("@")[0], *e.aliases]
            if e.name:
                parts = e.name.split()
                names += [e.name, "".join(parts[-1:] + parts[:-1])]   # Canvas: smithalice
            if nk and nk in {_norm(n) for n in names if n}:
                return e
        return None


@dataclasses.dataclass
class _Entry:
    key: str                    # the student key before the roster
    origin: Path                # the folder or file it came from
    files: list                 # notebooks
    others: list                # other files found (names)
    kind: str = ""              # canvas | moodle | nbgrader | ""
    uid: str = ""
    late_flag: bool = False


def _notebooks_in(folder: Path) -> tuple:
    nbs, others = [], []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).parts
        if any(part.startswith(".") or part in SKIP_DIRS for part in rel) or not p.is_file():
            continue
        (nbs if p.suffix == ".ipynb" else others).append(p)
    return nbs, others


def _real_dirs(folder: Path) -> list:
    return [d for d in sorted(folder.iterdir()) if d.is_dir() and not d.name.startswith(".")
            and d.name not in SKIP_DIRS]


def _looks_like_student_folder(folder: Path, released) -> bool:
    if folder.parent.name == "submitted":
        return True
    if MOODLE.match(folder.name):
        return True
    nbs = [p for p in folder.iterdir() if p.suffix == ".ipynb"]
    if _real_dirs(folder):
        return False
    stems = [re.sub(r"-\d+$", "", p.stem) for p in nbs]
    if any(s in released for s in stems) or any(re.match(r"\d{2}_", s) for s in stems):
        return True
    return any(s.lower().startswith("untitled") for s in stems)


def _class_entries(folder: Path) -> list:
    if (folder / "submitted").is_dir():
        folder = folder / "submitted"
    entries = []
    for child in sorted(folder.iterdir()):
        if child.name.startswith(".") or child.name in SKIP_DIRS:
            continue
        if child.is_dir():
            nbs, others = _notebooks_in(child)
            entries.append(_folder_entry(child, nbs, others,
                                         "nbgrader" if folder.name == "submitted" else ""))
        elif child.suffix == ".ipynb":
            entries.append(_file_entry(child))
        elif CANVAS.match(child.name) or MOODLE.match(child.name):
            e = _file_entry(child)
            e.files, e.others = [], [child]
            entries.append(e)
    return entries


def _folder_entry(folder: Path, nbs, others, kind="") -> _Entry:
    m = MOODLE.match(folder.name)
    if m:
        return _Entry(m.group("name"), folder, nbs, others, "moodle", m.group("pid"))
    return _Entry(folder.name, folder, nbs, others, kind)


def _file_entry(path: Path) -> _Entry:
    m = MOODLE.match(path.name)
    if m:
        return _Entry(m.group("name"), path, [path], [], "moodle", m.group("pid"))
    m = CANVAS.match(path.name)
    if m and path.suffix == ".ipynb" or (m and path.suffix != ".ipynb"):
        return _Entry(m.group("login"), path, [path], [], "canvas", m.group("uid"),
                      bool(m.group("late")))
    return _Entry(path.stem, path, [path], [])


def _entries(paths, released, layout: str) -> list:
    paths = [Path(p) for p in paths]
    for p in paths:
        if not p.exists():
            raise FileNotFoundError(f"no such submission: {p}")
    entries = []
    for p in paths:
        if p.is_file():
            e = _file_entry(p)
            if p.suffix != ".ipynb":
                e.files, e.others = [], [p]
            entries.append(e)
            continue
        if layout == "class":
            student = False
        elif layout == "student":
            student = True
        elif (p / "submitted").is_dir() or p.name == "submitted":
            student = False
        elif len(paths) > 1:
            student = True                       # the shell-glob form: subs/*
        else:
            student = _looks_like_student_folder(p, released)
        if student:
            nbs, others = _notebooks_in(p)
            entries.append(_folder_entry(p, nbs, others,
                                         "nbgrader" if p.parent.name == "submitted" else ""))
        else:
            entries.extend(_class_entries(p))
    return entries


def _resubmissions(files: list) -> tuple:
    """Canvas files of one student: keep the latest resubmission of each file."""
    best, dropped = {}, []
    for f in files:
        m = CANVAS.match(f.name)
        base, n = (m.group("file"), int(m.group("n") or 0)) if m else (f.name, 0)
        if base in best and best[base][0] >= n:
            dropped.append(f)
            continue
        if base in best:
            dropped.append(best[base][1])
        best[base] = (n, f)
    return [f for _, f in sorted(best.values(), key=lambda t: t[1].name)], dropped


def _timestamp(entry: _Entry):
    """(epoch seconds, source) of the submission: nbgrader's timestamp.txt, else file times."""
    root = entry.origin if entry.origin.is_dir() else None
    if root is not None:
        for t in sorted(root.rglob("timestamp.txt")):
            try:
                return parse_time(t.read_text().strip()).timestamp(), "timestamp.txt"
            except (OSError, ValueError):
                pass
    if entry.kind in ("canvas", "moodle"):
        return None, ""      # a bulk download's file times are the download's, not the student's
    times = [f.stat().st_mtime for f in entry.files + entry.others if f.exists()]
    return (max(times), "file time") if times else (None, "")


def parse_time(text: str) -> datetime:
    """A time like nbgrader's ``2016-01-30 15:30:10.123 UTC`` or ISO 8601; naive = UTC."""
    text = text.strip().replace(" UTC", "").replace("Z", "+00:00")
    for fmt in (None, "%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S", "%Y-%m-%d %H:%M", "%Y-%m-%d"):
        try:
            t = datetime.fromisoformat(text) if fmt is None else datetime.strptime(text, fmt)
        except ValueError:
            continue
        return t if t.tzinfo else t.replace(tzinfo=timezone.utc)
    raise ValueError(f"cannot read the time {text!r} (use e.g. 2026-03-01T23:59 or "
                     f"'2026-03-01 23:59:00 UTC')")


def discover(paths, *, roster: Roster | None = None, released=(), layout: str = "auto") -> list:
    """One :class:`Submission` per student named by ``paths`` (and per roster entry).

    released: stems of the released lecture notebooks (for telling a student
        folder from a class folder and a lecture notebook from a stray copy).
    layout: "auto", "class" (each path is a class folder) or "student" (each
        folder is one student).
    Raises LayoutError when two submissions map to the same student id.
    """
    released = set(released)
    groups = {}       # student id -> [entries]
    roster_of = {}
    for e in _entries(paths, released, layout):
        sid, note = e.key, ""
        if roster is not None:
            r = roster.match(e.key, e.uid, e.kind)
            if r is None:
                note = (f"not on the roster (submitted as {e.origin.name}); graded under "
                        f"the name {e.key!r}")
            else:
                sid = r.student
                roster_of[sid] = r
        groups.setdefault(sid, []).append((e, note))
    subs = []
    for sid, members in sorted(groups.items()):
        kinds = {e.kind for e, _ in members}
        origins = {e.origin for e, _ in members}
        lms_files = len(kinds) == 1 and kinds <= {"canvas", "moodle"} and all(
            o.is_file() for o in origins)      # one student's files in a flat bulk download
        if len(members) > 1 and not lms_files:
            where = ", ".join(str(e.origin) for e, _ in members)
            raise LayoutError(f"two submissions would both be student {sid!r}: {where}; "
                              f"rename one, or give a --roster that tells them apart")
        files = [f for e, _ in members for f in e.files]
        dropped = []
        if kinds == {"canvas"}:
            files, dropped = _resubmissions(files)
        sub = load(sid, files, released)
        first = members[0][0]
        sub.lms = {f"{first.kind}_id": first.uid} if first.kind in ("canvas", "moodle") else {}
        if first.kind == "moodle":
            sub.lms["name"] = first.key
        if sid in roster_of:
            sub.lms.update({k: v for k, v in dataclasses.asdict(roster_of[sid]).items()
                            if v and k not in ("student", "aliases")})
        sub.notes += [n for _, n in members if n]
        if dropped:
            sub.notes.append("older resubmission(s) not graded: "
                             + ", ".join(f.name for f in dropped))
        others = [o.name for e, _ in members for o in e.others]
        if not files:
            sub.notes = [n for n in sub.notes if n != "no notebook found in the submission"]
            sub.notes.append("no notebook (.ipynb) was submitted" +
                             (f"; found: {', '.join(others[:8])}" if others else
                              "; the submission is empty"))
        stamps = [_timestamp(e) for e, _ in members]
        stamps = [s for s in stamps if s[0] is not None]
        if stamps:
            sub.timestamp, sub.late_source = max(stamps)
        if any(e.late_flag for e, _ in members):
            sub.late_source = "Canvas LATE mark"
        subs.append(sub)
    if roster is not None:
        have = {s.student for s in subs}
        for r in roster.entries:
            if r.student not in have:
                sub = Submission(r.student, [])
                sub.lms = {k: v for k, v in dataclasses.asdict(r).items()
                           if v and k not in ("student", "aliases")}
                sub.notes.append("no submission found for this student")
                subs.append(sub)
    return sorted(subs, key=lambda s: s.student)
