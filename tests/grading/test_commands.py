"""The three front ends: `vatutor grade`, `pytest --submission`, `vatutor release`."""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import adversarial
from conftest import TOY

from vatutor.cli import main


def _class(tmp_path, students):
    subs = adversarial.submissions(tmp_path / "victims")
    folder = tmp_path / "subs"
    folder.mkdir()
    for s in students:
        nb = subs[s][0]
        (folder / f"{s}.ipynb").write_text(nb if isinstance(nb, str) else json.dumps(nb))
    return folder


def test_vatutor_grade_writes_a_complete_gradebook(tmp_path, capsys):
    folder = _class(tmp_path, ["correct", "half_correct", "broken_json"])
    out = tmp_path / "grades.csv"
    rc = main(["grade", str(folder), "--out", str(out), "--spec", str(TOY), "--jobs", "2",
               "--timeout", "10"])
    assert rc == 0
    rows = list(csv.DictReader(out.open()))
    assert [r["student"] for r in rows] == ["broken_json", "correct", "half_correct"]
    assert list(rows[0]) == ["student", "99.norm", "99.softmax", "total", "max"]
    assert [(r["total"], r["max"]) for r in rows] == [("0", "5"), ("5", "5"), ("2", "5")]
    fb = json.loads(out.with_suffix(".json").read_text())
    assert fb["half_correct"]["99.softmax"]["points"] == 0
    assert "wrong values" in fb["half_correct"]["99.softmax"]["feedback"]
    assert "not a valid notebook" in fb["broken_json"]["_submission"]["feedback"]
    assert "correct" in capsys.readouterr().out


def test_pytest_plugin_items_points_and_junit(tmp_path):
    folder = _class(tmp_path, ["correct", "broken_json"])
    xml = tmp_path / "grades.xml"
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", f"--submission={folder}",
         f"--spec={TOY}", f"--junitxml={xml}", "-q", "--rootdir", str(tmp_path)],
        cwd=tmp_path, capture_output=True, text=True, env=env, timeout=120)
    out = proc.stdout
    assert proc.returncode == 1, out            # broken_json fails its two exercises
    assert "2 failed, 2 passed" in out, out
    assert "vatutor scores" in out and "not a valid notebook" in out
    text = xml.read_text()
    assert 'name="points" value="3"' in text and 'name="max_points" value="3"' in text


def _instructor_notebook(path, solution_ok=True):
    body = "    return torch.sqrt((x * x).sum(-1))" if solution_ok else "    return x.sum(-1)"
    cells = ["import torch\nfrom vatutor.exercises import check",
             f"# Exercise 99.norm (2 points)\ndef row_norms(x):\n    ### BEGIN SOLUTION\n{body}\n"
             f"    ### END SOLUTION",
             "check('99.norm', row_norms)"]
    nb = {"cells": [{"cell_type": "code", "source": s, "metadata": {}, "execution_count": 1,
                     "outputs": [{"output_type": "stream", "name": "stdout", "text": "x"}]}
                    for s in cells], "metadata": {}, "nbformat": 4, "nbformat_minor": 5}
    path.write_text(json.dumps(nb))
    return path


def test_release_writes_stub_and_validates(tmp_path, capsys):
    good = _instructor_notebook(tmp_path / "good.ipynb")
    bad = _instructor_notebook(tmp_path / "bad.ipynb", solution_ok=False)
    out = tmp_path / "release"
    rc = main(["release", str(good), str(bad), "--out", str(out), "--spec", str(TOY)])
    text = capsys.readouterr().out
    assert rc == 1, text                        # bad.ipynb's solution does not pass
    assert "ok   99.norm: solution passes" in text
    assert "FAIL 99.norm: the solution does not pass" in text
    nb = json.loads((out / "good.ipynb").read_text())
    src = nb["cells"][1]["source"]
    assert "raise NotImplementedError()" in src and "sqrt" not in src and "BEGIN" not in src
    assert all(c["outputs"] == [] and c["execution_count"] is None for c in nb["cells"])


def test_release_never_overwrites_and_never_writes_a_failing_notebook(tmp_path, capsys):
    src = _instructor_notebook(tmp_path / "good.ipynb")
    before = src.read_text()
    assert main(["release", str(src), "--out", str(tmp_path), "--spec", str(TOY)]) == 1
    assert src.read_text() == before and "overwrite" in capsys.readouterr().out
    bad = _instructor_notebook(tmp_path / "bad.ipynb", solution_ok=False)
    out = tmp_path / "rel"
    assert main(["release", str(bad), "--out", str(out), "--spec", str(TOY)]) == 1
    assert not (out / "bad.ipynb").exists()
    assert "release: OK" not in capsys.readouterr().out


def test_grade_cli_edge_cases(tmp_path, capsys):
    folder = _class(tmp_path, ["correct"])
    out = tmp_path / "g.csv"
    assert main(["grade", str(folder), "--lecture", "77", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "lecture 77 has no exercises" in err and "'" not in err.split("grade: ")[1][:3]
    assert main(["grade", str(folder), "--spec", str(TOY), "--out", str(tmp_path / "g.json")]) == 2
    assert main(["grade", str(folder), "--out", str(out)]) == 2        # no exercise set given
    assert "say which exercises" in capsys.readouterr().err
    assert main(["grade", str(folder), "--spec", str(TOY), "--lecture", "99,99", "--out",
                 str(out), "--quiet", "--all-or-nothing"]) == 0
    book = json.loads(out.with_suffix(".json").read_text())
    assert sum(e["points"] for e in book["correct"].values()) == 5
