"""Give freed memory back to the system, after big computations and between notebook cells.

glibc's malloc keeps the pages of freed blocks: after a cell that held a few hundred MB of
temporaries (a correspondence search over 90k starts, a training run) the kernel's resident
memory stays where the peak was, and the next cell's temporaries start from there. On Linux,
``malloc_trim(0)`` returns the free pages to the system (measured after lecture 05's search
cost: 475 -> 377 MB); elsewhere these functions do nothing. Binder gives a kernel and its
JupyterLab 2 GB together, so a lecture's peak is its budget (``vatutor.runner``).

The opposite problem, in a training loop: ``reuse_freed_blocks`` keeps glibc from giving the
same blocks back and faulting them in again at every step.
"""
from __future__ import annotations

import ctypes
import gc
import sys

__all__ = ["release_memory", "trim_after_each_cell", "reuse_freed_blocks", "MMAP_THRESHOLD", "TRIM_THRESHOLD"]

_LIBC = None
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3      # glibc's mallopt parameters (malloc.h)
MMAP_THRESHOLD = 32 * 2**20    # bytes: glibc's own ceiling for its dynamic mmap threshold (64-bit)
TRIM_THRESHOLD = 64 * 2**20    # bytes: and for its trim threshold (twice the mmap threshold)
_REUSING = False


def _libc():
    """glibc, or None (not Linux, or another C library such as musl)."""
    global _LIBC
    if _LIBC is None and sys.platform.startswith("linux"):
        try:
            lib = ctypes.CDLL("libc.so.6")
            lib.malloc_trim, lib.mallopt    # AttributeError if not glibc
            _LIBC = lib
        except (OSError, AttributeError):
            _LIBC = False
    return _LIBC or None


def _malloc_trim() -> None:
    lib = _libc()
    if lib is not None:
        lib.malloc_trim(0)


def reuse_freed_blocks() -> bool:
    """Let glibc keep freed blocks of up to ``MMAP_THRESHOLD`` bytes on its heap for the next
    allocation (once per process; True if set, False where there is no glibc).

    glibc serves a block above its mmap threshold with a fresh mapping, and gives the free top
    of its heap back to the system above its trim threshold; both start at 128 kB and only grow
    (to at most 32 MB and 64 MB) as big blocks are freed. A training loop that allocates and
    frees the same 10-30 MB of activations at every step can stay under them, and then each
    step faults its pages in again (zeroed by the kernel). Measured on lecture 04's part
    model R (24 parts of width 40, 2560 points a step): 0.77 M minor page faults and 1.7 s of
    system time in 100 steps, 0.08 M and 0.3 s with the thresholds set here. Setting them
    fixes them where glibc's own heuristic would end up after freeing a 32 MB block; it moves
    where tensors live, not what is computed. Free pages still go back to the system after
    every notebook cell (``trim_after_each_cell``) and in ``release_memory``.
    """
    global _REUSING
    lib = _libc()
    if lib is None:
        return False
    if not _REUSING:
        _REUSING = (lib.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                    and lib.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1)
    return _REUSING


def release_memory(collect: bool = True) -> None:
    """Free unreachable Python objects (``gc.collect()``, if ``collect``) and give the freed heap
    pages back to the system (glibc's ``malloc_trim(0)``; a no-op elsewhere)."""
    if collect:
        gc.collect()
    _malloc_trim()


def _after_cell(*_) -> None:
    _malloc_trim()   # no gc.collect(): it would cost ~0.1 s per cell


def trim_after_each_cell(shell=None) -> bool:
    """In a live IPython kernel, trim the heap after every cell (``post_run_cell``; once per
    shell). Returns True when the hook is (already) registered, False outside IPython."""
    if shell is None:
        try:
            from IPython import get_ipython
        except ImportError:
            return False
        shell = get_ipython()
    if shell is None or not hasattr(shell, "events"):
        return False
    callbacks = shell.events.callbacks.get("post_run_cell", [])
    if _after_cell not in callbacks:
        shell.events.register("post_run_cell", _after_cell)
    return True
