"""The exercise format: :class:`Exercise` specs, their :class:`Case` inputs and the results.

Pass every ``Exercise`` field by keyword; new fields always get defaults, so
specs written for older versions keep working.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import torch

__all__ = ["Case", "Exercise", "CaseResult", "Verdict", "Report", "seeded"]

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
    grad_projections: {input index: f(gradient array) -> array} applied to both
        the reference's and the student's gradient before they are compared,
        where two correct formulas differ only off the constraint set (e.g.
        weights on the simplex: compare g - mean_k g).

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
    grad_projections: dict = dataclasses.field(default_factory=dict)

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
    cpu_seconds: CPU time of the process during the call (None: not measured).
    """
    outputs: list | None = None
    grads: list | None = None
    error: str | None = None
    message: str = ""
    seconds: float = 0.0
    cpu_seconds: float | None = None

    def time_used(self) -> float:
        """min(wall, CPU) seconds: a busy machine stretches wall time, several threads CPU time,
        and a time limit should be broken by neither alone."""
        return self.seconds if self.cpu_seconds is None else min(self.seconds, self.cpu_seconds)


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
