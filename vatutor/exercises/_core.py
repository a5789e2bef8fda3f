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

import contextlib
import signal
import threading
import time
import traceback
from typing import Any, Callable

import numpy as np
import torch

__all__ = [
    "Case", "Exercise", "CaseResult", "Verdict", "Report",
    "run_case", "judge", "check", "get", "all_exercises", "to_arrays",
    "register", "load_spec", "use", "describe_exception", "set_check_hook", "case_points",
    "score", "is_reference", "notebook_values_used", "registered", "CaseTimeout", "cpu_limit",
]

from .judging import (_kind, case_points, compare_grads, compare_outputs, is_reference,  # noqa: F401
                      judge, score, tolerances)
from .notebook import notebook_values_used, references_called
from .registry import _REGISTERED, all_exercises, get, load_spec, register, registered  # noqa: F401
from .spec import Case, CaseResult, Exercise, Report, Verdict, _pts, seeded  # noqa: F401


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

class CaseTimeout(BaseException):
    """Raised inside code under :func:`cpu_limit` when its CPU seconds run out.

    A BaseException, so that a student's ``except Exception`` cannot swallow it.
    """


@contextlib.contextmanager
def cpu_limit(seconds: float | None):
    """Raise :class:`CaseTimeout` in the block once this process has used ``seconds`` more CPU
    seconds (user + system, all threads: ``ITIMER_PROF``). None or 0: no limit; a no-op off the
    main thread or where ``setitimer`` is missing. The grader's sandbox uses it, so that a busy
    machine (which stretches wall time, not CPU time) does not make correct code "too slow"."""
    if not seconds or not hasattr(signal, "setitimer") \
            or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expired(signum, frame):
        raise CaseTimeout(f"too slow: stopped after {seconds:g} CPU seconds")

    previous = signal.signal(signal.SIGPROF, expired)
    signal.setitimer(signal.ITIMER_PROF, float(seconds))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)
        signal.signal(signal.SIGPROF, previous)


def run_case(fn: Callable, case: Case, cpu_seconds: float | None = None) -> CaseResult:
    """Call ``fn`` on ``case`` and return its outputs (and gradients) as arrays.

    Never raises for errors in ``fn``: they are reported in the result.
    cpu_seconds: stop the call after this many CPU seconds (error "timeout"; see
    :func:`cpu_limit`). The result records wall and CPU time of the call.
    """
    args, kwargs = _clone_args(case)
    t0, c0 = time.perf_counter(), time.process_time()

    def timed(**kw):
        return CaseResult(seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0, **kw)

    try:
        with cpu_limit(cpu_seconds):
            value = fn(*args, **kwargs)
    except CaseTimeout:
        return timed(error="timeout", message=f"too slow: stopped after {cpu_seconds:g} CPU seconds "
                                              f"(the limit per case); is there an infinite loop?")
    except NotImplementedError:
        return timed(error="not_implemented", message="not implemented yet "
                     "(the function still raises NotImplementedError)")
    except (Exception, SystemExit) as e:  # noqa: BLE001 - any student error is a verdict
        return timed(error="exception", message=describe_exception(e))
    result = timed()
    try:
        outputs = to_arrays(value)
    except TypeError as e:
        result.error, result.message = "exception", f"wrong return type: {e}"
        return result
    result.outputs = outputs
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
        return None, ("the output does not carry gradients: the graph was cut (numpy, .item(), "
                      "float(), .detach(), torch.no_grad, or a new tensor built with "
                      "torch.tensor([...]) from results; use torch.stack or torch.cat instead)")
    weights = _grad_weights(outs)
    loss = sum((o.double() * w).sum() for o, w in zip(outs, weights) if o.requires_grad)
    inputs = [args[i] for i in grad_args]
    try:
        grads = torch.autograd.grad(loss, inputs, allow_unused=True)
    except RuntimeError as e:
        return None, f"backward pass failed: {e}"
    return [None if g is None else g.detach().numpy().copy() for g in grads], ""


def describe_exception(e: BaseException) -> str:
    """``"TypeError: ... (line 3: return x @ y)"``: an exception in a student's
    function, with the innermost line of the student's own code."""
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


_describe_exception = describe_exception   # the old private name


# ---------------------------------------------------------------- check()

STRICT_ENV = "VATUTOR_STRICT_CHECKS"


class CheckFailed(AssertionError):
    """Raised by check() only in strict mode (``VATUTOR_STRICT_CHECKS=1``)."""


_CHECK_HOOK = None   # set_check_hook(): replaces check() (the grading sandbox uses it)
_HIDDEN_WEIGHTS: dict = {}   # exercise name -> total weight of its hidden cases


def set_check_hook(hook: Callable | None) -> None:
    """Make every later :func:`check` call ``hook(name, fn, quiet=...)`` instead.

    The grading sandbox sets a hook that does nothing, so ``check()`` lines
    inside graded cells neither print nor cost time; ``None`` restores check().
    """
    global _CHECK_HOOK
    _CHECK_HOOK = hook


def _hidden_weight(exercise: Exercise) -> float:
    if exercise.name not in _HIDDEN_WEIGHTS:
        try:
            hidden = exercise.hidden_cases() if exercise.hidden_cases is not None else []
            _HIDDEN_WEIGHTS[exercise.name] = sum(max(float(c.weight), 0.0) for c in hidden)
        except Exception:  # noqa: BLE001 - only the points shown depend on it
            _HIDDEN_WEIGHTS[exercise.name] = 0.0
    return _HIDDEN_WEIGHTS[exercise.name]


def check(name: str, fn: Callable, *, quiet: bool = False, all_or_nothing: bool = False) -> Report:
    """Run the visible cases of exercise ``name`` on ``fn`` and show a report.

    Never raises: an unknown name, a missing function or any error inside
    ``fn`` becomes a line of the report. Returns the :class:`Report`
    (truthy when all cases pass). Points are those the grader gives for the
    visible cases (each case carries its share of the exercise's points); the
    hidden cases, run only by the grader, carry the rest. Handed the
    library's own reference, the cases pass but the report says that it
    would score 0 when graded. Only with the environment variable
    ``VATUTOR_STRICT_CHECKS=1`` (used when lectures run with the reference
    solutions) does a failing check raise :class:`CheckFailed`.
    """
    if _CHECK_HOOK is not None:
        return _CHECK_HOOK(name, fn, quiet=quiet)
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
    reference = is_reference(fn, exercise)
    rebound = [] if reference else references_called(fn, name)
    own = {f: _STUDENT_OWN[f] for f in rebound if f in _STUDENT_OWN}
    with _rebound_to(fn, own):       # as the grader: the student's own earlier functions
        for case in cases:
            expected = run_case(exercise.reference, case)
            got = run_case(fn, case)
            verdicts.append(judge(exercise, case, got, expected))
            if got.error == "not_implemented":
                break  # one line is enough
    ok = bool(verdicts) and all(v.passed for v in verdicts)
    hidden = _hidden_weight(exercise)
    visible = sum(max(float(c.weight), 0.0) for c in cases)
    share = exercise.points * visible / (visible + hidden) if visible + hidden > 0 else 0.0
    points = case_points(exercise, list(cases)) if cases else []
    if hidden and points:
        points = [p * share / sum(points) for p in points] if sum(points) else points
    got_points = 0.0 if reference else (
        (share if ok else 0.0) if all_or_nothing else score(exercise, points, verdicts))
    notes = []
    if reference:
        ref = exercise.reference
        notes.append(f"this is the library's own reference ({getattr(ref, '__module__', '?')}."
                     f"{getattr(ref, '__name__', '?')}): it passes here but would score 0 "
                     f"when graded; write the function yourself")
    elif hidden:
        notes.append(f"these visible cases are worth {_pts(share)} of the {_pts(exercise.points)} "
                     f"points; the grader also runs hidden cases worth "
                     f"{_pts(exercise.points - share)} (only the exercise cell and the notebook's "
                     f"imports, definitions and constants are graded)")
    if own:
        names = ", ".join(own)
        notes.append(f"checked with your own {names}, as the grader will run it (the notebook goes on "
                     f"with the library's because yours does not pass yet): fix "
                     f"{'it' if len(own) == 1 else 'them'} first if this check fails")
    rebound = [f for f in rebound if f not in own]
    if rebound:
        notes.append(f"your {exercise.function} calls {', '.join(rebound)}, which in this notebook "
                     f"{'is' if len(rebound) == 1 else 'are'} now the library's (use() or an import "
                     f"put {'it' if len(rebound) == 1 else 'them'} there): the grader runs your own "
                     f"{', '.join(rebound)} instead, so this result may differ when graded")
    missing = notebook_values_used(fn)
    if missing and not reference:
        notes.append(f"your function uses {', '.join(missing)}, computed in the notebook: the "
                     f"grader runs only the exercise cell and the notebook's imports, "
                     f"definitions and call-free constants, so it will not have "
                     f"{'it' if len(missing) == 1 else 'them'}")
    report = Report(name, verdicts, round(got_points, 4), exercise.points, notes)
    _LAST_CHECK[name] = (fn, ok)
    return _show(report, quiet)


_LAST_CHECK: dict = {}  # exercise name -> (function last checked, passed)
_STUDENT_OWN: dict = {}  # function name -> the student's own function that use() replaced


@contextlib.contextmanager
def _rebound_to(fn: Callable, own: dict):
    """Bind ``own`` ({name: function}) in ``fn``'s module globals for the duration, then restore."""
    glob = getattr(fn, "__globals__", None)
    if not own or glob is None:
        yield
        return
    saved = {k: glob[k] for k in own if k in glob}
    glob.update(own)
    try:
        yield
    finally:
        for k in own:
            if k in saved:
                glob[k] = saved[k]
            else:
                glob.pop(k, None)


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
    if is_reference(fn, exercise):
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
    if passed:
        _STUDENT_OWN.pop(label, None)
    elif callable(fn) and not is_reference(fn, exercise):
        _STUDENT_OWN[label] = fn       # later checks (a capstone) run it, as the grader does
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
        super().__init__(report.exercise, report.verdicts, report.points, report.max_points,
                         report.notes)

    def _ipython_display_(self) -> None:
        pass
