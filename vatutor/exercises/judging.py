"""Judging one case and scoring an exercise: shared by ``check()`` and the grader.

:func:`judge` compares a student's :class:`CaseResult` with the reference's
and explains any difference in words (names of outputs and parameters, enough
digits, tolerances floored by the dtypes' precision); :func:`case_points` and
:func:`score` turn verdicts into points (partial credit per case).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .spec import Case, CaseResult, Exercise, Verdict

__all__ = ["tolerances", "judge", "compare_outputs", "compare_grads", "case_points", "score",
           "is_reference"]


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
    if exercise.time_limit and got.time_used() > exercise.time_limit:
        return v(False, f"too slow: took {got.time_used():.2f} s, the limit is "
                        f"{exercise.time_limit:g} s")
    reveal = exercise.show_hidden or not hidden
    msg = compare_outputs(expected.outputs, got.outputs, exercise.atol, exercise.rtol,
                          names=exercise.outputs, reveal=reveal)
    if msg:
        return v(False, msg)
    if got.error == "not_differentiable":
        return v(False, got.message)
    if case.grad_args:
        want, have = (_project(exercise, case, r.grads) for r in (expected, got))
        msg = compare_grads(want, have, case, exercise.atol, exercise.rtol,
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
                shown = f": expected {e[i]}, got {g[i]}" if reveal else ""   # (got + the rule = expected)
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
            where = f" at index {i}" if e.ndim else ""
            if not reveal:      # the error and the value together would give the expected value away
                return f"{which}wrong values in {int(bad.sum())} of {e.size} entries{where and ', largest error' + where}"
            ev, gv = _digits(e64[i], g64[i])
            return (f"{which}wrong values in {int(bad.sum())} of {e.size} entries; largest error "
                    f"{err[i]:.3g}{where} (expected {ev}, got {gv})")
    return ""


def _project(exercise: Exercise, case: Case, grads):
    """``grads`` (one per case.grad_args, or None) with the exercise's projections applied."""
    if not exercise.grad_projections or grads is None:
        return grads
    return [g if g is None or arg not in exercise.grad_projections
            else np.asarray(exercise.grad_projections[arg](np.asarray(g)))
            for arg, g in zip(case.grad_args, grads)]


def compare_grads(expected: list, got: list | None, case: Case, atol: float, rtol: float,
                  names=(), reveal: bool = True) -> str:
    if got is None:
        return "no gradient could be computed"
    for i, e, g in zip(case.grad_args, expected, got):
        label = f"`{names[i]}`" if i < len(names) else f"argument {i + 1}"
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
