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
    "register", "load_spec", "use", "describe_exception", "set_check_hook", "case_points",
    "score", "is_reference",
]


@dataclasses.dataclass
class Case:
    """One input to an exercise function.

    args/kwargs: what the function is called with (tensors, arrays, scalars).
    grad_args: indices of positional tensor arguments whose gradient is
        compared with the reference's (the loss is a fixed random weighting
        of all outputs).
    note: a short description shown to the student, e.g. "batch of 4, 24 joints".
    weight: this case's share of the exercise's points (partial credit): the
        exercise's points are split over all its cases, visible and hidden,
        in proportion to their weights (default 1 each).
    """
    name: str
    args: tuple = ()
    kwargs: dict = dataclasses.field(default_factory=dict)
    grad_args: tuple = ()
    note: str = ""
    weight: float = 1.0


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
    inputs: names of the function's parameters, used in feedback ("gradient
        w.r.t. transforms"); default: the reference's signature.
    outputs: names of the outputs, used in feedback ("output posed_joints");
        default: "output 1", "output 2", ...
    show_hidden: feedback on hidden cases may print expected values (default
        False: a failing hidden case says what is wrong, not what is expected).

    Pass every field by keyword; fields after ``cases`` have defaults, so
    specs written for older versions keep working.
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
    inputs: Sequence[str] = ()
    outputs: Sequence[str] = ()
    show_hidden: bool = False

    def input_names(self) -> list:
        """Parameter names of the exercise function (for messages)."""
        if self.inputs:
            return list(self.inputs)
        import inspect
        try:
            return [p.name for p in inspect.signature(self.reference).parameters.values()
                    if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        except (TypeError, ValueError):
            return []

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
    notes: list = dataclasses.field(default_factory=list)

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
                     f"{_pts(self.points)}/{_pts(self.max_points)} points)")
        for v in self.verdicts:
            mark = "ok  " if v.passed else "FAIL"
            note = f" [{v.note}]" if v.note else ""
            lines.append(f"  {mark} {v.case}{note}" + ("" if v.passed else f": {v.message}"))
        lines += [f"  note: {n}" for n in self.notes]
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
        rows += "".join(f"<li><i>{html.escape(n)}</i></li>" for n in self.notes)
        n_ok = sum(v.passed for v in self.verdicts)
        return (f"<div style='border-left:4px solid {color};padding-left:8px'>"
                f"<b style='color:{color}'>{html.escape(self.exercise)}: "
                f"{'passed' if self.passed else 'not yet'}</b> "
                f"({n_ok}/{len(self.verdicts)} cases, {_pts(self.points)}/{_pts(self.max_points)} points)"
                f"<ul style='margin:2px 0'>{rows}</ul></div>")


def _pts(x: float) -> str:
    """Points as shown to people: at most two decimals."""
    return f"{round(float(x), 2):g}"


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
        return CaseResult(error="exception", message=describe_exception(e),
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


# ---------------------------------------------------------------- judging

# The smallest tolerances a dtype allows: float32 carries about 7 digits, so
# a spec's float64-tight tolerances are loosened when the student (or the
# reference) computes in float32, which the instructions allow.
_DTYPE_TOL = {np.dtype(np.float16): (1e-3, 1e-2), np.dtype(np.float32): (1e-6, 1e-5)}


def tolerances(expected: np.ndarray, got: np.ndarray, atol: float, rtol: float):
    """(atol, rtol) for comparing ``got`` with ``expected``: the spec's, but never
    tighter than the precision of the less precise of the two dtypes."""
    for a in (expected, got):
        floor = _DTYPE_TOL.get(a.dtype)
        if floor:
            atol, rtol = max(atol, floor[0]), max(rtol, floor[1])
    return atol, rtol


def judge(exercise: Exercise, case: Case, got: CaseResult, expected: CaseResult,
          hidden: bool = False) -> Verdict:
    """Compare a student's result with the reference's, in plain words.

    hidden: the case is hidden; unless ``exercise.show_hidden``, the message
        says what is wrong without printing expected values.
    """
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
    reveal = exercise.show_hidden or not hidden
    msg = compare_outputs(expected.outputs, got.outputs, exercise.atol, exercise.rtol,
                          names=exercise.outputs, reveal=reveal)
    if msg:
        return v(False, msg)
    if got.error == "not_differentiable":
        return v(False, got.message)
    if case.grad_args:
        msg = compare_grads(expected.grads, got.grads, case, exercise.atol, exercise.rtol,
                            names=exercise.input_names(), reveal=reveal)
        if msg:
            return v(False, msg)
    for prop in exercise.properties:
        msg = prop(case, got.outputs)
        if msg:
            return v(False, msg)
    return v(True)


def _digits(e: float, g: float) -> tuple:
    """``e`` and ``g`` printed with enough significant digits to tell them apart."""
    for d in (6, 9, 12, 17):
        a, b = f"{e:.{d}g}", f"{g:.{d}g}"
        if a != b:
            return a, b
    return a, b


def _output_label(k: int, n: int, names) -> str:
    if names and k < len(names):
        return f"output {names[k]}: "
    return f"output {k + 1} of {n}: " if n > 1 else ""


def compare_outputs(expected: list, got: list, atol: float, rtol: float, names=(),
                    reveal: bool = True) -> str:
    """'' when ``got`` matches ``expected``, else what is wrong.

    Tolerances are those of np.allclose, floored by the dtypes' precision
    (see :func:`tolerances`). names: output names for the messages; reveal:
    False to leave expected values out of the message (hidden cases).
    """
    if len(expected) != len(got):
        return f"expected {len(expected)} output(s), got {len(got)}"
    for k, (e, g) in enumerate(zip(expected, got)):
        which = _output_label(k, len(expected), names)
        if e.shape != g.shape:
            return f"{which}wrong shape: expected {tuple(e.shape)}, got {tuple(g.shape)}"
        if _kind(e) != _kind(g):
            return f"{which}wrong dtype: expected {_kind(e)} values ({e.dtype}), got {g.dtype}"
        if _kind(e) == "bool" or _kind(e) == "integer":
            bad = np.argwhere(e != g)
            if len(bad):
                i = tuple(int(x) for x in bad[0])
                shown = f": expected {e[i]}, got {g[i]}" if reveal else f": got {g[i]}"
                return f"{which}{len(bad)} of {e.size} entries differ, first at index {i}{shown}"
            continue
        e64, g64 = e.astype(np.float64), g.astype(np.float64)
        nan = ~np.isfinite(g64) & np.isfinite(e64)
        if nan.any():
            i = tuple(int(x) for x in np.argwhere(nan)[0])
            return f"{which}{int(nan.sum())} NaN/inf value(s), first at index {i}"
        a, r = tolerances(e, g, atol, rtol)
        with np.errstate(invalid="ignore"):
            err = np.array(np.abs(e64 - g64), dtype=np.float64)
            err[np.isnan(err) & (np.isnan(e64) == np.isnan(g64))] = 0.0   # NaN where NaN is expected
            err[np.isinf(e64) & (e64 == g64)] = 0.0
        bad = err > a + r * np.abs(np.nan_to_num(e64))
        if bad.any():
            i = np.unravel_index(np.argmax(np.where(bad, err, -1)), err.shape)
            i = tuple(int(x) for x in i)
            ev, gv = _digits(e64[i], g64[i])
            shown = f" (expected {ev}, got {gv})" if reveal else f" (got {gv})"
            where = f" at index {i}" if e.ndim else ""
            return (f"{which}wrong values in {int(bad.sum())} of {e.size} entries; largest error "
                    f"{err[i]:.3g}{where}{shown}")
    return ""


def compare_grads(expected: list, got: list | None, case: Case, atol: float, rtol: float,
                  names=(), reveal: bool = True) -> str:
    if got is None:
        return "no gradient could be computed"
    for i, e, g in zip(case.grad_args, expected, got):
        label = names[i] if i < len(names) else f"argument {i + 1}"
        if e is None:
            if g is not None and np.any(g != 0):
                return (f"wrong gradient: the output must not depend on {label} (no gradient "
                        f"may flow into it; detach it)")
            continue
        if g is None:
            return f"wrong gradient: the output does not depend on {label}"
        msg = compare_outputs([e], [g], max(atol, 1e-5) * 10, max(rtol, 1e-4) * 10, reveal=reveal)
        if msg:
            return f"wrong gradient w.r.t. {label}: {msg}"
    return ""


def _kind(a: np.ndarray) -> str:
    if a.dtype == np.bool_:
        return "bool"
    if np.issubdtype(a.dtype, np.integer):
        return "integer"
    if np.issubdtype(a.dtype, np.floating):
        return "float"
    return str(a.dtype)


# ---------------------------------------------------------------- points

def case_points(exercise: Exercise, cases: list) -> list:
    """Points of each case: the exercise's points split by the cases' weights.

    ``cases`` must be all the cases (visible and hidden) the grade is made of.
    """
    weights = [max(float(getattr(c, "weight", 1.0)), 0.0) for c in cases]
    total = sum(weights)
    if total <= 0:
        return [0.0 for _ in cases]
    return [exercise.points * w / total for w in weights]


def score(exercise: Exercise, points: list, verdicts: list, all_or_nothing: bool = False,
          reference: bool = False) -> float:
    """Points earned: the sum of the passed cases' points (``points`` from
    :func:`case_points`; a case without a verdict counts as failed), or with
    ``all_or_nothing`` the exercise's points only when every case passed.
    Calling (or being) the library's reference scores 0."""
    if reference:
        return 0.0
    passed = [i < len(verdicts) and verdicts[i].passed for i in range(len(points))]
    if all_or_nothing:
        return float(exercise.points) if points and all(passed) else 0.0
    return round(sum(p for p, ok in zip(points, passed) if ok), 4)


def is_reference(fn: Callable, exercise: Exercise) -> bool:
    """True when ``fn`` is (or wraps) the library's reference for ``exercise``."""
    import functools
    ref = exercise.reference
    seen = 0
    while fn is not None and seen < 10:
        if fn is ref:
            return True
        code = getattr(fn, "__code__", None)
        if code is not None and code is getattr(ref, "__code__", None):
            return True
        fn = fn.func if isinstance(fn, functools.partial) else getattr(fn, "__wrapped__", None)
        seen += 1
    return False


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
    reference = is_reference(fn, exercise)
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
    report = Report(name, verdicts, round(got_points, 4), exercise.points, notes)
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
