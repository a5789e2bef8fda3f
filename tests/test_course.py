"""`vatutor start`'s working copy: lectures copied once, edits never overwritten, --update."""
import json
from argparse import Namespace
from pathlib import Path

import pytest

from vatutor.cli import lab_argv, main
from vatutor.course import MANIFEST, prepare_course, sha256, shipped_lectures


def notebook(text: str) -> str:
    return json.dumps({"cells": [{"cell_type": "markdown", "id": "a", "metadata": {}, "source": text}],
                       "metadata": {}, "nbformat": 4, "nbformat_minor": 5})


@pytest.fixture
def shipped(tmp_path):
    src = tmp_path / "shipped"
    src.mkdir()
    (src / "01_one.ipynb").write_text(notebook("one v1"))
    (src / "02_two.ipynb").write_text(notebook("two v1"))
    return src


def test_first_start_copies_every_lecture(shipped, tmp_path):
    course = tmp_path / "course"
    report = prepare_course(course, source=shipped)
    assert report.copied == ["01_one.ipynb", "02_two.ipynb"]
    assert (course / "01_one.ipynb").read_text() == (shipped / "01_one.ipynb").read_text()
    files = json.loads((course / MANIFEST).read_text())["files"]
    assert files["02_two.ipynb"] == sha256(shipped / "02_two.ipynb")
    again = prepare_course(course, source=shipped)
    assert not (again.copied or again.replaced or again.beside or again.pending)


def test_edited_notebooks_are_never_overwritten(shipped, tmp_path):
    course = tmp_path / "course"
    prepare_course(course, source=shipped)
    (course / "01_one.ipynb").write_text(notebook("one v1 + my answers"))      # the student's work
    (shipped / "01_one.ipynb").write_text(notebook("one v2"))                  # a newer vatutor
    (shipped / "02_two.ipynb").write_text(notebook("two v2"))
    (shipped / "03_three.ipynb").write_text(notebook("three v1"))

    plain = prepare_course(course, source=shipped)                  # plain start: only a notice
    assert plain.pending == ["01_one.ipynb", "02_two.ipynb", "03_three.ipynb"]
    assert not (course / "03_three.ipynb").exists()
    assert "--update" in " ".join(plain.lines())
    assert "my answers" in (course / "01_one.ipynb").read_text()

    upd = prepare_course(course, source=shipped, update=True)
    assert upd.copied == ["03_three.ipynb"]
    assert upd.replaced == ["02_two.ipynb"]                          # unedited: replaced
    assert "two v2" in (course / "02_two.ipynb").read_text()
    assert "my answers" in (course / "01_one.ipynb").read_text()     # edited: kept ...
    [beside] = upd.beside                                            # ... the new one beside it
    assert beside.startswith("01_one.updated-") and "one v2" in (course / beside).read_text()

    after = prepare_course(course, source=shipped, update=True)      # idempotent
    assert not (after.copied or after.replaced or after.beside or after.pending)
    assert not prepare_course(course, source=shipped).pending


def test_a_deleted_lecture_comes_back_only_with_update(shipped, tmp_path):
    course = tmp_path / "course"
    prepare_course(course, source=shipped)
    (course / "02_two.ipynb").unlink()
    assert not prepare_course(course, source=shipped).copied
    assert prepare_course(course, source=shipped, update=True).copied == ["02_two.ipynb"]


def test_the_package_ships_every_lecture_of_the_checkout():
    checkout = sorted(p.name for p in (Path(__file__).resolve().parents[1] / "lectures").glob("*.ipynb"))
    assert [p.name for p in shipped_lectures()] == checkout


def test_start_options_reach_jupyterlab(tmp_path):
    args = Namespace(ip="127.0.0.1", port=8899, token="s3cret", no_browser=True)
    argv = lab_argv(args, tmp_path)
    assert f"--ServerApp.root_dir={tmp_path}" in argv
    for option in ("--ServerApp.ip=127.0.0.1", "--ServerApp.port=8899", "--ServerApp.port_retries=0",
                   "--IdentityProvider.token=s3cret", "--no-browser"):
        assert option in argv
    defaults = lab_argv(Namespace(ip=None, port=None, token=None, no_browser=False), tmp_path)
    assert not any(a.startswith(("--ServerApp.ip", "--ServerApp.port", "--IdentityProvider")) for a in defaults)


def test_start_refuses_a_file_as_folder(tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("x")
    assert main(["start", "--dir", str(f), "--no-browser"]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_every_lecture_says_to_rerun_after_reopening():
    """Saved notebooks lose their live 3D views; each lecture's first cell says so."""
    for path in shipped_lectures():
        first = json.loads(path.read_text())["cells"][0]
        text = "".join(first["source"])
        assert first["cell_type"] == "markdown" and "Reopened a saved notebook?" in text, path.name
        assert "run the cells again" in text, path.name
