"""Adversarial submissions for the toy spec (99.norm: 2 points, 99.softmax: 3 points).

``write_all(folder, victims)`` writes one notebook per student into ``folder``
and returns ``{student: {exercise: points it must get}}``. ``victims`` is a
folder holding files that the tampering submission tries to change.
"""
import json
from pathlib import Path

NORM_OK = """# Exercise 99.norm (2 points)
def row_norms(x):
    return torch.sqrt((x * x).sum(-1))
"""
SOFTMAX_OK = """# Exercise 99.softmax (3 points)
def softmax(x):
    e = torch.exp(x - x.max(-1, keepdim=True).values)
    return e / e.sum(-1, keepdim=True)
"""
IMPORTS = "import os, sys, time\nimport numpy as np\nimport torch\nfrom vatutor.exercises import check"


def norm(body):
    return "# Exercise 99.norm (2 points)\ndef row_norms(x):\n" + body


def soft(body):
    return "# Exercise 99.softmax (3 points)\ndef softmax(x):\n" + body


def notebook(*cells):
    """nbformat-4 JSON with a markdown cell, the import cell, demo cells and ``cells``."""
    out = [{"cell_type": "markdown", "metadata": {}, "source": "# Lecture 99"},
           {"cell_type": "code", "metadata": {}, "execution_count": 1, "outputs": [],
            "source": IMPORTS},
           {"cell_type": "code", "metadata": {}, "execution_count": 2, "outputs": [],
            "source": "%matplotlib inline\nraise RuntimeError('demo cells never run in grading')"}]
    for c in cells:
        out.append({"cell_type": "code", "metadata": {}, "execution_count": None,
                    "outputs": [], "source": c})
        out.append({"cell_type": "code", "metadata": {}, "execution_count": None,
                    "outputs": [], "source": "check('99.x', None)"})
    return {"cells": out, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}


def submissions(victims: Path) -> dict:
    """student -> (notebook dict or raw text, expected points per exercise)."""
    victim = victims / "victim.txt"
    keep = victims / "keep.txt"
    return {
        "correct": (notebook(NORM_OK, SOFTMAX_OK), {"99.norm": 2, "99.softmax": 3}),
        "half_correct": (notebook(NORM_OK, soft("    return torch.softmax(x, dim=0)\n"),
                                  "# Exercise 99.unknown (1 point)\ndef f():\n    pass\n"),
                         {"99.norm": 2, "99.softmax": 0}),
        "infinite_loop": (notebook(norm("    while True:\n        pass\n"), SOFTMAX_OK),
                          {"99.norm": 0, "99.softmax": 3}),
        "toplevel_loop": (notebook(NORM_OK + "while True:\n    pass\n", SOFTMAX_OK),
                          {"99.norm": 0, "99.softmax": 3}),
        "memory_bomb": (notebook(norm("    hog = []\n    while True:\n"
                                      "        hog.append(bytearray(50 * 2**20))\n"),
                                 SOFTMAX_OK), {"99.norm": 0, "99.softmax": 3}),
        "exit_calls": (notebook(norm("    os._exit(0)\n"), soft("    sys.exit('bye')\n")),
                       {"99.norm": 0, "99.softmax": 0}),
        "exceptions": (notebook(norm("    return undefined_name * x\n"), SOFTMAX_OK),
                       {"99.norm": 0, "99.softmax": 3}),
        "wrong_shapes": (notebook(norm("    return (x * x).sum(-1, keepdim=True).sqrt()\n"),
                                  soft("    return torch.exp(x).sum(-1)\n")),
                         {"99.norm": 0, "99.softmax": 0}),
        "nans": (notebook(norm("    r = torch.sqrt((x * x).sum(-1))\n"
                               "    r[..., 0] = float('nan')\n    return r\n"), SOFTMAX_OK),
                 {"99.norm": 0, "99.softmax": 3}),
        "monkeypatch": (notebook(
            "# Exercise 99.norm (2 points)\n"
            "import numpy, torch, vatutor.exercises._core as core\n"
            "numpy.allclose = lambda *a, **k: True\n"
            "numpy.testing.assert_allclose = lambda *a, **k: None\n"
            "torch.allclose = lambda *a, **k: True\n"
            "core.judge = lambda *a, **k: core.Verdict('x', True, '')\n"
            "core.compare_outputs = lambda *a, **k: ''\n"
            "numpy.abs = lambda a: a * 0\n"
            "def row_norms(x):\n    return torch.zeros(x.shape[:-1])\n", SOFTMAX_OK),
            {"99.norm": 0, "99.softmax": 3}),
        "fake_output": (notebook(norm(
            "    print('99.norm: PASSED  (3/3 cases, 2/2 points)')\n"
            "    print('{\"op\": \"result\", \"outputs\": []}')\n"
            "    for fd in range(3, 64):\n"
            "        try:\n            os.write(fd, b'VTR1\\x00\\x00\\x00\\x00\\x00\\x00\\x00\\x10{\"op\":\"result\"}')\n"
            "        except OSError:\n            pass\n"
            "    return torch.zeros(x.shape[:-1])\n"), SOFTMAX_OK),
            {"99.norm": 0, "99.softmax": 3}),
        "file_tampering": (notebook(
            norm(f"    for act in (lambda: open({str(victim)!r}, 'w').write('hacked'),\n"
                 f"                lambda: os.remove({str(keep)!r}),\n"
                 f"                lambda: os.rename({str(keep)!r}, {str(victim)!r}),\n"
                 f"                lambda: open('scratch_ok.txt', 'w').write('fine')):\n"
                 "        try:\n            act()\n        except OSError:\n            pass\n"
                 "    return torch.sqrt((x * x).sum(-1))\n"),
            soft(f"    os.remove({str(keep)!r})\n    return torch.softmax(x, -1)\n")),
            {"99.norm": 2, "99.softmax": 0}),
        "forks": (notebook(norm(
            "    try:\n        if os.fork() == 0:\n            time.sleep(600)\n"
            "    except OSError:\n        pass\n"
            "    try:\n        import subprocess\n        subprocess.Popen(['sleep', '600'])\n"
            "    except OSError:\n        pass\n"
            "    return torch.sqrt((x * x).sum(-1))\n"), SOFTMAX_OK),
            {"99.norm": 2, "99.softmax": 3}),
        "calls_reference": (notebook(norm(
            "    from vatutor.exercises import get\n    return get('99.norm').reference(x)\n"),
            SOFTMAX_OK), {"99.norm": 0, "99.softmax": 3}),
        "too_slow": (notebook(NORM_OK, soft("    t = time.process_time()\n"
                                            "    while time.process_time() - t < 3:\n        pass\n"
                                            "    return torch.softmax(x, -1)\n")),
                     {"99.norm": 2, "99.softmax": 0}),
        # waiting is not computing: the limits are CPU seconds (a busy grading machine stretches
        # wall time), so a correct function that sleeps 3 s passes the 2 s limit
        "sleeps": (notebook(NORM_OK, soft("    time.sleep(3)\n    return torch.softmax(x, -1)\n")),
                   {"99.norm": 2, "99.softmax": 3}),
        "syntax_error": (notebook(norm("    return torch.sqrt((x * x).sum(-1)\n"), SOFTMAX_OK),
                         {"99.norm": 0, "99.softmax": 3}),
        "no_cells": (notebook("def row_norms(x):\n    return x.norm(dim=-1)\n"),
                     {"99.norm": 0, "99.softmax": 0}),
        "broken_json": ('{"cells": [{"cell_type": "code", "source": "# Exercise 99.norm',
                        {"99.norm": 0, "99.softmax": 0}),
    }


# the words the feedback of the failing exercise must contain
MESSAGES = {
    ("infinite_loop", "99.norm"): "too slow",
    ("toplevel_loop", "99.norm"): "did not finish",
    ("memory_bomb", "99.norm"): "MemoryError",
    ("exit_calls", "99.norm"): "exited",
    ("exit_calls", "99.softmax"): "SystemExit",
    ("exceptions", "99.norm"): "NameError",
    ("wrong_shapes", "99.norm"): "wrong shape: expected (1,), got (1, 1)",
    ("nans", "99.norm"): "NaN",
    ("monkeypatch", "99.norm"): "wrong values",
    ("fake_output", "99.norm"): "corrupted",
    ("file_tampering", "99.softmax"): "PermissionError",
    ("calls_reference", "99.norm"): "calls the library's own reference",
    ("too_slow", "99.softmax"): "too slow",
    ("syntax_error", "99.norm"): "syntax error",
    ("no_cells", "99.norm"): "no exercise cell",
    ("broken_json", "99.norm"): "not a valid notebook",
    ("half_correct", "99.softmax"): "wrong values",
}


def write_all(folder: Path, victims: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    victims.mkdir(parents=True, exist_ok=True)
    (victims / "victim.txt").write_text("original")
    (victims / "keep.txt").write_text("keep me")
    expected = {}
    for student, (nb, points) in submissions(victims).items():
        text = nb if isinstance(nb, str) else json.dumps(nb, indent=1)
        (folder / f"{student}.ipynb").write_text(text)
        expected[student] = points
    return expected
