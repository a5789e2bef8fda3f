"""The exercise format: specs, running one case, judging it, and ``check()``.

An :class:`Exercise` names the function a student writes, the library
reference it is compared with, and generators of input :class:`Case`\\ s.
Running a function on a case (:func:`run_case`) turns whatever it returns
into plain numpy arrays; judging (:func:`judge`) compares those arrays with
the reference's and explains any difference in words. The notebook's
:func:`check` and the sandboxed grader share both steps, so a student sees
in the notebook exactly the verdict the grader will give on visible cases.
"""
from __future__ import annotations

import dataclasses
import importlib
import time
import traceback
from typing import Any, Callable, Sequence

import numpy as np
import torch

__all__ = [
    "Case", "Exercise", "CaseResult", "Verdict", "Report",
    "run_case", "judge", "check", "get", "all_exercises", "to_arrays",
    "register", "load_spec", "use",
]


@dataclasses.dataclass
class Case:
    """One input to an exercise function.

    args/kwargs: what the function is called with (tensors, arrays, scalars).
    grad_args: indices of positional tensor arguments whose gradient is
        compared with the reference's (the loss is a fixed random weighting
        of all outputs).
    note: a short description shown to the student, e.g. "batch of 4, 24 joints".
    """
    name: str
    args: tuple = ()
    kwargs: dict = dataclasses.field(default_factory=dict)
    grad_args: tuple = ()
    note: str = ""


@dataclasses.dataclass
class Exercise:
    """Spec of one exercise.

    name: "NN.short" (lecture number, dot, name), e.g. "03.lbs".
    function: the name of the function the student defines in the cell.
    reference: the library function that solves it.
    cases: () -> list[Case], the visible cases (seeded, deterministic).
    hidden_cases: () -> list[Case], cases only the grader runs.
    atol, rtol: tolerances of the value comparison (np.allclose semantics).
    properties: extra checks ``(case, outputs) -> message or None`` run on
        the student's outputs (e.g. "rows of R are orthonormal").
    time_limit: seconds one case may take in the grader.
    """
    name: str
    points: float
    function: str
    reference: Callable
    cases: Callable[[], list]
    hidden_cases: Callable[[], list] | None = None
    atol: float = 1e-5
    rtol: float = 1e-4
    properties: Sequence[Callable] = ()
    time_limit: float = 10.0
    description: str = ""

    def all_cases(self, hidden: bool = True) -> list:
        cases = list(self.cases())
        if hidden and self.hidden_cases is not None:
            cases += list(self.hidden_cases())
        return cases


@dataclasses.dataclass
class CaseResult:
    """What running a function on one case produced, as plain data.

    outputs: list of numpy arrays (a single output is a list of one).
    grads: list of gradient arrays for ``case.grad_args`` (None where the
        output did not depend on that input).
    error: "not_implemented", "exception", "not_differentiable" or None;
    message: a short explanation for the student.
    seconds: wall time of the call.
    """
    outputs: list | None = None
    grads: list | None = None
    error: str | None = None
    message: str = ""
    seconds: float = 0.0


@dataclasses.dataclass
class Verdict:
    case: str
    passed: bool
    message: str
    note: str = ""


@dataclasses.dataclass
class Report:
    """The result of ``check()``: truthy when every case passed."""
    exercise: str
    verdicts: list
    points: float
    max_points: float

    @property
    def passed(self) -> bool:
        return bool(self.verdicts) and all(v.passed for v in self.verdicts)

    def __bool__(self) -> bool:
        return self.passed

    def text(self) -> str:
        lines = []
        n_ok = sum(v.passed for v in self.verdicts)
        head = "PASSED" if self.passed else "NOT YET"
        lines.append(f"{self.exercise}: {head}  ({n_ok}/{len(self.verdicts)} cases, "
                     f"{self.points:g}/{self.max_points:g} points)")
        for v in self.verdicts:
            mark = "ok  " if v.passed else "FAIL"
            note = f" [{v.note}]" if v.note else ""
            lines.append(f"  {mark} {v.case}{note}" + ("" if v.passed else f": {v.message}"))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return self.text()

    def _repr_html_(self) -> str:
        import html
        color = "#1a7f37" if self.passed else "#b35900"
        rows = "".join(
            f"<li>{'&#10004;' if v.passed else '&#10008;'} <b>{html.escape(v.case)}</b>"
            f"{' <i>' + html.escape(v.note) + '</i>' if v.note else ''}"
            f"{'' if v.passed else ': ' + html.escape(v.message)}</li>"
            for v in self.verdicts)
        n_ok = sum(v.passed for v in self.verdicts)
        return (f"<div style='border-left:4px solid {color};padding-left:8px'>"
                f"<b style='color:{color}'>{html.escape(self.exercise)}: "
                f"{'passed' if self.passed else 'not yet'}</b> "
                f"({n_ok}/{len(self.verdicts)} cases, {self.points:g}/{self.max_points:g} points)"
                f"<ul style='margin:2px 0'>{rows}</ul></div>")


def seeded(seed: int) -> torch.Generator:
    """A CPU generator seeded with ``seed``: every spec's cases are deterministic."""
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------- conversion

def to_arrays(value: Any) -> list:
    """Turn a function's return value into a list of numpy arrays.

    A tensor or array becomes a list of one; a tuple or list of them becomes
    a list; Python numbers become 0-d arrays. Anything else raises TypeError
    with a message that names the type.
    """
    if isinstance(value, (tuple, list)) and not _is_number_list(value):
        out = []
        for v in value:
            out.extend(to_arrays(v) if isinstance(v, (tuple, list)) else [_one_array(v)])
        return out
    return [_one_array(value)]


def _is_number_list(value) -> bool:
    return len(value) > 0 and all(isinstance(v, (int, float, bool)) for v in value)


def _one_array(v: Any) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy().copy()
    if isinstance(v, np.ndarray):
        return np.array(v, copy=True)
    if isinstance(v, (bool, int, float, np.number, list)):
        return np.asarray(v)
    raise TypeError(f"expected a torch.Tensor (or a tuple of them), got {type(v).__name__}")


def _clone_args(case: Case):
    """Fresh copies of the case's inputs, so a function cannot alter them."""
    def clone(a, grad=False):
        if isinstance(a, torch.Tensor):
            c = a.detach().clone()
            if grad:
                c.requires_grad_(True)
            return c
        if isinstance(a, np.ndarray):
            return a.copy()
        return a
    args = tuple(clone(a, i in case.grad_args) for i, a in enumerate(case.args))
    kwargs = {k: clone(v) for k, v in case.kwargs.items()}
    return args, kwargs


def _grad_weights(outputs: list, seed: int = 0) -> list:
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(o.shape, generator=g, dtype=torch.float64) for o in outputs]


# ---------------------------------------------------------------- running

def run_case(fn: Callable, case: Case) -> CaseResult:
    """Call ``fn`` on ``case`` and return its outputs (and gradients) as arrays.

    Never raises for errors in ``fn``: they are reported in the result.
    """
    args, kwargs = _clone_args(case)
    t0 = time.perf_counter()
    try:
        value = fn(*args, **kwargs)
    except NotImplementedError:
        return CaseResult(error="not_implemented", message="not implemented yet "
                          "(the function still raises NotImplementedError)",
                          seconds=time.perf_counter() - t0)
    except (Exception, SystemExit) as e:  # noqa: BLE001 - any student error is a verdict
        return CaseResult(error="exception", message=_describe_exception(e),
                          seconds=time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    try:
        outputs = to_arrays(value)
    except TypeError as e:
        return CaseResult(error="exception", message=f"wrong return type: {e}", seconds=seconds)
    result = CaseResult(outputs=outputs, seconds=seconds)
    if case.grad_args:
        result.grads, msg = _gradients(value, args, case.grad_args)
        if msg:
            result.error, result.message = "not_differentiable", msg
    return result


def _gradients(value, args, grad_args):
    outs = [value] if isinstance(value, torch.Tensor) else [
        v for v in (value if isinstance(value, (tuple, list)) else []) if isinstance(v, torch.Tensor)]
    outs = [o for o in outs if o.is_floating_point()]
    if not any(o.requires_grad for o in outs):
        return None, ("the output does not carry gradients: it was computed outside torch "
                      "(numpy, .item(), .detach() or torch.no_grad)")
    weights = _grad_weights(outs)
    loss = sum((o.double() * w).sum() for o, w in zip(outs, weights) if o.requires_grad)
    inputs = [args[i] for i in grad_args]
    try:
        grads = torch.autograd.grad(loss, inputs, allow_unused=True)
    except RuntimeError as e:
        return None, f"backward pass failed: {e}"
    return [None if g is None else g.detach().numpy().copy() for g in grads], ""


def _describe_exception(e: BaseException) -> str:
    import os
    tb = traceback.extract_tb(e.__traceback__)
    where = ""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep
    # the innermost frame of the student's code: not vatutor's own (editable or
    # installed), preferably not a library's (site-packages, the standard library)
    theirs = [f for f in tb if not os.path.abspath(f.filename).startswith(package)]
    own = [f for f in theirs if "site-packages" not in f.filename
           and not f.filename.startswith(os.path.dirname(os.__file__))]
    frame = (own or theirs or [None])[-1]
    if frame is not None:
        where = f" (line {frame.lineno}: {frame.line})" if frame.line else f" (line {frame.lineno})"
    return f"{type(e).__name__}: {e}{where}"


# ---------------------------------------------------------------- judging

def judge(exercise: Exercise, case: Case, got: CaseResult, expected: CaseResult) -> Verdict:
    """Compare a student's result with the reference's, in plain words."""
    v = lambda ok, msg="": Verdict(case.name, ok, msg, case.note)  # noqa: E731
    if expected.error:
        return v(False, f"internal error in the reference: {expected.message}")
    if got.error and got.error != "not_differentiable":
        # not_implemented, exception, and the grader's timeout / crashed /
        # reference_called: the message already says it in words.
        return v(False, got.message)
    if exercise.time_limit and got.seconds > exercise.time_limit:
        return v(False, f"too slow: took {got.seconds:.2f} s, the limit is "
                        f"{exercise.time_limit:g} s")
    msg = compare_outputs(expected.outputs, got.outputs, exercise.atol, exercise.rtol)
    if msg:
        return v(False, msg)
    if got.error == "not_differentiable":
        return v(False, got.message)
    if case.grad_args:
        msg = compare_grads(expected.grads, got.grads, case, exercise.atol, exercise.rtol)
        if msg:
            return v(False, msg)
    for prop in exercise.properties:
        msg = prop(case, got.outputs)
        if msg:
            return v(False, msg)
    return v(True)


def compare_outputs(expected: list, got: list, atol: float, rtol: float) -> str:
    """'' when ``got`` matches ``expected``, else what is wrong."""
    if len(expected) != len(got):
        return f"expected {len(expected)} output(s), got {len(got)}"
    for k, (e, g) in enumerate(zip(expected, got)):
        which = f"output {k}: " if len(expected) > 1 else ""
        if e.shape != g.shape:
            return f"{which}wrong shape: expected {tuple(e.shape)}, got {tuple(g.shape)}"
        if _kind(e) != _kind(g):
            return f"{which}wrong dtype: expected {_kind(e)} values ({e.dtype}), got {g.dtype}"
        if _kind(e) == "bool" or _kind(e) == "integer":
            bad = np.argwhere(e != g)
            if len(bad):
                i = tuple(int(x) for x in bad[0])
                return (f"{which}{len(bad)} of {e.size} entries differ, first at index {i}: "
                        f"expected {e[i]}, got {g[i]}")
            continue
        e64, g64 = e.astype(np.float64), g.astype(np.float64)
        nan = ~np.isfinite(g64) & np.isfinite(e64)
        if nan.any():
            i = tuple(int(x) for x in np.argwhere(nan)[0])
            return f"{which}{int(nan.sum())} NaN/inf value(s), first at index {i}"
        err = np.abs(e64 - g64)
        bad = err > atol + rtol * np.abs(e64)
        if bad.any():
            i = np.unravel_index(np.argmax(err), err.shape)
            i = tuple(int(x) for x in i)
            return (f"{which}wrong values in {int(bad.sum())} of {e.size} entries; largest error "
                    f"{err[i]:.3g} at index {i} (expected {e64[i]:.6g}, got {g64[i]:.6g})")
    return ""


def compare_grads(expected: list, got: list | None, case: Case, atol: float, rtol: float) -> str:
    if got is None:
        return "no gradient could be computed"
    for i, e, g in zip(case.grad_args, expected, got):
        if e is None:
            continue
        if g is None:
            return f"wrong gradient: the output does not depend on argument {i}"
        msg = compare_outputs([e], [g], max(atol, 1e-5) * 10, max(rtol, 1e-4) * 10)
        if msg:
            return f"wrong gradient w.r.t. argument {i}: {msg}"
    return ""


def _kind(a: np.ndarray) -> str:
    if a.dtype == np.bool_:
        return "bool"
    if np.issubdtype(a.dtype, np.integer):
        return "integer"
    if np.issubdtype(a.dtype, np.floating):
        return "float"
    return str(a.dtype)


# ---------------------------------------------------------------- registry

_REGISTERED: dict = {}   # name -> Exercise, from register() / load_spec()


def register(exercises) -> list:
    """Make exercises (a list, or a module with ``EXERCISES``) known to :func:`get`.

    Registered specs take precedence over the lecture modules. Returns the list.
    """
    exercises = list(getattr(exercises, "EXERCISES", exercises))
    for ex in exercises:
        if not isinstance(ex, Exercise):
            raise TypeError(f"expected Exercise objects, got {type(ex).__name__}")
        _REGISTERED[ex.name] = ex
    return exercises


def load_spec(path) -> list:
    """Import an instructor's spec module from a file path and :func:`register` it.

    The module must define ``EXERCISES`` (a list of :class:`Exercise`). It is
    imported once per path under the name ``vatutor_spec_<stem>``.
    """
    import importlib.util
    import sys
    from pathlib import Path
    path = Path(path).resolve()
    modname = f"vatutor_spec_{path.stem}"
    module = sys.modules.get(modname)
    if module is None or Path(getattr(module, "__file__", "")).resolve() != path:
        spec = importlib.util.spec_from_file_location(modname, path)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import a spec module from {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(modname, None)
            raise
    if not hasattr(module, "EXERCISES"):
        raise ImportError(f"{path} defines no EXERCISES list")
    return register(module)


def get(name: str) -> Exercise:
    """The spec of exercise ``name`` ("03.lbs"): a registered spec, else
    the one in vatutor.exercises.lectureNN."""
    if isinstance(name, str) and name in _REGISTERED:
        return _REGISTERED[name]
    if not isinstance(name, str) or "." not in name:
        raise KeyError(f"exercise names look like '03.lbs'; got {name!r}")
    lecture = name.split(".", 1)[0]
    registered = [n for n in _REGISTERED if n.split(".", 1)[0] == lecture]
    try:
        module = importlib.import_module(f"vatutor.exercises.lecture{lecture}")
    except ModuleNotFoundError:
        if registered:
            raise KeyError(f"no exercise {name!r}; lecture {lecture} has: "
                           f"{', '.join(registered)}") from None
        raise KeyError(f"no exercises for lecture {lecture!r} (looked for "
                       f"vatutor.exercises.lecture{lecture})") from None
    for ex in module.EXERCISES:
        if ex.name == name:
            return ex
    known = ", ".join(ex.name for ex in module.EXERCISES)
    raise KeyError(f"no exercise {name!r}; lecture {lecture} has: {known}")


def all_exercises() -> list:
    """Every exercise of every lecture module, in lecture order."""
    import pkgutil
    import vatutor.exercises as pkg
    out = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("lecture"):
            out.extend(importlib.import_module(f"vatutor.exercises.{info.name}").EXERCISES)
    return out


# ---------------------------------------------------------------- check()

STRICT_ENV = "VATUTOR_STRICT_CHECKS"


class CheckFailed(AssertionError):
    """Raised by check() only in strict mode (``VATUTOR_STRICT_CHECKS=1``)."""


def check(name: str, fn: Callable, *, quiet: bool = False) -> Report:
    """Run the visible cases of exercise ``name`` on ``fn`` and show a report.

    Never raises: an unknown name, a missing function or any error inside
    ``fn`` becomes a line of the report. Returns the :class:`Report`
    (truthy when all cases pass). Only with the environment variable
    ``VATUTOR_STRICT_CHECKS=1`` (used when lectures run with the reference
    solutions) does a failing check raise :class:`CheckFailed`.
    """
    try:
        exercise = get(name)
    except KeyError as e:
        report = Report(str(name), [Verdict("setup", False, str(e.args[0]))], 0.0, 0.0)
        return _show(report, quiet)
    if not callable(fn):
        report = Report(name, [Verdict("setup", False, f"expected a function, got "
                                       f"{type(fn).__name__}")], 0.0, exercise.points)
        return _show(report, quiet)
    verdicts = []
    try:
        cases = exercise.cases()
    except Exception as e:  # noqa: BLE001
        cases = []
        verdicts.append(Verdict("setup", False, f"internal error making the cases: {e}"))
    for case in cases:
        expected = run_case(exercise.reference, case)
        got = run_case(fn, case)
        verdicts.append(judge(exercise, case, got, expected))
        if got.error == "not_implemented":
            break  # one line is enough
    ok = bool(verdicts) and all(v.passed for v in verdicts)
    report = Report(name, verdicts, exercise.points if ok else 0.0, exercise.points)
    _LAST_CHECK[name] = (fn, ok)
    return _show(report, quiet)


_LAST_CHECK: dict = {}  # exercise name -> (function last checked, passed)


def use(fn: Callable, name: str, *, quiet: bool = False) -> Callable:
    """The student's ``fn`` if it passes exercise ``name``, else the library's reference.

    Lets the cells after an exercise run on the student's own code, with
    one visible line saying which function is used::

        lbs = use(lbs, "03.lbs")   # "using your lbs" or "... using the library's"

    Reuses the verdict of the last ``check(name, fn)`` on this very
    function; otherwise runs the visible cases quietly. Never raises, also
    in strict mode.
    """
    try:
        exercise = get(name)
    except KeyError as e:
        if not quiet:
            print(f"use: {e.args[0]}; keeping the function as it is")
        return fn
    label = exercise.function
    if fn is exercise.reference:
        passed = True
    elif _LAST_CHECK.get(name, (None, False))[0] is fn:
        passed = _LAST_CHECK[name][1]
    else:
        import os
        strict = os.environ.pop(STRICT_ENV, None)
        try:
            passed = bool(check(name, fn, quiet=True)) if callable(fn) else False
        finally:
            if strict is not None:
                os.environ[STRICT_ENV] = strict
    if not quiet:
        print(f"using your {label}" if passed
              else f"your {label} does not pass yet: using the library's")
    return fn if passed else exercise.reference


def _show(report: Report, quiet: bool) -> Report:
    import os
    if os.environ.get(STRICT_ENV) == "1" and not report.passed:
        raise CheckFailed(report.text())
    if not quiet:
        try:
            from IPython import get_ipython
            from IPython.display import display
            if get_ipython() is not None:
                display(report)
                return _Silent(report)
        except ImportError:
            pass
        print(report.text())
    return report


class _Silent(Report):
    """A report already displayed: repr stays empty so it is not shown twice."""

    def __init__(self, report: Report):
        super().__init__(report.exercise, report.verdicts, report.points, report.max_points)

    def _ipython_display_(self) -> None:
        pass
