"""Which exercises exist: the lecture modules' and the instructors' (``register``, ``load_spec``)."""
from __future__ import annotations

import importlib

from .spec import Exercise

__all__ = ["register", "load_spec", "registered", "get", "all_exercises"]


_REGISTERED: dict = {}   # name -> Exercise, from register() / load_spec()


def register(exercises) -> list:
    """Make exercises (a list, or a module with ``EXERCISES``) known to :func:`get`.

    Registered specs take precedence over the lecture modules. Returns the list.
    """
    exercises = list(getattr(exercises, "EXERCISES", exercises))
    for ex in exercises:
        if not isinstance(ex, Exercise):
            raise TypeError(f"expected Exercise objects, got {type(ex).__name__}")
        _REGISTERED[ex.name] = ex
    return exercises


def load_spec(path) -> list:
    """Import an instructor's spec module from a file path and :func:`register` it.

    The module must define ``EXERCISES`` (a list of :class:`Exercise`). It is
    imported once per path under the name ``vatutor_spec_<stem>``.
    """
    import importlib.util
    import sys
    from pathlib import Path
    path = Path(path).resolve()
    modname = f"vatutor_spec_{path.stem}"
    module = sys.modules.get(modname)
    if module is None or Path(getattr(module, "__file__", "")).resolve() != path:
        spec = importlib.util.spec_from_file_location(modname, path)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import a spec module from {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(modname, None)
            raise
    if not hasattr(module, "EXERCISES"):
        raise ImportError(f"{path} defines no EXERCISES list")
    return register(module)


def registered() -> dict:
    """Exercises made known by :func:`register` / :func:`load_spec`: name -> Exercise."""
    return dict(_REGISTERED)


def get(name: str) -> Exercise:
    """The spec of exercise ``name`` ("03.lbs"): a registered spec, else
    the one in vatutor.exercises.lectureNN."""
    if isinstance(name, str) and name in _REGISTERED:
        return _REGISTERED[name]
    if not isinstance(name, str) or "." not in name:
        raise KeyError(f"exercise names look like '03.lbs'; got {name!r}")
    lecture = name.split(".", 1)[0]
    registered = [n for n in _REGISTERED if n.split(".", 1)[0] == lecture]
    try:
        module = importlib.import_module(f"vatutor.exercises.lecture{lecture}")
    except ModuleNotFoundError:
        if registered:
            raise KeyError(f"no exercise {name!r}; lecture {lecture} has: "
                           f"{', '.join(registered)}") from None
        raise KeyError(f"no exercises for lecture {lecture!r} (looked for "
                       f"vatutor.exercises.lecture{lecture})") from None
    for ex in module.EXERCISES:
        if ex.name == name:
            return ex
    known = ", ".join(ex.name for ex in module.EXERCISES)
    raise KeyError(f"no exercise {name!r}; lecture {lecture} has: {known}")


def all_exercises() -> list:
    """Every exercise of every lecture module, in lecture order."""
    import pkgutil
    import vatutor.exercises as pkg
    out = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("lecture"):
            out.extend(importlib.import_module(f"vatutor.exercises.{info.name}").EXERCISES)
    return out
