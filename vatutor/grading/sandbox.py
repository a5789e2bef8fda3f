"""The sandbox: a separate process that runs one student's code.

Why a process per submission, and why this shape:

- The grader (parent) never imports or runs student code. It starts
  ``python -I`` in a fresh scratch folder (cwd, HOME and TMPDIR), in its own
  session, with limits on address space (memory), CPU time and file size.
  Before any student code runs, the child restricts itself: Linux Landlock
  (when the kernel has it) forbids writing, deleting or creating files
  outside the scratch folder, network connections and signals to other
  processes; a Python audit hook refuses the same and also fork/exec/ctypes.
- The two talk over a pair of pipes (not stdout): stdout and stderr of the
  child go to a log file nobody parses, so printing "PASSED" changes nothing.
  Every message is a frame of JSON plus ``.npy`` arrays (see
  :mod:`vatutor.grading.channel`), read with ``allow_pickle=False``: the
  child can only ever send numbers, never objects, and replies must carry
  the random token of this session.
- The parent sends the case inputs (generated in the parent); the child
  calls the student function and sends back the outputs and gradients as
  arrays. The reference runs and the comparison happens in the parent, so
  monkeypatching numpy or torch, faking output, or exiting inside the child
  can only make the student's own answer wrong or missing.
- The parent enforces wall time by waiting on the pipe with a deadline and
  then killing the process group and any process carrying the session token
  in its environment (which catches forked grandchildren).
- Every vatutor reference function is replaced in the child by a wrapper
  that records its calls, so a submission that just calls the library's
  reference for the exercise is detected.

Run as ``python -I -c ... READ_FD WRITE_FD`` by :class:`Sandbox`; the child
side is :func:`main`.
"""
from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import channel
from .forkserver import ForkServerError

_ROOT = str(Path(__file__).resolve().parents[2])   # the folder holding the vatutor package
_BOOT = ("import sys; sys.path.insert(0, {root!r}); "
         "from vatutor.grading.sandbox import main; main(sys.argv[1:])")
TOKEN_ENV = "VATUTOR_SANDBOX"


class SandboxError(Exception):
    """The sandbox did not answer: ``kind`` is timeout, died or corrupt."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind
        self.message = message


# ====================================================================== parent

class Sandbox:
    """Parent-side handle of one sandbox process (use as a context manager).

    memory_mb: address space the student code may add on top of the
        sandbox's own baseline (python + numpy + torch).
    cpu_seconds: CPU time limit of the whole process (a backstop; wall time
        is enforced per request by :meth:`request`).
    specs: paths of instructor spec modules to load in the child too (so
        their references can be trapped).
    exercises: names of the exercises whose references are trapped.
    """

    def __init__(self, *, memory_mb: int = 2048, cpu_seconds: int = 600, specs=(),
                 exercises=(), start_timeout: float = 60.0, forkserver=None):
        self.memory_mb = memory_mb
        self.cpu_seconds = cpu_seconds
        self.specs = [str(Path(p).resolve()) for p in specs]
        self.exercises = list(exercises)
        self.start_timeout = start_timeout
        self.forkserver = forkserver       # a started ForkServer, or None to exec python
        self.token = secrets.token_hex(16)
        self.proc = None
        self.scratch = None
        self.landlock = False
        self._wfd = self._reader = None

    # -- lifecycle
    def start(self) -> "Sandbox":
        self.scratch = tempfile.mkdtemp(prefix="vatutor-sandbox-")
        c_r, p_w = os.pipe()
        p_r, c_w = os.pipe()
        env = {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": self.scratch,
            "TMPDIR": self.scratch, "MPLCONFIGDIR": self.scratch, "MPLBACKEND": "Agg",
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
            "LANG": "C.UTF-8", TOKEN_ENV: self.token,
        }
        log = open(os.path.join(self.scratch, "output.log"), "wb")
        try:
            self.proc = None
            if self.forkserver is not None and self.forkserver.alive:
                try:
                    self.proc = self.forkserver.spawn(c_r, c_w, log.fileno(), scratch=self.scratch, env=env)
                except ForkServerError:
                    self.proc = None          # exec a fresh python instead
            if self.proc is None:
                self.proc = subprocess.Popen(
                    [sys.executable, "-I", "-c", _BOOT.format(root=_ROOT), str(c_r), str(c_w)],
                    cwd=self.scratch, env=env, stdin=subprocess.DEVNULL, stdout=log,
                    stderr=subprocess.STDOUT, pass_fds=(c_r, c_w), start_new_session=True)
        finally:
            log.close()
            os.close(c_r)
            os.close(c_w)
        self._wfd, self._reader = p_w, channel.Reader(p_r)
        hello = {"op": "hello", "token": self.token, "scratch": self.scratch,
                 "memory_mb": self.memory_mb, "cpu_seconds": self.cpu_seconds,
                 "specs": self.specs, "exercises": self.exercises}
        try:
            reply, _ = self.request(hello, timeout=self.start_timeout)
        except SandboxError:
            if self.forkserver is None or isinstance(self.proc, subprocess.Popen):
                raise
            reply = {"op": "forked child failed"}
        if reply.get("op") != "ready":
            forked = self.forkserver is not None and not isinstance(self.proc, subprocess.Popen)
            self.close()
            if forked:      # e.g. the server's modules are older than the files now: exec instead
                self.forkserver = None
                self.token = secrets.token_hex(16)
                return self.start()
            raise SandboxError("corrupt", f"the sandbox did not start: {reply}")
        self.landlock = bool(reply.get("landlock"))
        return self

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def request(self, header: dict, arrays=(), timeout: float = 60.0):
        """Send one message and wait up to ``timeout`` s for the reply.

        Raises :class:`SandboxError` (and kills the sandbox) on a timeout, a
        dead child or a malformed reply.
        """
        deadline = time.monotonic() + timeout
        try:
            channel.send(self._wfd, header, arrays, deadline)
            reply, out = self._reader.read(deadline)
        except channel.ChannelTimeout:
            self.kill()
            raise SandboxError("timeout", f"no answer within {timeout:.3g} s") from None
        except channel.ChannelClosed:
            raise SandboxError("died", self._death()) from None
        except channel.ChannelError as e:
            self.kill()
            raise SandboxError("corrupt", f"the grading channel was corrupted ({e}); did "
                               f"your code fork or write to file descriptors?") from None
        if reply.get("token") != self.token:
            self.kill()
            raise SandboxError("corrupt", "a reply without the session token arrived on "
                               "the grading channel")
        return reply, out

    def _death(self) -> str:
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            code = None
        self.kill()
        if code is None:
            return "the grading process closed its channel and stopped answering"
        if code < 0:
            sig = -code
            why = {signal.SIGKILL: "it was killed (out of memory?)",
                   signal.SIGXCPU: "it used more CPU time than allowed",
                   signal.SIGSEGV: "it crashed (segmentation fault)",
                   signal.SIGXFSZ: "it wrote a file larger than allowed"}.get(
                       sig, f"it was stopped by signal {signal.Signals(sig).name}")
            return f"the grading process ended: {why}"
        return (f"the grading process exited with code {code} (does your code call "
                f"sys.exit(), exit() or os._exit()?)")

    def kill(self) -> None:
        """Kill the child, its process group and anything carrying our token."""
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        for pid in _pids_with_token(self.token) + pids_in_session(self.proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass

    def close(self) -> None:
        """Stop the child (politely, then by force) and delete the scratch folder."""
        if self.proc is not None and self.proc.poll() is None:
            try:
                channel.send(self._wfd, {"op": "bye"}, deadline=time.monotonic() + 0.5)
                self.proc.wait(timeout=0.5)
            except (channel.ChannelError, subprocess.TimeoutExpired, OSError):
                pass
        self.kill()
        for fd in (self._wfd, getattr(self._reader, "fd", None)):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._wfd = self._reader = None
        if self.scratch:
            shutil.rmtree(self.scratch, ignore_errors=True)
            self.scratch = None

    def output(self) -> str:
        """What the child printed so far (for debugging; never parsed)."""
        try:
            return Path(self.scratch, "output.log").read_text(errors="replace")
        except (OSError, TypeError):
            return ""


def _other_pids(matches) -> list:
    """Pids under /proc (ours excluded) for which ``matches(proc_dir)`` is true; unreadable ones skipped."""
    pids = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            if matches(d):
                pids.append(int(d.name))
        except (OSError, ValueError, IndexError):
            pass
    return [p for p in pids if p != os.getpid()]


def pids_in_session(sid: int) -> list:
    """Live processes of session ``sid`` (every sandbox starts its own session).

    The backstop for forked sandboxes, whose environment (as /proc shows it)
    does not carry the token; a process that left the session by ``setsid``
    is still in the sandbox's process group or carries the token.
    """
    def in_session(d) -> bool:
        stat = (d / "stat").read_text()
        fields = stat[stat.rindex(")") + 2:].split()      # state ppid pgrp session ...
        return int(fields[3]) == sid and fields[0] != "Z"  # not a zombie
    return _other_pids(in_session)


def _pids_with_token(token: str) -> list:
    needle = f"{TOKEN_ENV}={token}".encode()
    return _other_pids(lambda d: needle in (d / "environ").read_bytes().split(b"\0"))


# ====================================================================== child

def main(argv) -> None:
    """Child entry point (exec'ed): import, then serve exec / run requests until told to stop."""
    import_runtime()
    serve(int(argv[0]), int(argv[1]))


def import_runtime() -> None:
    """What every sandbox imports before it reads a message (the fork server does it once)."""
    sys.dont_write_bytecode = True
    import numpy  # noqa: F401
    import torch
    torch.set_num_threads(1)
    from vatutor.exercises import _core  # noqa: F401


def serve(rfd: int, wfd: int) -> None:
    """Restrict this process, then answer the grader on (rfd, wfd) until "bye"."""
    os.set_inheritable(rfd, False)
    os.set_inheritable(wfd, False)
    reader = channel.Reader(rfd)
    hello, _ = reader.read()
    token = hello["token"]
    scratch = hello["scratch"]

    def reply(header, arrays=()):
        channel.send(wfd, dict(header, token=token), arrays)

    sys.dont_write_bytecode = True
    import builtins
    import linecache

    import numpy as np
    import torch
    torch.set_num_threads(1)
    from vatutor.exercises import _core as core

    for path in hello["specs"]:
        try:
            core.load_spec(path)
        except Exception:  # noqa: BLE001 - the parent loaded it already; traps are best effort
            pass
    fired = set()
    traps = {}
    for name in hello["exercises"]:
        try:
            ex = core.get(name)
        except Exception:  # noqa: BLE001
            continue
        traps[name] = _install_trap(ex, fired)
    core.set_check_hook(lambda *a, **k: None)   # check() calls inside cells do nothing

    _set_limits(hello["memory_mb"], hello["cpu_seconds"])
    landlock = _landlock(scratch)
    _audit_hook(scratch)
    reply({"op": "ready", "landlock": landlock})

    ns = {"__name__": "__main__", "__builtins__": builtins}
    while True:
        try:
            msg, arrays = reader.read()
        except channel.ChannelError:
            os._exit(0)
        op = msg.get("op")
        if op == "bye":
            os._exit(0)
        elif op == "imports":
            errors = []
            for stmt in msg["statements"]:
                try:
                    exec(compile(stmt, "<imports>", "exec"), ns)
                except BaseException as e:  # noqa: BLE001 - SystemExit too
                    errors.append(f"`{stmt}` failed: {type(e).__name__}: {e}")
            reply({"op": "done", "errors": errors})
        elif op == "exec":
            filename = msg["filename"]
            src = msg["source"]
            linecache.cache[filename] = (len(src), None, src.splitlines(True), filename)
            try:
                with core.cpu_limit(msg.get("cpu_limit")):
                    exec(compile(src, filename, "exec"), ns)
                reply({"op": "done", "ok": True})
            except core.CaseTimeout:
                reply({"op": "done", "ok": False, "timeout": True,
                       "message": f"did not finish within {msg['cpu_limit']:g} CPU seconds"})
            except BaseException as e:  # noqa: BLE001
                reply({"op": "done", "ok": False, "message": core.describe_exception(e)})
        elif op == "run":
            fn = ns.get(msg["function"])
            if not callable(fn):
                reply({"op": "result", "error": "exception", "seconds": 0.0,
                       "message": f"the exercise cell does not define a function named "
                                  f"`{msg['function']}`"})
                continue
            case = core.Case(name=msg["case"]["name"],
                             args=channel.decode(msg["case"]["args"], arrays, torch),
                             kwargs=channel.decode(msg["case"]["kwargs"], arrays, torch),
                             grad_args=tuple(msg["case"]["grad_args"]))
            fired.clear()
            result = core.run_case(fn, case, cpu_seconds=msg.get("cpu_limit"))
            called = msg["exercise"] in fired
            out_arrays = []
            header = {"op": "result", "error": result.error, "message": result.message,
                      "seconds": result.seconds, "cpu_seconds": result.cpu_seconds,
                      "reference_called": called}
            try:
                bad = [a.dtype for a in (result.outputs or []) + [g for g in (result.grads or [])
                                                                   if g is not None]
                       if a.dtype.kind not in channel.NUMERIC_KINDS]
                if bad:
                    raise TypeError(f"the function returned non-numeric values ({bad[0]})")
                header["outputs"] = channel.encode(result.outputs, out_arrays)
                header["grads"] = channel.encode(result.grads, out_arrays)
            except Exception as e:  # noqa: BLE001
                out_arrays = []
                header.update(error="exception", message=f"wrong return type: {e}",
                              outputs=None, grads=None)
            reply(header, out_arrays)
        else:
            reply({"op": "error", "message": f"unknown op {op!r}"})


def _install_trap(ex, fired: set) -> str:
    """Replace ``ex.reference`` everywhere in vatutor modules by a recording wrapper."""
    real = ex.reference
    label = ex.name

    def trap(*args, **kwargs):
        fired.add(label)
        return real(*args, **kwargs)

    for attr in ("__name__", "__qualname__", "__doc__", "__module__"):
        try:
            setattr(trap, attr, getattr(real, attr))
        except (AttributeError, TypeError):
            pass
    for modname, mod in list(sys.modules.items()):
        if mod is None or not (modname.startswith("vatutor") or modname.startswith("vatutor_spec_")):
            continue
        for attr, val in list(vars(mod).items()):
            if val is real:
                setattr(mod, attr, trap)
    ex.reference = trap
    return f"{getattr(real, '__module__', '?')}.{getattr(real, '__qualname__', '?')}"


def _set_limits(memory_mb: int, cpu_seconds: int) -> None:
    import resource
    base = 0
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmSize:"):
                base = int(line.split()[1]) * 1024
    except OSError:
        pass
    limits = [(resource.RLIMIT_AS, base + int(memory_mb) * 2**20),
              (resource.RLIMIT_CPU, int(cpu_seconds)),
              (resource.RLIMIT_FSIZE, 256 * 2**20),
              (resource.RLIMIT_CORE, 0)]
    if os.geteuid() != 0:   # counts the user's processes; root ignores it anyway
        limits.append((resource.RLIMIT_NPROC, 64 + _user_processes()))
    for which, value in limits:
        try:
            soft, hard = resource.getrlimit(which)
            if hard != resource.RLIM_INFINITY:
                value = min(value, hard)
            resource.setrlimit(which, (value, hard))
        except (ValueError, OSError):
            pass


def _user_processes() -> int:
    uid = os.getuid()
    n = 0
    for d in Path("/proc").glob("[0-9]*"):
        try:
            n += d.stat().st_uid == uid
        except OSError:
            pass
    return n


def _landlock(scratch: str) -> bool:
    """Forbid writes outside ``scratch``, TCP and signals to other processes.

    Uses the Landlock syscalls through ctypes; returns False (and changes
    nothing) on kernels without Landlock.
    """
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        SYS_create, SYS_add, SYS_restrict = 444, 445, 446   # same on x86_64 and aarch64
        abi = libc.syscall(SYS_create, None, ctypes.c_size_t(0), ctypes.c_uint32(1))
        if abi < 1:
            return False
        fs = sum(1 << i for i in (1, 4, 5, 6, 7, 8, 9, 10, 11, 12))   # write, remove, make_*
        if abi >= 2:
            fs |= 1 << 13          # refer (rename / link across folders)
        if abi >= 3:
            fs |= 1 << 14          # truncate
        net = 3 if abi >= 4 else 0          # bind / connect TCP
        scoped = 3 if abi >= 6 else 0       # abstract unix sockets, signals

        class RulesetAttr(ctypes.Structure):
            _fields_ = [("fs", ctypes.c_uint64), ("net", ctypes.c_uint64),
                        ("scoped", ctypes.c_uint64)]

        class PathBeneath(ctypes.Structure):
            _pack_ = 1
            _fields_ = [("allowed", ctypes.c_uint64), ("fd", ctypes.c_int32)]

        attr = RulesetAttr(fs, net, scoped)
        size = 24 if abi >= 6 else 16 if abi >= 4 else 8
        rs = libc.syscall(SYS_create, ctypes.byref(attr), ctypes.c_size_t(size), ctypes.c_uint32(0))
        if rs < 0:
            return False
        try:
            for path, allowed in ((scratch, fs), ("/dev/null", (1 << 1) | (fs & (1 << 14)))):
                fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
                try:
                    rule = PathBeneath(allowed, fd)
                    if libc.syscall(SYS_add, rs, 1, ctypes.byref(rule), ctypes.c_uint32(0)) != 0:
                        return False
                finally:
                    os.close(fd)
            if libc.prctl(38, 1, 0, 0, 0) != 0:        # PR_SET_NO_NEW_PRIVS
                return False
            return libc.syscall(SYS_restrict, rs, ctypes.c_uint32(0)) == 0
        finally:
            os.close(rs)
    except Exception:  # noqa: BLE001 - no Landlock: the audit hook still applies
        return False


def _audit_hook(scratch: str) -> None:
    """Refuse, at the Python level, writes outside ``scratch``, processes and ctypes."""
    realpath, fspath, getpid = os.path.realpath, os.fspath, os.getpid
    root = realpath(scratch)
    prefix = root + os.sep
    write = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
    path_args = {"os.remove": (0,), "os.rmdir": (0,), "os.mkdir": (0,), "os.rename": (0, 1),
                 "os.chmod": (0,), "os.chown": (0,), "os.link": (0, 1), "os.symlink": (1,),
                 "os.truncate": (0,), "os.utime": (0,), "shutil.rmtree": (0,),
                 "os.mkfifo": (0,), "os.mknod": (0,)}
    blocked = {"os.system", "os.exec", "os.posix_spawn", "os.spawn", "os.fork", "os.forkpty",
               "subprocess.Popen", "pty.spawn", "ctypes.dlopen", "ctypes.dlsym",
               "os.killpg", "socket.connect", "socket.bind", "os.startfile"}

    def inside(p) -> bool:
        if isinstance(p, int):
            return True          # an already open descriptor
        try:
            p = fspath(p)
            if isinstance(p, bytes):
                p = p.decode(errors="replace")
            p = realpath(p)
        except Exception:  # noqa: BLE001
            return False
        return p == root or p.startswith(prefix) or p == "/dev/null"

    def hook(event, args):
        if event == "open":
            if args[2] & write and not inside(args[0]):
                raise PermissionError(f"the grading sandbox does not allow writing {args[0]!r}")
        elif event in path_args:
            for i in path_args[event]:
                if i < len(args) and not inside(args[i]):
                    raise PermissionError(f"the grading sandbox does not allow {event} "
                                          f"on {args[i]!r}")
        elif event in blocked:
            raise PermissionError(f"the grading sandbox does not allow {event}")
        elif event == "os.kill" and args[0] != getpid():
            raise PermissionError("the grading sandbox does not allow signalling other processes")

    sys.addaudithook(hook)
