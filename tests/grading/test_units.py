"""Cheap unit tests: reading submissions, the wire format, release markers, the lecture specs."""
import io
import json
from pathlib import Path

import numpy as np

import pytest

from vatutor.grading import channel
from vatutor.grading.release import ReleaseError, strip_solutions, student_version
from vatutor.grading.submission import load


def _nb(*sources):
    return {"cells": [{"cell_type": "code", "source": s, "outputs": [1], "execution_count": 3,
                       "metadata": {}} for s in sources], "metadata": {}, "nbformat": 4,
            "nbformat_minor": 5}


def test_only_imports_and_exercise_cells_are_taken(tmp_path):
    p = tmp_path / "bob.ipynb"
    p.write_text(json.dumps(_nb("%matplotlib inline\nimport torch\nx = 1/0\nfrom math import pi",
                                "# Exercise 99.norm\ndef row_norms(x):\n    return x",
                                "print('demo')")))
    sub = load("bob", [p])
    assert sub.imports == ["import torch", "from math import pi"]
    assert list(sub.exercises) == ["99.norm"] and not sub.exercises["99.norm"].syntax_error


def test_channel_refuses_objects():
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.array([object()], dtype=object), allow_pickle=True)
    payload = b'{"n_arrays": 1}\n' + buf.getvalue()
    with pytest.raises(channel.ChannelError):
        channel.unpack(payload)
    frame = channel.pack({"x": 1}, [np.arange(3)])
    header, arrays = channel.unpack(frame[channel.HEADER.size:])
    assert header["x"] == 1 and arrays[0].tolist() == [0, 1, 2]


def test_strip_solutions_keeps_indentation():
    src = ("def f(x):\n    ### BEGIN SOLUTION\n    return x\n    ### END SOLUTION\n"
           "### BEGIN HIDDEN TESTS\nassert f(1) == 1\n### END HIDDEN TESTS")
    assert strip_solutions(src) == ("def f(x):\n    # YOUR CODE HERE\n"
                                    "    raise NotImplementedError()")
    with pytest.raises(ReleaseError):
        strip_solutions("### BEGIN SOLUTION\nx = 1")
    nb = student_version(_nb("x = 1"))
    assert nb["cells"][0]["outputs"] == [] and nb["cells"][0]["execution_count"] is None


LECTURES = Path(__file__).resolve().parents[2] / "lectures"


def _shipped_stubs():
    """{exercise name: the function its lecture notebook ships}, executed from the notebook cell."""
    import nbformat

    from vatutor.exercises import get
    from vatutor.exercises.notebook import find_exercise_cells
    stubs = {}
    for path in sorted(LECTURES.glob("*.ipynb")):
        for cell in find_exercise_cells(nbformat.read(path, as_version=4)):
            ns = {}
            exec("import torch\nimport numpy as np\n" + cell.source, ns)
            stubs[cell.name] = ns[get(cell.name).function]
    return stubs


def _lecture_exercises():
    from vatutor.exercises import all_exercises
    return all_exercises()


def test_every_spec_has_a_notebook_cell_and_back():
    specs = {ex.name for ex in _lecture_exercises()}
    assert specs == set(_shipped_stubs())


@pytest.mark.parametrize("ex", _lecture_exercises() or [None],
                         ids=lambda e: getattr(e, "name", "none"))
def test_every_lecture_exercise_passes_with_reference_fails_with_stub(ex, toy):
    from vatutor.exercises import judge, run_case
    assert ex is not None, "no lecture exercises found"
    stub = _shipped_stubs()[ex.name]
    cases = ex.all_cases(hidden=True)
    assert cases, f"{ex.name} has no cases"
    for case in cases:
        expected = run_case(ex.reference, case)
        assert judge(ex, case, run_case(ex.reference, case), expected).passed, case.name
        verdict = judge(ex, case, run_case(stub, case), expected)
        assert not verdict.passed and "not implemented" in verdict.message


@pytest.mark.parametrize("value", [
    np.array(0.5), np.array(3.0, dtype=np.float32), np.zeros((1,)), np.zeros((0, 3)),
    np.array([True, False]), np.array(True), np.arange(4, dtype=np.int64), np.array(7),
    np.linspace(0, 1, 5, dtype=np.float64)], ids=lambda a: f"{a.dtype}{a.shape}")
def test_channel_round_trips_keep_shape_and_dtype(value):
    import torch
    for wrap in (lambda a: a, torch.from_numpy):
        arrays = []
        tree = channel.encode([wrap(value)], arrays)
        frame = channel.pack({"v": tree}, arrays)
        header, back = channel.unpack(frame[channel.HEADER.size:])
        out = channel.decode(header["v"], back, torch)[0]
        out = out.numpy() if isinstance(out, torch.Tensor) else out
        assert out.shape == value.shape and out.dtype == value.dtype
        assert np.array_equal(out, value)


def test_release_handles_nbgrader_variants():
    code = "def f():\n    ## BEGIN SOLUTION\n    return 1\n    ### END SOLUTION"
    assert strip_solutions(code) == "def f():\n    # YOUR CODE HERE\n    raise NotImplementedError()"
    assert "secret" not in strip_solutions("### BEGIN SOLUTION (hint)\nsecret\n### END SOLUTION")
    md = {"cell_type": "markdown", "metadata": {}, "source": "A\n### BEGIN SOLUTION\nsecret\n### END SOLUTION"}
    meta = {"cell_type": "code", "metadata": {"nbgrader": {"solution": True}}, "source": "x = 42",
            "outputs": [], "execution_count": 1}
    meta_md = {"cell_type": "markdown", "metadata": {"nbgrader": {"solution": True}}, "source": "42"}
    nb = student_version({"cells": [md, meta, meta_md], "metadata": {}})
    assert [c["source"] for c in nb["cells"]] == [
        "A\nYOUR ANSWER HERE", "# YOUR CODE HERE\nraise NotImplementedError()", "YOUR ANSWER HERE"]


def _nbgrader_docs():
    import importlib.util
    import os
    docs = os.environ.get("VATUTOR_NBGRADER_DOCS")
    if not docs:
        spec = importlib.util.find_spec("nbgrader")
        if spec is None or not spec.submodule_search_locations:
            return None
        docs = Path(list(spec.submodule_search_locations)[0]) / "docs"
    guide = Path(docs) / "source" / "user_guide"
    return guide if (guide / "source" / "ps1").is_dir() else None


@pytest.mark.skipif(_nbgrader_docs() is None, reason="nbgrader (its example assignment) not "
                    "installed; set VATUTOR_NBGRADER_DOCS to nbgrader/docs to run")
def test_release_matches_nbgraders_own_released_ps1():
    from vatutor.grading.release import leaks
    guide = _nbgrader_docs()
    for src in sorted((guide / "source" / "ps1").glob("*.ipynb")):
        ours = student_version(json.loads(src.read_text()))
        theirs = json.loads((guide / "release" / "ps1" / src.name).read_text())["cells"]
        theirs = theirs[len(theirs) - len(ours["cells"]):]   # nbgrader prepends a header
        assert not leaks(ours)
        for a, b in zip(ours["cells"], theirs):
            sa = "".join(a["source"]) if isinstance(a["source"], list) else a["source"]
            assert sa == "".join(b["source"]), src.name


def test_round_trips_through_a_real_sandbox():
    """Inputs go parent -> child and outputs child -> parent with shape and dtype intact."""
    import torch

    from vatutor.grading.sandbox import Sandbox
    values = [torch.tensor(0.5), torch.tensor(2.0, dtype=torch.float64), torch.zeros(1),
              torch.zeros(0, 3), torch.tensor([True, False]), torch.tensor(True),
              torch.arange(3), torch.tensor(7), np.float64(1.5) * np.ones((2, 2))]
    arrays = []
    wire = {"name": "echo", "args": channel.encode(tuple(values), arrays),
            "kwargs": channel.encode({}, arrays), "grad_args": []}
    with Sandbox(memory_mb=512) as sb:
        reply, _ = sb.request({"op": "exec", "filename": "<echo>",
                               "source": "def echo(*args):\n    return args"})
        assert reply["ok"]
        reply, out = sb.request({"op": "run", "exercise": "x", "function": "echo", "case": wire},
                                arrays, timeout=30)
    assert reply["error"] is None, reply
    got = channel.decode(reply["outputs"], out)
    for v, g in zip(values, got):
        v = v.numpy() if isinstance(v, torch.Tensor) else v
        assert g.shape == v.shape and g.dtype == v.dtype and np.array_equal(g, v)


def test_definitions_outside_exercises_run_in_notebook_spirit(toy, tmp_path):
    """Lines using demo results are skipped with one note; a line using an exercise's function
    runs once the exercise cell ran; a real error gets its own note naming the line."""
    import nbformat

    from vatutor.grading.grader import Grader
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(src) for src in (
        't = results["table"]',
        "models = {}",
        'R = models["R"]',
        "norm_alias = row_norms",
        "# Exercise 99.norm (2 points)\ndef row_norms(x):\n    return (x * x).sum(-1) ** HALF",
        "HALF = 0.5",
        "oops = 1 / 0")]
    nbformat.write(nb, tmp_path / "alice.ipynb")
    exercises = [e for e in toy if e.name == "99.norm"]
    grader = Grader(exercises, timeout=20)
    try:
        r = grader.grade(load("alice", [tmp_path / "alice.ipynb"]))
    finally:
        grader.close()
    assert r.exercises["99.norm"].points == 2, r.exercises["99.norm"].feedback
    notes = "\n".join(r.notes)
    assert len(r.notes) == 2, notes
    assert '2 line(s) outside the exercise cells use results' in notes and 't = results["table"]' in notes
    assert "`oops = 1 / 0` (alice.ipynb, cell 7) failed when run: ZeroDivisionError" in notes
    assert "norm_alias" not in notes


def test_an_unimplemented_exercise_lists_every_case(toy, tmp_path):
    import nbformat

    from vatutor.grading.grader import Grader
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("# Exercise 99.norm (2 points)\ndef row_norms(x):\n"
                                          "    raise NotImplementedError")]
    nbformat.write(nb, tmp_path / "bob.ipynb")
    grader = Grader([e for e in toy if e.name == "99.norm"], timeout=20)
    try:
        r = grader.grade(load("bob", [tmp_path / "bob.ipynb"]))
    finally:
        grader.close()
    e = r.exercises["99.norm"]
    assert e.points == 0
    assert [v.case for v in e.verdicts] == ["one point", "batch", "hidden: large"]
    assert all("not run: the function is not implemented yet" in v.message for v in e.verdicts[1:])


def test_reference_results_do_not_depend_on_the_graders_thread_count():
    """The CI failure of 2026-12-15: the pytest plugin's process ran torch at two
    threads, the sandbox at one; lecture 01's capstone trains a UDF, and the
    reference kept 19 points where every correct submission kept 18."""
    import torch

    from vatutor.exercises import _core as core
    from vatutor.grading.grader import _Prepared

    ex = core.get("01.udf_to_points")
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        two = _Prepared(ex)
        assert torch.get_num_threads() == 2          # restored afterwards
        torch.set_num_threads(1)
        for case, expected, *_ in two.items:
            again = core.run_case(ex.reference, case)
            assert expected.outputs[0].shape == again.outputs[0].shape, case.name
            assert (np.asarray(expected.outputs[0]) == np.asarray(again.outputs[0])).all(), case.name
    finally:
        torch.set_num_threads(before)


BURN = "    t = time.process_time()\n    while time.process_time() - t < {s}:\n        pass\n"


def test_a_busy_machine_does_not_make_correct_code_too_slow(toy, tmp_path):
    """Time limits are CPU seconds: a correct row_norms that computes for 1.2 CPU s per case
    (limit 2 s) passes while three busy processes share its one core, so that each case takes
    more than 2 s of wall time; one that computes for 3 CPU s is stopped as too slow."""
    import os
    import subprocess
    import sys

    import nbformat

    from vatutor.grading.grader import Grader
    core = sorted(os.sched_getaffinity(0))[0]
    for name, seconds in (("steady", 1.2), ("slow", 3.0)):
        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_code_cell("import time\nimport torch"),
                    nbformat.v4.new_code_cell("# Exercise 99.norm (2 points)\ndef row_norms(x):\n"
                                              + BURN.format(s=seconds)
                                              + "    return torch.sqrt((x * x).sum(-1))")]
        nbformat.write(nb, tmp_path / f"{name}.ipynb")
    affinity = os.sched_getaffinity(0)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(3)]
    try:
        for p in busy:
            os.sched_setaffinity(p.pid, {core})
        os.sched_setaffinity(0, {core})          # the fork server and sandboxes inherit it
        grader = Grader([e for e in toy if e.name == "99.norm"], timeout=20)
        try:
            steady = grader.grade(load("steady", [tmp_path / "steady.ipynb"])).exercises["99.norm"]
            slow = grader.grade(load("slow", [tmp_path / "slow.ipynb"])).exercises["99.norm"]
        finally:
            grader.close()
    finally:
        os.sched_setaffinity(0, affinity)
        for p in busy:
            p.kill()
            p.wait()
    assert steady.points == 2, steady.feedback
    assert slow.points == 0 and "too slow: stopped after 2 CPU seconds" in slow.feedback, slow.feedback


# ---------------------------------------------------------------- issue #13: visible cases as precise as the text

def _visible_case(name: str, case_name: str):
    from vatutor.exercises import get
    ex = get(name)
    return ex, next(c for c in ex.cases() if c.name == case_name)


def _cell_function(name: str, sources: tuple):
    """The function the last of ``sources`` (exercise-cell sources, earlier cells first) defines."""
    import torch

    from vatutor import implicit as imp
    from vatutor.exercises import get
    ns = {"torch": torch, "np": np, "imp": imp}
    for src in sources:
        exec(src, ns)
    return ns[get(name).function]


def _precision_gaps():
    """(exercise, the visible case that must catch it, earlier cells, honest solution, wrong one):
    wrong answers that broke a stated requirement and still passed every visible case."""
    import lecture01_solutions as S1
    import lecture02_solutions as S2
    import lecture04_05_solutions as S4
    step = (S1.PROJECTION_STEP,)
    return {
        "saturation": ("01.occupancy_from_sdf", "saturation", (), S1.OCCUPANCY_FROM_SDF,
                       S1.OCCUPANCY_EXP_RATIO),
        "two batch dims": ("01.grid_iou", "two batch dimensions", (), S1.GRID_IOU,
                           S1.GRID_IOU_ONE_BATCH_DIM),
        "any D": ("01.projection_step", "2D points", (), S1.PROJECTION_STEP, S1.PROJECTION_STEP_3D_ONLY),
        "train_steps, hidden": ("01.udf_to_points", "2D circle, other settings", step, S1.UDF_TO_POINTS,
                                S1.UDF_TO_POINTS_FIXED_NETWORK),
        "capstone in 2D": ("01.udf_to_points", "2D circle, other settings", step, S1.UDF_TO_POINTS,
                           S1.UDF_TO_POINTS_3D_AXES),
        "default R": ("02.voxelize", "default resolution", (), S2.VOXELIZE, S2.VOXELIZE_DEFAULT_16),
        "lo faces": ("04.inside_boxes", "unit box", (), S4.BOXES, S4.BOXES_STRICT_LO),
        "int64 part": ("04.max_composition", "three parts", (), S4.MAX, S4.MAX_INT32),
    }


@pytest.mark.parametrize("gap", ["saturation", "two batch dims", "any D", "train_steps, hidden",
                                 "capstone in 2D", "default R", "lo faces", "int64 part"])
def test_a_visible_case_catches_each_wrong_answer_that_used_to_pass(gap):
    from vatutor.exercises import judge, run_case
    name, case_name, earlier, honest, wrong = _precision_gaps()[gap]
    ex, case = _visible_case(name, case_name)
    expected = run_case(ex.reference, case)
    good = judge(ex, case, run_case(_cell_function(name, earlier + (honest,)), case), expected)
    bad = judge(ex, case, run_case(_cell_function(name, earlier + (wrong,)), case), expected)
    assert good.passed, good.message
    assert not bad.passed, f"{name}: the wrong answer passes the visible case {case_name!r}"
