"""Fixtures for the browser tests: one Chromium per test module (see browsing.py)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from browsing import CHROMIUM, chromium  # noqa: E402


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    pytest.importorskip("playwright")
    with chromium(tmp_path_factory.mktemp("chromium") / "profile") as b:
        yield b
