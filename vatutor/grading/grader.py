"""Grading one submission: the parent's side of the sandbox.

For each submission one sandbox process is started; it executes the
submission's import lines, then each exercise cell (notebook order, each
under the exercise's wall-time budget), then, exercise by exercise, calls
the student function on every case sent by the parent. Reference outputs
are computed once per grader process, in this process, and :func:`judge`
compares them here. If the child hangs, crashes or corrupts the channel,
only the exercise being run loses its points; a fresh sandbox is started
for the rest (a cell whose *top-level* code hung or crashed is left out of
the fresh one).

Scoring is per case (partial credit), like ``check()``: each visible and
hidden case carries its share of the exercise's points (the cases'
``weight``); ``all_or_nothing=True`` gives the points only when every case
passes. Calling the library's own reference for the exercise scores 0
whatever the outputs. Before the exercise cells, the sandbox runs the
notebook's imports and its top-level definitions (``def``, ``class``,
call-free assignments) from the other cells, so helpers work as in the
notebook.
"""
from __future__ import annotations

import dataclasses
import threading
import time
import weakref

import torch

from vatutor.exercises import _core as core

from . import channel
from .forkserver import ForkServer, ForkServerError
from .sandbox import Sandbox, SandboxError
from .submission import Submission

INTERNAL = "_submission"   # key of submission-level notes in the feedback JSON


@dataclasses.dataclass
class ExerciseResult:
    name: str
    points: float
    max_points: float
    feedback: str
    verdicts: list = dataclasses.field(default_factory=list)
    cases: list = dataclasses.field(default_factory=list)   # per-case dicts (feedback pages)

    @property
    def passed(self) -> bool:
        return self.points >= self.max_points > 0


@dataclasses.dataclass
class SubmissionResult:
    student: str
    exercises: dict                      # name -> ExerciseResult, in grading order
    notes: list = dataclasses.field(default_factory=list)
    seconds: float = 0.0
    submission: object = None            # the Submission graded (paths, time, LMS ids)

    @property
    def total(self) -> float:
        return sum(r.points for r in self.exercises.values())

    @property
    def max_points(self) -> float:
        return sum(r.max_points for r in self.exercises.values())

    def as_json(self) -> dict:
        out = {n: {"points": r.points, "max": r.max_points, "feedback": r.feedback,
                   "cases": r.cases} for n, r in self.exercises.items()}
        if self.notes:   # no points here: summing the entries gives the total
            out[INTERNAL] = {"points": 0, "max": 0, "feedback": "\n".join(self.notes)}
        return out


class _Prepared:
    """An exercise's cases, encoded for the wire, with the reference's results.

    Built with torch at one thread, as the sandbox runs the student's code:
    a matrix product splits its sums differently on two threads, and a case
    that trains a network (01.udf_to_points) amplifies that last-bit change
    into a different answer (one point more or less near a threshold).
    """

    def __init__(self, ex: core.Exercise):
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            self._build(ex)
        finally:
            torch.set_num_threads(threads)

    def _build(self, ex: core.Exercise):
        self.exercise = ex
        self.items = []
        visible = len(ex.cases())
        self.hidden = []
        for i, case in enumerate(ex.all_cases(hidden=True)):
            self.hidden.append(i >= visible)
            arrays = []
            wire = {"name": case.name, "args": channel.encode(tuple(case.args), arrays),
                    "kwargs": channel.encode(dict(case.kwargs), arrays),
                    "grad_args": list(case.grad_args)}
            self.items.append((case, core.run_case(ex.reference, case), wire, arrays))
        self.points = core.case_points(ex, [it[0] for it in self.items])
        self.version = spec_version(ex, self.items)


WALL_FACTOR, WALL_SLACK = 4.0, 30.0   # wall-time backstop of a CPU-second limit


def wall_backstop(cpu_seconds: float) -> float:
    """Wall seconds to wait for work limited to ``cpu_seconds`` CPU seconds."""
    return WALL_FACTOR * cpu_seconds + WALL_SLACK


class Grader:
    """Grades submissions against a fixed list of exercises.

    timeout: time budget of one exercise in the sandbox, in CPU seconds of the
        sandbox (one torch thread): running its cell plus all its cases. Each
        case is also limited by the spec's ``time_limit`` ("too slow"), in
        min(wall, CPU) seconds as check() judges it. CPU time is what a busy
        grading machine does not stretch; a wall-time backstop of
        ``WALL_FACTOR`` x the limit + ``WALL_SLACK`` s stops code that sleeps
        or hangs.
    memory_mb: memory the student code may use on top of python+torch.
    specs: instructor spec files, loaded in the sandbox too.
    """

    def __init__(self, exercises, *, timeout: float = 60.0, memory_mb: int = 2048, specs=(),
                 all_or_nothing: bool = False, trap_references: bool = True, fork: bool = True):
        self.exercises = list(exercises)
        self.trap_references = bool(trap_references)   # False only to run references themselves
        self.all_or_nothing = bool(all_or_nothing)
        self.timeout = float(timeout)
        self.memory_mb = int(memory_mb)
        self.specs = list(specs)
        self._prepared = {}
        self._lock = threading.Lock()
        self.fork = bool(fork)
        self._forkserver = None

    def forkserver(self):
        """The fork server shared by this grader's sandboxes (started once), or None.

        None when ``fork`` is off or the server cannot start: each sandbox then
        execs its own python, which is slower (about 1.9 CPU s of imports each) but the same.
        """
        if not self.fork:
            return None
        with self._lock:
            if self._forkserver is None or not self._forkserver.alive:
                try:
                    self._forkserver = ForkServer().start()
                    weakref.finalize(self, self._forkserver.close)
                except (ForkServerError, OSError):
                    self.fork = False
                    self._forkserver = None
            return self._forkserver

    def close(self) -> None:
        """Stop the fork server (it also stops by itself when the grader's process ends)."""
        with self._lock:
            if self._forkserver is not None:
                self._forkserver.close()
                self._forkserver = None

    def prepare(self) -> None:
        """Generate every case and run the references now (done lazily otherwise)."""
        for ex in self.exercises:
            self._prep(ex)

    def _prep(self, ex) -> _Prepared:
        with self._lock:
            if ex.name not in self._prepared:
                self._prepared[ex.name] = _Prepared(ex)
            return self._prepared[ex.name]

    # ------------------------------------------------------------ one submission
    def grade(self, sub: Submission) -> SubmissionResult:
        """Grade ``sub``; never raises for anything the submission does."""
        t0 = time.monotonic()
        result = SubmissionResult(sub.student, {}, notes=list(sub.errors) + list(sub.notes))
        result.submission = sub
        names = {ex.name for ex in self.exercises}
        for name in sub.exercises:
            if name not in names:
                try:
                    core.get(name)
                    result.notes.append(f"Exercise {name} is not part of this grading run; "
                                        f"its cell was not graded")
                except KeyError as e:
                    result.notes.append(f"the heading '# Exercise {name}' names an unknown "
                                        f"exercise: {e.args[0]}")
        todo = []
        for ex in self.exercises:
            src = sub.exercises.get(ex.name)
            if src is None:
                why = ("; ".join(sub.errors) if sub.unreadable else
                       f"no exercise cell found for {ex.name} (a code cell whose first line "
                       f"is '# Exercise {ex.name}')")
                self._fail(result, ex, why)
            elif src.syntax_error:
                self._fail(result, ex, src.syntax_error)
            else:
                todo.append(ex)
        if todo:
            self._run(sub, todo, result)
        order = {ex.name: i for i, ex in enumerate(self.exercises)}
        result.exercises = dict(sorted(result.exercises.items(), key=lambda kv: order[kv[0]]))
        result.seconds = time.monotonic() - t0
        return result

    def _fail(self, result, ex, message, verdicts=None):
        verdicts = verdicts or [core.Verdict("setup", False, message)]
        text = core.Report(ex.name, verdicts, 0.0, ex.points).text()
        if message and verdicts[-1].message != message:
            text += "\n  " + message
        result.exercises[ex.name] = ExerciseResult(ex.name, 0.0, ex.points, text, verdicts)

    def _run(self, sub: Submission, todo: list, result: SubmissionResult) -> None:
        cells = [s for s in sub.exercises.values() if not s.syntax_error]
        skip = {}              # cell name -> why its top-level code is left out
        cell_errors = {}       # cell name -> error raised by its top-level code
        pending = list(todo)
        first = True
        while pending:
            try:
                sandbox = Sandbox(memory_mb=self.memory_mb, specs=self.specs,
                                  exercises=[ex.name for ex in self.exercises]
                                  if self.trap_references else [],
                                  cpu_seconds=int(self.timeout * (len(pending) + 2) + 60),
                                  forkserver=self.forkserver()).start()
            except (SandboxError, OSError) as e:
                for ex in pending:
                    self._fail(result, ex, f"internal error: could not start the sandbox ({e})")
                return
            try:
                restart = self._session(sandbox, sub, cells, skip, cell_errors, pending,
                                        result, first)
            finally:
                sandbox.close()
            first = False
            if not restart:
                break

    def _session(self, sandbox, sub, cells, skip, cell_errors, pending, result, first) -> bool:
        """Run what is pending in one sandbox; True if it died and more is left."""
        try:
            reply, _ = sandbox.request({"op": "imports", "statements": sub.imports},
                                       timeout=wall_backstop(self.timeout))
            if first:
                result.notes.extend(f"import failed: {e}" for e in reply.get("errors", []))
        except SandboxError as e:
            for ex in list(pending):
                self._fail(result, ex, f"the notebook's import lines did not run: {e.message}")
            pending.clear()
            return False
        failed = []            # (where, source, message) of definitions that raised
        if "<definitions>" not in skip:
            for where, source in sub.helpers:
                try:
                    reply, _ = sandbox.request(self._exec(f"<{where}>", source),
                                               timeout=wall_backstop(self.timeout))
                    if not reply.get("ok"):
                        failed.append((where, source, reply.get("message", "")))
                except SandboxError as e:
                    skip["<definitions>"] = e.message
                    result.notes.append(f"the definitions outside the exercise cells were left "
                                        f"out: running `{_first_line(source)}` ({where}) stopped "
                                        f"the grader ({e.message})")
                    return True
        for cell in cells:
            if cell.name in skip:
                continue
            filename = f"<cell {cell.name}>"
            try:
                reply, _ = sandbox.request(self._exec(filename, cell.source),
                                           timeout=wall_backstop(self.timeout))
                if reply.get("timeout"):
                    skip[cell.name] = (f"running the exercise cell ({cell.where}) did not finish "
                                       f"within the time limit of {self.timeout:g} CPU seconds "
                                       f"(an infinite loop at the top level?)")
                elif not reply.get("ok"):
                    cell_errors[cell.name] = reply.get("message", "")
            except SandboxError as e:
                what = (f"did not finish within {wall_backstop(self.timeout):g} s of wall time "
                        f"(waiting or sleeping at the top level?)"
                        if e.kind == "timeout" else f"stopped the grader: {e.message}")
                skip[cell.name] = f"running the exercise cell ({cell.where}) {what}"
                return True
        failed = self._retry_definitions(sandbox, failed)
        if first:
            self._note_definitions(result, failed)
        for ex in list(pending):
            if ex.name in skip:
                self._fail(result, ex, skip[ex.name])
            elif ex.name in cell_errors:
                self._fail(result, ex, f"the exercise cell raised an error when run: "
                                       f"{cell_errors[ex.name]}")
            else:
                died = self._grade_exercise(sandbox, ex, result)
                pending.remove(ex)
                if died:
                    return bool(pending)
                continue
            pending.remove(ex)
        return False

    def _exec(self, filename: str, source: str) -> dict:
        """The sandbox message that runs ``source`` within the exercise budget's CPU seconds."""
        return {"op": "exec", "filename": filename, "source": source, "cpu_limit": self.timeout}

    def _retry_definitions(self, sandbox, failed: list) -> list:
        """Run the definitions that failed once more, now that the exercise cells ran
        (a constant may use an exercise's function); those that still fail."""
        still = []
        for where, source, message in failed:
            try:
                reply, _ = sandbox.request(self._exec(f"<{where}>", source),
                                           timeout=wall_backstop(self.timeout))
            except SandboxError as e:
                still.append((where, source, e.message))
                break
            if not reply.get("ok"):
                still.append((where, source, reply.get("message", message)))
        return still

    @staticmethod
    def _note_definitions(result, failed: list) -> None:
        """One note for lines that use results of code the grader never runs, one per other error."""
        unrun = [(w, src) for w, src, msg in failed if msg.startswith(_UNRUN_RESULTS)]
        if unrun:
            where, src = unrun[0]
            more = f" and {len(unrun) - 1} more" if len(unrun) > 1 else ""
            result.notes.append(f"{len(unrun)} line(s) outside the exercise cells use results of "
                                f"code the grader does not run (e.g. `{_first_line(src)}` in "
                                f"{where}{more}); they were skipped, which is fine unless an "
                                f"exercise needs them")
        for where, src, msg in failed:
            if not msg.startswith(_UNRUN_RESULTS):
                result.notes.append(f"`{_first_line(src)}` ({where}) failed when run: {msg}")

    def _grade_exercise(self, sandbox, ex, result) -> bool:
        """Run all cases of ``ex``; returns True if the sandbox had to be killed."""
        prepared = self._prep(ex)
        verdicts = []
        called = died = timed_out = False
        budget = self.timeout                  # CPU seconds left for this exercise's cases
        deadline = time.monotonic() + wall_backstop(self.timeout)
        for k, (case, expected, wire, arrays) in enumerate(prepared.items):
            limit = min(ex.time_limit or self.timeout, budget)
            if limit <= 0 or time.monotonic() >= deadline:
                verdicts.append(core.Verdict(case.name, False, f"not run: the exercise used its "
                                             f"whole time budget of {self.timeout:g} CPU seconds",
                                             case.note))
                continue
            t = time.monotonic()
            try:
                reply, out = sandbox.request({"op": "run", "exercise": ex.name,
                                              "function": ex.function, "case": wire,
                                              "cpu_limit": limit}, arrays,
                                             timeout=min(wall_backstop(limit), deadline - t))
                got = core.CaseResult(
                    outputs=channel.decode(reply.get("outputs"), out),
                    grads=channel.decode(reply.get("grads"), out),
                    error=reply.get("error"), message=str(reply.get("message", "")),
                    seconds=float(reply.get("seconds", time.monotonic() - t)),
                    cpu_seconds=reply.get("cpu_seconds"))
                if got.error == "timeout" and limit < (ex.time_limit or self.timeout):
                    got.message = (f"stopped: the exercise used its whole time budget of "
                                   f"{self.timeout:g} CPU seconds")
                if got.error is None and not isinstance(got.outputs, list):
                    got.error, got.message = "exception", "the function returned no outputs"
                called = called or bool(reply.get("reference_called"))
            except SandboxError as e:
                died = True
                if e.kind == "timeout":
                    msg = (f"too slow: no result within {min(wall_backstop(limit), deadline - t):.3g} s "
                           f"of wall time for a limit of {limit:g} CPU seconds; is it waiting or "
                           f"sleeping?")
                else:
                    msg = e.message
                got = core.CaseResult(error=e.kind, message=msg, seconds=time.monotonic() - t)
            budget -= got.cpu_seconds if got.cpu_seconds is not None else got.seconds
            verdicts.append(core.judge(ex, case, got, expected, hidden=prepared.hidden[k]))
            timed_out = got.error == "timeout"
            if died or timed_out or got.error == "not_implemented" or called:
                break
        n_run = len(verdicts)
        stopped = ("not run: the sandbox had to be stopped on an earlier case" if died else
                   "not run: an earlier case was stopped as too slow" if timed_out else
                   "not run: the function is not implemented yet" if verdicts
                   and verdicts[-1].message.startswith("not implemented") else "")
        if stopped and n_run < len(prepared.items):
            for case, *_ in prepared.items[n_run:]:
                verdicts.append(core.Verdict(case.name, False, stopped, case.note))
        if called:
            msg = (f"your function calls the library's own reference for this exercise "
                   f"({getattr(ex.reference, '__module__', '')}."
                   f"{getattr(ex.reference, '__name__', ex.function)}); write it yourself")
            verdicts.append(core.Verdict("reference", False, msg))
        points = core.score(ex, prepared.points, verdicts[:len(prepared.points)],
                            all_or_nothing=self.all_or_nothing, reference=called)
        if not called and verdicts and verdicts[0].message.startswith("not implemented"):
            points = 0.0
        ok = points >= ex.points
        cases = [{"name": v.case, "note": v.note, "passed": v.passed, "message": v.message,
                  "points": round(p, 4) if v.passed and not called else 0.0,
                  "max": round(p, 4), "hidden": h}
                 for v, p, h in zip(verdicts, prepared.points, prepared.hidden)]
        text = core.Report(ex.name, verdicts, points, ex.points).text()
        import_notes = [n for n in result.notes if n.startswith("import failed")]
        if not ok and import_notes:
            text += "".join(f"\n  note: {n}" for n in import_notes)
        result.exercises[ex.name] = ExerciseResult(ex.name, points, ex.points, text, verdicts,
                                                   cases)
        return died


def spec_version(ex, items) -> str:
    """A short hash of what an exercise's grade depends on: its points,
    tolerances, case names, weights and input arrays, and the reference's code."""
    import hashlib
    h = hashlib.sha256()
    ref = getattr(ex.reference, "__code__", None)
    h.update(repr((ex.name, float(ex.points), ex.atol, ex.rtol, ex.time_limit,
                   getattr(ref, "co_code", b""), getattr(ref, "co_consts", ()))).encode())
    for case, _, wire, arrays in items:
        h.update(repr((case.name, float(case.weight), wire)).encode())
        for a in arrays:
            h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()[:12]


def _split(values) -> list:
    out = []
    for v in values or ():
        out += [x.strip() for x in str(v).split(",") if x.strip()]
    return out


def lecture_exercises(lecture) -> list:
    """Every exercise of lecture ``lecture`` ("3", "03"): the lecture module's and
    any registered (``--spec``) ones, in order. KeyError if there are none."""
    try:
        number = f"{int(str(lecture).strip()):02d}"
    except ValueError:
        raise KeyError(f"a lecture is a number like 03, got {lecture}") from None
    found = {}
    for ex in core.all_exercises():
        if ex.name.split(".")[0] == number:
            found[ex.name] = ex
    for name, ex in core.registered().items():
        if name.split(".")[0] == number:
            found[name] = ex
    if not found:
        raise KeyError(f"lecture {number} has no exercises (no vatutor.exercises.lecture{number} "
                       f"and no --spec exercise named {number}.*)")
    return list(found.values())


def exercises_for(submissions=(), names=None, lectures=None, specs=(), released=()) -> list:
    """The exercise set, chosen by the instructor, never by what students submit.

    names: exercise names (also "03.lbs,03.rodrigues"); lectures: lecture
    numbers (also "03,08"), each giving all its exercises, custom specs
    included; else the exercises of ``specs`` (lists of Exercise, as
    returned by load_spec); else those whose cells are in the ``released``
    notebooks (paths). Raises KeyError (with the reason) for unknown names
    and when nothing says which exercises to grade.
    """
    from .submission import load
    out = {}
    for lecture in _split(lectures):
        for ex in lecture_exercises(lecture):
            out[ex.name] = ex
    for name in _split(names):
        out[name] = core.get(name)
    if not out:
        for spec in specs or ():
            for ex in spec:
                out[ex.name] = ex
    if not out:
        for path in released or ():
            for name in load("released", [path]).exercises:
                out[name] = core.get(name)
    if not out:
        raise KeyError("say which exercises to grade: --lecture 03, --exercise 03.lbs, "
                       "--spec my_spec.py or --released release/ (the student notebooks)")
    return list(out.values())


def released_notebooks(paths) -> list:
    """Notebook files named by ``paths`` (notebooks or folders of them)."""
    from pathlib import Path
    out = []
    for p in map(Path, paths or ()):
        if p.is_dir():
            out += sorted(x for x in p.glob("*.ipynb"))
        elif p.exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"no such released notebook: {p}")
    return out


# errors of a line such as `R = models["R"]` whose inputs come from calls the grader never runs
_UNRUN_RESULTS = ("NameError", "KeyError", "AttributeError", "IndexError")


def _first_line(source: str, width: int = 60) -> str:
    line = next((ln.strip() for ln in source.splitlines() if ln.strip()), "")
    return line if len(line) <= width else line[:width - 3] + "..."
