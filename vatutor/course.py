"""The student's working copy of the course: lectures shipped in the package, copied once.

A wheel carries the lecture notebooks as package data (``vatutor/lectures/``;
in a source checkout they are the repository's ``lectures/``).
:func:`prepare_course` copies them into a working folder on first start and
records the SHA-256 of every file it writes in ``.vatutor/manifest.json``.
A file whose hash no longer matches was edited by the student and is never
overwritten: with ``update=True`` a newer shipped version is written beside
it as ``NN_name.updated-<hash>.ipynb``; unedited copies are replaced, and
lectures the folder does not have yet are added.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

MANIFEST = Path(".vatutor") / "manifest.json"
DEFAULT_FOLDER = Path("vatutor-course")


def shipped_lectures_dir() -> Path:
    """The lectures this vatutor ships: the package's ``lectures/`` (wheel) or the checkout's."""
    packaged = Path(str(resources.files("vatutor"))) / "lectures"
    if packaged.is_dir() and any(packaged.glob("*.ipynb")):
        return packaged
    checkout = Path(__file__).resolve().parents[1] / "lectures"
    if checkout.is_dir() and any(checkout.glob("*.ipynb")):
        return checkout
    raise FileNotFoundError("this vatutor installation has no lectures: neither vatutor/lectures/ "
                            "(a wheel) nor lectures/ beside the source tree (a checkout)")


def shipped_lectures() -> list:
    """The shipped lecture notebooks (``NN_name.ipynb``), sorted by name."""
    return sorted(p for p in shipped_lectures_dir().glob("*.ipynb") if not p.name.startswith("."))


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class CourseReport:
    """What :func:`prepare_course` did, file names relative to the folder."""
    folder: Path
    copied: list = field(default_factory=list)      # new in the folder
    replaced: list = field(default_factory=list)    # unedited copies replaced by a newer version
    beside: list = field(default_factory=list)      # newer versions written beside edited copies
    pending: list = field(default_factory=list)     # new or changed lectures left for --update

    def lines(self) -> list:
        out = []
        if self.copied:
            out.append(f"copied {len(self.copied)} lecture(s) into {self.folder}")
        if self.replaced:
            out.append("updated (you had not edited them): " + ", ".join(self.replaced))
        if self.beside:
            out.append("newer versions beside your edited copies: " + ", ".join(self.beside))
        if self.pending:
            out.append(f"{len(self.pending)} lecture(s) are new or changed in this vatutor "
                       f"({', '.join(self.pending)}): run `vatutor start --update` to add them "
                       "(your edited notebooks are never overwritten)")
        return out


def _read_manifest(folder: Path) -> dict:
    path = folder / MANIFEST
    if not path.is_file():
        return {}
    try:
        return dict(json.loads(path.read_text()).get("files", {}))
    except (ValueError, AttributeError):
        return {}


def _write_manifest(folder: Path, files: dict) -> None:
    path = folder / MANIFEST
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"files": dict(sorted(files.items()))}, indent=1) + "\n")


def prepare_course(folder: Path | str = DEFAULT_FOLDER, *, update: bool = False,
                   source: Path | str | None = None) -> CourseReport:
    """Copy the shipped lectures (or ``source``'s ``*.ipynb``) into ``folder``.

    First call (no manifest): every lecture is copied. Later calls copy
    nothing unless ``update``; they list the new or changed lectures in
    ``pending``. With ``update``: a lecture missing from the folder is
    copied; a copy the student has not edited (its hash is the one recorded
    when it was written) is replaced by a changed version; an edited copy is
    kept and the changed version is written beside it.
    """
    folder = Path(folder).expanduser().resolve()
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"--dir {folder} exists and is not a folder")
    lectures = (sorted(Path(source).glob("*.ipynb")) if source is not None else shipped_lectures())
    if not lectures:
        raise FileNotFoundError(f"no lecture notebooks to copy from {source or shipped_lectures_dir()}")
    folder.mkdir(parents=True, exist_ok=True)
    files = _read_manifest(folder)
    first = not (folder / MANIFEST).is_file()
    report = CourseReport(folder)
    for src in lectures:
        name, new_hash = src.name, sha256(src)
        dest = folder / name
        if not dest.exists():
            if first or update:
                shutil.copyfile(src, dest)
                files[name] = new_hash
                report.copied.append(name)
            elif name not in files:
                report.pending.append(name)
            continue
        recorded = files.get(name)
        if recorded == new_hash:
            continue                                  # shipped version unchanged
        current = sha256(dest)
        if current == new_hash:                       # already the shipped version
            files[name] = new_hash
            continue
        edited = recorded is None or current != recorded
        beside = folder / f"{src.stem}.updated-{new_hash[:8]}.ipynb"
        if edited and beside.exists():                # this version is already beside it
            continue
        if not update:
            report.pending.append(name)
            continue
        if not edited:
            shutil.copyfile(src, dest)
            files[name] = new_hash
            report.replaced.append(name)
        else:
            shutil.copyfile(src, beside)
            files[beside.name] = new_hash
            report.beside.append(beside.name)
    _write_manifest(folder, files)
    return report
