"""Exercises: specs per lecture (``lectureNN.py``) and the notebook ``check()``.

In a notebook::

    from vatutor.exercises import check
    check("03.lbs", lbs)
"""
from ._core import (Case, CaseResult, Exercise, Report, Verdict, all_exercises,
                    check, compare_outputs, get, judge, run_case, to_arrays, use)

__all__ = ["Case", "CaseResult", "Exercise", "Report", "Verdict", "all_exercises",
           "check", "compare_outputs", "get", "judge", "run_case", "to_arrays", "use"]
