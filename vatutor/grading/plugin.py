"""The pytest plugin: ``pytest --submission=PATH`` grades notebooks as tests.

    pytest --submission=subs/ --lecture=03 [--exercise=03.lbs] [--spec=my_spec.py]
           [--grade-timeout=60] [--all-or-nothing] [--roster=roster.csv] [--junitxml=grades.xml]

The exercise set and the layouts are those of ``vatutor grade``. Each
(student, exercise) is one test item with node id ``alice::03.lbs`` (so the
JUnit classname is the student id); it passes when the exercise gets full
points, and its failure text is the student's feedback. ``student``,
``exercise``, ``points`` and ``max_points`` are recorded as user
properties, so JUnit XML carries them for LMS import. The score table at
the end is built from the test reports, so it is printed also under
``-n 2`` (pytest-xdist), where items run in worker processes.

With ``--submission`` only submissions are collected (no test files, and no
conftest.py from a student folder is ever imported). Without it the plugin
does nothing: it is registered as a ``pytest11`` entry point and so loads
for every pytest run, which is why this module imports only pytest here.
"""
from __future__ import annotations

import pytest


def pytest_addoption(parser) -> None:
    g = parser.getgroup("vatutor", "vatutor grading")
    g.addoption("--submission", action="append", default=[], metavar="PATH",
                help="grade this notebook, or every notebook in this folder (repeatable)")
    g.addoption("--spec", action="append", default=[], metavar="PATH",
                help="an instructor spec module (.py) defining EXERCISES (repeatable)")
    g.addoption("--grade-timeout", type=float, default=60.0, metavar="S",
                help="time budget per exercise in CPU seconds (default 60)")
    g.addoption("--grade-memory", type=int, default=2048, metavar="MB",
                help="memory limit of student code in MB (default 2048)")
    g.addoption("--lecture", action="append", default=[], metavar="NN",
                help="grade every exercise of these lectures (03 or 03,08)")
    g.addoption("--exercise", action="append", default=[], metavar="NN.name",
                help="grade these exercises")
    g.addoption("--released", action="append", default=[], metavar="PATH",
                help="released notebooks whose exercises are graded")
    g.addoption("--roster", default=None, metavar="CSV", help="the class roster")
    g.addoption("--all-or-nothing", action="store_true", default=False,
                help="an exercise's points only when all its cases pass")


class _State:
    def __init__(self, config):
        from vatutor.exercises import _core as core

        from .gradebook import _released_stems
        from .grader import Grader, exercises_for, released_notebooks
        from .layouts import Roster, discover
        specs = [core.load_spec(spec) for spec in config.getoption("spec")]
        released = released_notebooks(config.getoption("released"))
        roster = Roster.read(config.getoption("roster")) if config.getoption("roster") else None
        self.submissions = discover(config.getoption("submission"), roster=roster,
                                    released=_released_stems(released))
        self.exercises = exercises_for(self.submissions, config.getoption("exercise"),
                                       config.getoption("lecture"), specs, released)
        self.grader = Grader(self.exercises, timeout=config.getoption("grade_timeout"),
                             memory_mb=config.getoption("grade_memory"),
                             specs=config.getoption("spec"),
                             all_or_nothing=config.getoption("all_or_nothing"))
        self.results = {}

    def result(self, sub):
        if sub.student not in self.results:
            from .gradebook import _safe_grade
            self.results[sub.student] = _safe_grade(self.grader, sub)
        return self.results[sub.student]


def pytest_configure(config) -> None:
    if config.getoption("submission", default=None):
        try:
            config._vatutor = _State(config)
        except KeyError as e:
            raise pytest.UsageError(f"vatutor: {e.args[0] if e.args else e}") from None
        except (OSError, ImportError, ValueError) as e:
            raise pytest.UsageError(f"vatutor: {e}") from None
        config._vatutor_reports = {}


@pytest.hookimpl(tryfirst=True)
def pytest_collection(session):
    state = getattr(session.config, "_vatutor", None)
    if state is None:
        return None
    items = []
    for sub in state.submissions:
        path = (sub.paths[0] if len(sub.paths) == 1 else sub.paths[0].parent if sub.paths
                else session.config.rootpath)
        node = SubmissionFile.from_parent(session, path=path, nodeid=sub.student)
        node.submission, node.state = sub, state
        items.extend(node.collect())
    session.config.hook.pytest_collection_modifyitems(session=session, config=session.config,
                                                      items=items)
    session.items = items
    session.testscollected = len(items)
    session.config.hook.pytest_collection_finish(session=session)
    return True


class SubmissionFile(pytest.File):
    """One student's submission (a notebook or a folder of them)."""
    submission = state = None

    def collect(self):
        for ex in self.state.exercises:
            yield ExerciseItem.from_parent(self, name=ex.name, exercise=ex)


class ExerciseFailed(Exception):
    pass


class ExerciseItem(pytest.Item):
    """One exercise of one submission; passes on full points."""

    def __init__(self, *, exercise, **kwargs):
        super().__init__(**kwargs)
        self.exercise = exercise

    def runtest(self) -> None:
        sub = self.parent.submission
        res = self.parent.state.result(sub).exercises[self.exercise.name]
        self.user_properties += [("student", sub.student), ("exercise", res.name),
                                 ("points", f"{res.points:g}"), ("max_points", f"{res.max_points:g}"),
                                 ("notes", "\n".join(self.parent.state.result(sub).notes))]
        if not res.passed:
            raise ExerciseFailed(res.feedback)

    def repr_failure(self, excinfo, style=None):
        if excinfo.errisinstance(ExerciseFailed):
            return str(excinfo.value)
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self):
        return self.path, None, f"{self.parent.submission.student}: {self.exercise.name}"


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """Under ``-n N``, send all of a student's items to one worker (each student is
    graded once, in one sandbox), as ``--dist loadscope`` does."""
    if getattr(config, "_vatutor", None) is None:
        return None
    from xdist.scheduler import LoadScopeScheduling
    return LoadScopeScheduling(config, log)


def pytest_runtest_logreport(report) -> None:
    """Collect points from the reports (they come back from xdist workers too)."""
    if report.when != "call":
        return
    props = dict(report.user_properties)
    if "student" in props:
        _REPORTS[(props["student"], props["exercise"])] = props


_REPORTS: dict = {}


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    state = getattr(config, "_vatutor", None)
    if state is None or not _REPORTS:
        return
    from .gradebook import _format, _num
    names = [ex.name for ex in state.exercises]
    rows = [["student", *names, "total"],
            ["(max)", *(_num(ex.points) for ex in state.exercises),
             _num(sum(ex.points for ex in state.exercises))]]
    notes = []
    for sub in state.submissions:
        got = [_REPORTS.get((sub.student, n)) for n in names]
        if not any(got):
            continue
        pts = [float(g["points"]) if g else 0.0 for g in got]
        rows.append([sub.student, *(_num(p) for p in pts), _num(sum(pts))])
        first = next(g for g in got if g)
        notes += [f"{sub.student}: {n}" for n in str(first.get("notes", "")).splitlines() if n]
    terminalreporter.write_sep("=", "vatutor scores")
    terminalreporter.write_line(_format(rows))
    for note in notes:
        terminalreporter.write_line(note)
