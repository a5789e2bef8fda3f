"""Packaging hook: the project's metadata lives in pyproject.toml.

The lecture notebooks live in the repository's ``lectures/`` (where the
course is edited and Binder opens them). This hook ships them in the wheel
as package data, ``vatutor/lectures/*.ipynb``, so that an installed vatutor
has its lectures (``vatutor start`` copies them into a working folder).
"""
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

LECTURES = Path(__file__).resolve().parent / "lectures"


class BuildPyWithLectures(build_py):
    def run(self):
        super().run()
        target = Path(self.build_lib) / "vatutor" / "lectures"
        target.mkdir(parents=True, exist_ok=True)
        for notebook in sorted(LECTURES.glob("*.ipynb")):
            shutil.copyfile(notebook, target / notebook.name)


setup(cmdclass={"build_py": BuildPyWithLectures})
