"""The gradebook as data, and every file made from it.

The *book* is the feedback JSON: ``{"_gradebook": meta, student: {exercise:
{points, max, feedback, cases}, "_submission": {points: 0, max: 0,
feedback, late_hours, submitted, ...}}}``. The CSV, the Canvas and Moodle
imports and the per-student feedback pages are all written from it, so
they cannot disagree; an incremental regrade merges new results into an
existing book (:func:`merge`).
"""
from __future__ import annotations

import csv
import html
import json
import time
from pathlib import Path

META = "_gradebook"
INTERNAL = "_submission"


def grader_version() -> str:
    import hashlib

    import vatutor
    here = Path(__file__).parent
    h = hashlib.sha256()
    for p in sorted(here.glob("*.py")) + [here.parent / "exercises" / "_core.py"]:
        h.update(p.read_bytes())
    return f"vatutor {getattr(vatutor, '__version__', '?')} (grading {h.hexdigest()[:10]})"


def book_of(results, exercises, grader=None, due=None, all_or_nothing=False) -> dict:
    """The book of freshly graded ``results`` (SubmissionResult list)."""
    versions = {}
    if grader is not None:
        for ex in exercises:
            versions[ex.name] = grader._prep(ex).version
    book = {META: {"grader": grader_version(), "time": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                      time.gmtime()),
                   "all_or_nothing": bool(all_or_nothing),
                   "due": due.isoformat() if due is not None else None,
                   "exercises": [{"name": ex.name, "max": float(ex.points),
                                  "spec": versions.get(ex.name, "")} for ex in exercises]}}
    for r in results:
        entry = r.as_json()
        sub = r.submission
        info = {"points": 0, "max": 0, "feedback": "\n".join(r.notes)}
        if sub is not None:
            info["files"] = [str(p) for p in sub.paths]
            info["lms"] = dict(sub.lms)
            if sub.timestamp is not None:
                info["submitted"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(sub.timestamp))
                info["submitted_from"] = sub.late_source
                if due is not None:
                    info["late_hours"] = round(max(0.0, sub.timestamp - due.timestamp()) / 3600, 2)
            elif sub.late_source:
                info["submitted_from"] = sub.late_source
            if sub.late_source == "Canvas LATE mark":
                info["late"] = True
        entry[INTERNAL] = info
        book[r.student] = entry
    return book


def merge(old: dict, new: dict) -> dict:
    """``old`` with the students and exercises graded in ``new`` replaced.

    The exercise list is old's followed by any new ones; each exercise keeps
    the spec version it was last graded with.
    """
    out = json.loads(json.dumps(old))
    meta_old, meta_new = out.get(META, {}), new[META]
    exs = {e["name"]: e for e in meta_old.get("exercises", [])}
    for e in meta_new["exercises"]:
        exs[e["name"]] = e
    out[META] = dict(meta_new, exercises=list(exs.values()),
                     history=meta_old.get("history", []) + [
                         {k: meta_old.get(k) for k in ("grader", "time")}] if meta_old else [])
    graded = [e["name"] for e in meta_new["exercises"]]
    for student, entry in new.items():
        if student == META:
            continue
        row = out.setdefault(student, {})
        for name in graded:
            if name in entry:
                row[name] = entry[name]
        if INTERNAL in entry:
            row[INTERNAL] = entry[INTERNAL]
    return out


def exercise_names(book) -> list:
    return [e["name"] for e in book[META]["exercises"]]


def students(book) -> list:
    return sorted(k for k in book if k != META)


def cell(book, student, name):
    e = book[student].get(name)
    return e["points"] if e else 0.0


def total(book, student) -> float:
    return round(sum(cell(book, student, n) for n in exercise_names(book)), 4)


def max_points(book) -> float:
    return sum(e["max"] for e in book[META]["exercises"])


def _num(x) -> str:
    return f"{round(float(x), 4):g}"


def write_json(path, book) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(book, indent=1))


def write_csv(path, book, late: bool = False) -> None:
    """``student, <exercise...>, total, max[, late_hours]``, one row per student."""
    names = exercise_names(book)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["student", *names, "total", "max"] + (["late_hours"] if late else []))
        for s in students(book):
            row = [s, *(_num(cell(book, s, n)) for n in names), _num(total(book, s)),
                   _num(max_points(book))]
            if late:
                lh = book[s].get(INTERNAL, {}).get("late_hours")
                row.append("" if lh is None else _num(lh))
            w.writerow(row)


def write_canvas(path, book, assignment: str = "vatutor") -> None:
    """Canvas gradebook import: Student, ID, SIS User ID, SIS Login ID, Section, <assignment>."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["Student", "ID", "SIS User ID", "SIS Login ID", "Section", assignment])
        w.writerow(["Points Possible", "", "", "", "", _num(max_points(book))])
        for s in students(book):
            lms = book[s].get(INTERNAL, {}).get("lms", {})
            w.writerow([lms.get("name") or s, lms.get("canvas_id", ""), lms.get("sis_id", s),
                        lms.get("sis_login", ""), lms.get("section", ""), _num(total(book, s))])


def write_moodle(path, book) -> None:
    """Moodle's offline grading worksheet (Assignment > Upload grading worksheet)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["Identifier", "Full name", "Email address", "Grade", "Maximum Grade",
                    "Feedback comments"])
        for s in students(book):
            lms = book[s].get(INTERNAL, {}).get("lms", {})
            ident = f"Participant {lms['moodle_id']}" if lms.get("moodle_id") else s
            summary = "; ".join(f"{n}: {_num(cell(book, s, n))}/{_num(e['max'])}"
                                for n, e in ((e["name"], e) for e in book[META]["exercises"]))
            w.writerow([ident, lms.get("name", s), lms.get("email", ""), _num(total(book, s)),
                        _num(max_points(book)), summary])


# ---------------------------------------------------------------- feedback pages

def feedback_markdown(book, student) -> str:
    """One student's feedback: every exercise, its points, each case and why it failed.

    Hidden cases show their name and verdict; their messages never carry
    expected values (the grader leaves them out unless the spec allows).
    """
    entry = book[student]
    lines = [f"# Feedback for {student}", "",
             f"**Total: {_num(total(book, student))} / {_num(max_points(book))} points**", ""]
    info = entry.get(INTERNAL, {})
    if info.get("late_hours"):
        lines += [f"Submitted {info.get('submitted')}: {info['late_hours']:g} hours late.", ""]
    for e in book[META]["exercises"]:
        r = entry.get(e["name"])
        lines.append(f"## {e['name']}: {_num(r['points'] if r else 0)} / {_num(e['max'])}")
        lines.append("")
        if r and r.get("cases"):
            for c in r["cases"]:
                tag = "hidden case" if c.get("hidden") else "case"
                mark = "passed" if c["passed"] else "failed"
                why = "" if c["passed"] else f": {c['message']}"
                lines.append(f"- {tag} *{c['name']}* ({_num(c['points'])}/{_num(c['max'])}): "
                             f"{mark}{why}")
        elif r:
            lines += ["```", r.get("feedback", ""), "```"]
        else:
            lines.append("- not graded")
        lines.append("")
    if info.get("feedback"):
        lines += ["## Notes", ""] + [f"- {n}" for n in info["feedback"].splitlines()] + [""]
    return "\n".join(lines)


def feedback_html(book, student) -> str:
    entry = book[student]
    parts = [f"<!doctype html><meta charset='utf-8'><title>Feedback: {html.escape(student)}"
             f"</title><body style='font-family:sans-serif;max-width:50em'>",
             f"<h1>Feedback for {html.escape(student)}</h1>",
             f"<p><b>Total: {_num(total(book, student))} / {_num(max_points(book))} points</b></p>"]
    info = entry.get(INTERNAL, {})
    for e in book[META]["exercises"]:
        r = entry.get(e["name"])
        pts = r["points"] if r else 0
        color = "#1a7f37" if pts >= e["max"] else "#b35900"
        parts.append(f"<h2 style='color:{color}'>{html.escape(e['name'])}: {_num(pts)} / "
                     f"{_num(e['max'])}</h2><ul>")
        if r and r.get("cases"):
            for c in r["cases"]:
                tag = "hidden case" if c.get("hidden") else "case"
                why = "" if c["passed"] else f": {html.escape(c['message'])}"
                parts.append(f"<li>{'&#10004;' if c['passed'] else '&#10008;'} {tag} "
                             f"<i>{html.escape(c['name'])}</i> ({_num(c['points'])}/"
                             f"{_num(c['max'])}){why}</li>")
        elif r:
            parts.append(f"<li><pre>{html.escape(r.get('feedback', ''))}</pre></li>")
        parts.append("</ul>")
    if info.get("feedback"):
        parts.append("<h2>Notes</h2><ul>" + "".join(
            f"<li>{html.escape(n)}</li>" for n in info["feedback"].splitlines()) + "</ul>")
    return "\n".join(parts) + "</body>"


def write_feedback_pages(folder, book) -> list:
    """``folder/<student>.html`` and ``.md`` for every student; returns the HTML paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for s in students(book):
        safe = "".join(ch if ch.isalnum() or ch in "-_.@ " else "_" for ch in s)
        (folder / f"{safe}.md").write_text(feedback_markdown(book, s), encoding="utf-8")
        p = folder / f"{safe}.html"
        p.write_text(feedback_html(book, s), encoding="utf-8")
        out.append(p)
    return out
