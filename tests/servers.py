"""Start ``vatutor start`` as a subprocess on a loopback port and stop it by pid, whatever happens."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get_json(url: str, timeout: float = 5.0):
    with urllib.request.urlopen(url, timeout=timeout) as r:    # noqa: S310 (loopback only)
        return json.loads(r.read().decode())


def stop(proc: subprocess.Popen, grace: float = 10.0) -> None:
    """SIGTERM the process group we started (server and its kernels), then SIGKILL."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


@contextlib.contextmanager
def vatutor_server(folder: Path, *, python: str = sys.executable, cwd: Path | None = None,
                   env: dict | None = None, token: str = "vatutor-test", timeout: float = 120.0,
                   log: Path | None = None, extra=()):
    """``vatutor start --no-browser --ip 127.0.0.1 --port P --token T --dir folder``; yields the base URL."""
    port = free_port()
    cmd = [python, "-m", "vatutor.cli", "start", "--no-browser", "--ip", "127.0.0.1",
           "--port", str(port), "--token", token, "--dir", str(folder), *extra]
    log = log or (Path(folder).parent / "server.log")
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            base = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + timeout
            while True:
                if proc.poll() is not None:
                    raise RuntimeError(f"vatutor start exited with {proc.returncode}:\n"
                                       + log.read_text(errors="replace")[-3000:])
                try:
                    get_json(f"{base}/api/status?token={token}", timeout=2)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise TimeoutError("vatutor start did not answer in time:\n"
                                           + log.read_text(errors="replace")[-3000:]) from None
                    time.sleep(0.5)
            yield base
        finally:
            stop(proc)
