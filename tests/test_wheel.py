"""The course works from a wheel: built, installed in a fresh venv outside the checkout, started.

The venv sees the global site-packages (torch, jupyterlab, ...: nothing is
downloaded) and gets only the vatutor wheel (``pip install --no-deps``).
"""
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from servers import get_json, vatutor_server

ROOT = Path(__file__).resolve().parents[1]
LECTURES = sorted(p.name for p in (ROOT / "lectures").glob("*.ipynb"))


def outside_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PIP_NO_INDEX"] = "1"            # nothing to download
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return env


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """Build the wheel from a copy of the sources (the checkout gets no build/ or egg-info)."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "vatutor", src / "vatutor",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copytree(ROOT / "lectures", src / "lectures")
    out = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    str(src), "-w", str(out)], check=True, env=outside_env(), cwd=out)
    [whl] = out.glob("vatutor-*.whl")
    return whl


def test_the_wheel_ships_the_lectures_and_the_body(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert sorted(Path(n).name for n in names if n.startswith("vatutor/lectures/")) == LECTURES
    assert "vatutor/data/body.npz" in names


def test_vatutor_start_from_the_wheel_in_a_fresh_venv(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = str(venv / "bin" / "python")
    env = outside_env()
    subprocess.run([python, "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, env=env)
    home = tmp_path / "home"            # the student's folder: no checkout, no lectures/
    home.mkdir()
    where = subprocess.run([python, "-c", "import vatutor, vatutor.course as c; "
                            "print(vatutor.__file__); print(c.shipped_lectures_dir())"],
                           cwd=home, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(Path(w).is_relative_to(venv) for w in where), where

    course = home / "my-course"
    with vatutor_server(course, python=python, cwd=home, env=env) as base:
        listing = get_json(f"{base}/api/contents?token=vatutor-test")
        assert sorted(item["name"] for item in listing["content"] if item["type"] == "notebook") == LECTURES
        lab = get_json(f"{base}/api/contents/{LECTURES[0]}?token=vatutor-test&content=1")
        assert lab["content"]["cells"], "the copied lecture has no cells"
    assert sorted(p.name for p in course.glob("*.ipynb")) == LECTURES
    assert "copied" in (course.parent / "server.log").read_text()
