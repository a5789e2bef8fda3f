"""Every lecture runs top to bottom headless, unsolved and solved.

One test item per lecture and mode, so ``pytest -n 2`` spreads them over
both cores; each kernel gets one torch thread so two kernels share the
two cores without oversubscription. Wall time depends on the machine and
is checked by ``benchmarks/bench_lectures.py``; the memory budget does
not, so it is checked here.
"""
from pathlib import Path

import nbformat
import pytest

from test_stray_reprs import stray_reprs
from vatutor.runner import run_lecture

LECTURES = sorted((Path(__file__).resolve().parents[1] / "lectures").glob("*.ipynb"))
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def test_there_are_lectures():
    assert LECTURES, "no lectures/*.ipynb found"


@pytest.mark.lecture
@pytest.mark.parametrize("solved", [False, True], ids=["unsolved", "solved"])
@pytest.mark.parametrize("path", LECTURES, ids=[p.stem for p in LECTURES])
def test_lecture_runs(path, solved, tmp_path):
    result = run_lecture(path, solved=solved, out=tmp_path, env=ONE_THREAD)
    assert result.ok, result.describe()
    found = stray_reprs(nbformat.read(result.notebook, as_version=4))
    assert not found, f"stray reprs above figures (end the line with ';'): {found}"
    assert result.peak_bytes is not None, "could not measure the kernel's peak memory"
    assert result.peak_bytes <= result.budget.memory_bytes, "; ".join(result.over_budget())
