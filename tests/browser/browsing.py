"""Headless Chromium (Debian's /usr/bin/chromium) driven by playwright over CDP, and picture checks.

We start the browser ourselves, with a fresh profile on a loopback
debugging port, so that the test owns its pid and stops it whatever
happens; playwright only connects to it.
"""
from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # tests/servers.py
from servers import stop  # noqa: E402

CHROMIUM = os.environ.get("VATUTOR_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars", "--mute-audio"]


@contextlib.contextmanager
def chromium(profile: Path, size=(1400, 1000), timeout: float = 60.0):
    """Start Chromium on a free loopback CDP port; yield a playwright Browser; stop it by pid."""
    from playwright.sync_api import sync_playwright
    profile.mkdir(parents=True, exist_ok=True)
    cmd = [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-address=127.0.0.1",
           "--remote-debugging-port=0", f"--window-size={size[0]},{size[1]}", "about:blank"]
    log = open(profile.parent / "chromium.log", "wb")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not (port_file.is_file() and port_file.read_text().strip()):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("Chromium did not start:\n" + (profile.parent / "chromium.log").read_text()[-2000:])
            time.sleep(0.2)
        port = int(port_file.read_text().split()[0])
        with sync_playwright() as pw:
            browser = pw.chromium.connect_over_cdp(f"http://127.0.0.1:{port}", timeout=timeout * 1000)
            try:
                yield browser
            finally:
                with contextlib.suppress(Exception):
                    browser.close()
    finally:
        stop(proc, grace=5)
        log.close()


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def not_blank(png: bytes) -> float:
    """The share of pixels that are not background (the most common colour)."""
    img = pixels(png)
    flat = img.reshape(-1, 3)
    colours, counts = np.unique(flat // 8, axis=0, return_counts=True)
    return 1.0 - counts.max() / len(flat)


def changed(a: bytes, b: bytes) -> float:
    """The share of pixels that differ noticeably between two same-sized screenshots."""
    x, y = pixels(a), pixels(b)
    if x.shape != y.shape:
        return 1.0
    return float((np.abs(x - y).max(-1) > 24).mean())
