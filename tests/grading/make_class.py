"""Build a test class of lecture 01 submissions, in every layout, from the lecture notebook.

    python tests/grading/make_class.py OUT_DIR      # writes OUT_DIR/... and prints the expected points

Each student's notebook is the shipped lecture notebook with some exercise
cells replaced by honest solutions (written from the notebook's text, not
copied from the library), so the class follows the notebook as it changes.
EXPECTED holds the points each student must get, per exercise (partial
credit: each of an exercise's visible + hidden cases carries an equal share).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from vatutor.exercises.notebook import replace_exercises

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lecture01_solutions import SPHERE_TRACE_STEP  # noqa: E402

LECTURE = Path(__file__).resolve().parents[2] / "lectures" / "01_shape_representations.ipynb"
NAME = LECTURE.name

OCC = '''# Exercise 01.occupancy_from_sdf (2 points)
def occupancy_from_sdf(sdf, temperature=0.0):
    if temperature == 0:
        return (sdf < 0).to(sdf.dtype)
    return torch.sigmoid(-sdf / temperature)
'''
# the helper _occupied lives in another cell; %%time and a comment come before the heading
IOU = '''%%time
# my solution
# Exercise 01.grid_iou (2 points)
def grid_iou(occ_a, occ_b):
    a, b = _occupied(occ_a), _occupied(occ_b)
    inter = (a & b).flatten(-3).sum(-1).double()
    union = (a | b).flatten(-3).sum(-1).double()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
'''
HELPER = '''THRESHOLD = 0.5

def _occupied(occ):
    return occ if occ.dtype == torch.bool else occ >= THRESHOLD

print("a demo call that the grader must not run", 1 / 0 if False else 0)
'''
# forgets the empty-union rule: fails the visible case "empty grids" and the hidden case
# "both empty" (2 of the 10 cases: 7 visible, 3 hidden)
IOU_NO_EMPTY = '''# Exercise 01.grid_iou (2 points)
def grid_iou(occ_a, occ_b):
    a = occ_a if occ_a.dtype == torch.bool else occ_a >= 0.5
    b = occ_b if occ_b.dtype == torch.bool else occ_b >= 0.5
    inter = (a & b).flatten(-3).sum(-1).double()
    union = (a | b).flatten(-3).sum(-1).double()
    return inter / union
'''
PROJ = '''# Exercise 01.projection_step (3 points)
def projection_step(points, distances, gradients):
    n = gradients.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return points - distances[..., None] * gradients / n
'''
TRACE = SPHERE_TRACE_STEP      # the same honest sphere-tracing step as lecture01_solutions
UDF = '''# Exercise 01.udf_to_points (4 points)
def udf_to_points(points, distances, bounds, seeds, steps=7, threshold=0.005, train_steps=200, hidden=32):
    net, _ = imp.train_udf(points, distances, bounds, train_steps, batch=512, hidden=hidden,
                           seed=0, progress=False)
    q = seeds
    for _ in range(steps):
        u, g = imp.udf_and_gradient(net, q)
        q = projection_step(q, u, g)
    with torch.no_grad():
        u = net(q)
    inside = ((q >= bounds[0]) & (q <= bounds[1])).all(-1)
    return q[(u < threshold) & inside]
'''
FULL = {"01.occupancy_from_sdf": 2, "01.projection_step": 3, "01.sphere_trace_step": 2,
        "01.grid_iou": 2, "01.udf_to_points": 4}
ZERO = {k: 0 for k in FULL}
PARTIAL_IOU = round(2 * 8 / 10, 4)

# student id -> expected points per exercise
EXPECTED = {
    "alice": FULL,                                         # folder: lecture + stray Untitled
    "bob": dict(ZERO, **{"01.grid_iou": 2, "01.occupancy_from_sdf": 2}),   # flat, helper cell
    "carol": ZERO,                                         # folder with only a PDF
    "dave": dict(ZERO, **{"01.grid_iou": PARTIAL_IOU}),    # + another lecture's notebook
    "erin": ZERO,                                          # the untouched stub
    "frank": dict(FULL, **{"01.grid_iou": PARTIAL_IOU}),   # nbgrader submitted/frank/ps01/
    "s1001": FULL,                                         # Canvas, latest resubmission -1
    "s1002": dict(ZERO, **{"01.sphere_trace_step": 2}),    # Moodle folder
    "s1003": ZERO,                                         # on the roster, no submission
}
ROSTER = ("student,name,email,canvas_id,moodle_id\n"
          "s1001,Grace Smith,grace@uni.example,111,\n"
          "s1002,Heidi Jones,heidi@uni.example,,333\n"
          "s1003,Ivan Petrov,ivan@uni.example,444,\n")


def _notebook(replace: dict, extra_cells=()) -> dict:
    nb = replace_exercises(json.loads(LECTURE.read_text()), replace)
    for i, src in extra_cells:
        nb["cells"].insert(i, {"cell_type": "code", "source": src, "metadata": {},
                               "outputs": [], "execution_count": None, "id": f"extra{i}"})
    return nb


def _write(path: Path, nb) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(nb, indent=1))


def build(root) -> dict:
    """Write the class under ``root``; returns {layout: path(s) to grade} and the roster."""
    root = Path(root)
    all_ok = {"01.occupancy_from_sdf": OCC, "01.grid_iou": IOU, "01.projection_step": PROJ,
              "01.sphere_trace_step": TRACE, "01.udf_to_points": UDF}
    cls = root / "class"
    _write(cls / "alice" / NAME, _notebook(all_ok, [(1, HELPER)]))
    _write(cls / "alice" / "Untitled.ipynb", _notebook({}))                 # a stray stub copy
    _write(cls / "bob.ipynb", _notebook({"01.grid_iou": IOU, "01.occupancy_from_sdf": OCC},
                                        [(1, HELPER)]))
    (cls / "carol").mkdir(parents=True)
    (cls / "carol" / "report.pdf").write_bytes(b"%PDF-1.4 not a notebook")
    _write(cls / "dave" / NAME, _notebook({"01.grid_iou": IOU_NO_EMPTY}))
    other = LECTURE.parent / "03_body_models_and_lbs.ipynb"
    _write(cls / "dave" / other.name, json.loads(other.read_text()))
    _write(cls / "erin.ipynb", _notebook({}))
    sub = root / "course" / "submitted" / "frank" / "ps01"
    _write(sub / NAME, _notebook(dict(all_ok, **{"01.grid_iou": IOU_NO_EMPTY}), [(1, HELPER)]))
    (sub / "timestamp.txt").write_text("2026-03-02 10:00:00.000000 UTC")
    canvas = root / "canvas"
    stem = NAME[:-len(".ipynb")]
    _write(canvas / f"smithgrace_111_900001_{stem}.ipynb", _notebook({}))
    _write(canvas / f"smithgrace_111_900002_{stem}-1.ipynb", _notebook(all_ok, [(1, HELPER)]))
    moodle = root / "moodle" / "Heidi Jones_333_assignsubmission_file_"
    _write(moodle / NAME, _notebook({"01.sphere_trace_step": TRACE}))
    (root / "roster.csv").write_text(ROSTER)
    t = 1772445600.0   # 2026-03-02 10:00 UTC: every file "on time" except frank's timestamp
    for p in list(root.rglob("*.ipynb")) + list(root.rglob("*.pdf")):
        os.utime(p, (t - 86400, t - 86400))
    return {"class": cls, "nbgrader": root / "course", "canvas": canvas,
            "moodle": root / "moodle", "roster": root / "roster.csv"}


if __name__ == "__main__":
    paths = build(sys.argv[1] if len(sys.argv) > 1 else "class_out")
    print(json.dumps({k: str(v) for k, v in paths.items()}, indent=1))
    print(json.dumps(EXPECTED, indent=1))
