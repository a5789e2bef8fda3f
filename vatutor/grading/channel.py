"""The wire format between the grader and a sandbox process.

A message is one frame: ``b"VTR1"``, an 8-byte big-endian length, then a
payload made of a JSON header line and the arrays it refers to, each in
numpy's ``.npy`` format. Arrays are read back with ``allow_pickle=False``,
so nothing the sandbox sends can run code or smuggle objects into the
grader: the grader only ever sees JSON values and plain numeric arrays.

Values (case inputs, function outputs) are encoded as JSON trees in which
``{"T": i}`` is a torch tensor and ``{"A": i}`` a numpy array (``i`` indexes
the arrays that follow), ``{"L": [...]}`` a list, ``{"U": [...]}`` a tuple and
``{"D": {...}}`` a dict; numbers, strings, booleans and None are themselves.
"""
from __future__ import annotations

import io
import json
import os
import select
import struct
import time

import numpy as np

MAGIC = b"VTR1"
HEADER = struct.Struct(">4sQ")
MAX_MESSAGE = 512 * 2**20        # a reply larger than this is refused
NUMERIC_KINDS = "biuf"           # bool, int, uint, float: the only dtypes accepted


class ChannelError(Exception):
    """The other side sent something that is not a well-formed message."""


class ChannelTimeout(ChannelError):
    """No complete message before the deadline."""


class ChannelClosed(ChannelError):
    """The other side closed the pipe (the process ended)."""


# ---------------------------------------------------------------- values

def encode(value, arrays: list):
    """JSON-able tree for ``value``; tensors and arrays are appended to ``arrays``."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        arrays.append(_contiguous(value))
        return {"A": len(arrays) - 1}
    if type(value).__module__.startswith("torch") and hasattr(value, "detach"):
        arrays.append(_contiguous(value.detach().cpu().numpy()))
        return {"T": len(arrays) - 1}
    if isinstance(value, list):
        return {"L": [encode(v, arrays) for v in value]}
    if isinstance(value, tuple):
        return {"U": [encode(v, arrays) for v in value]}
    if isinstance(value, dict):
        return {"D": {str(k): encode(v, arrays) for k, v in value.items()}}
    raise TypeError(f"cannot send a {type(value).__name__} to the sandbox")


def _contiguous(a: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of ``a`` with its shape kept.

    (``np.ascontiguousarray`` turns a 0-d array into shape (1,), which made
    every scalar output fail "wrong shape: expected (), got (1,)".)
    """
    return np.array(a, copy=True, order="C")


def decode(tree, arrays: list, torch=None):
    """Inverse of :func:`encode`; ``torch`` (the module) is needed for tensors."""
    if isinstance(tree, dict):
        if "A" in tree:
            return arrays[tree["A"]]
        if "T" in tree:
            if torch is None:
                return arrays[tree["T"]]
            return torch.from_numpy(np.array(arrays[tree["T"]], copy=True))
        if "L" in tree:
            return [decode(v, arrays, torch) for v in tree["L"]]
        if "U" in tree:
            return tuple(decode(v, arrays, torch) for v in tree["U"])
        if "D" in tree:
            return {k: decode(v, arrays, torch) for k, v in tree["D"].items()}
        raise ChannelError(f"unknown value tag {sorted(tree)}")
    return tree


# ---------------------------------------------------------------- frames

def pack(header: dict, arrays=()) -> bytes:
    buf = io.BytesIO()
    head = dict(header, n_arrays=len(arrays))
    buf.write(json.dumps(head).encode() + b"\n")
    for a in arrays:
        np.lib.format.write_array(buf, np.asarray(a), allow_pickle=False)
    payload = buf.getvalue()
    return HEADER.pack(MAGIC, len(payload)) + payload


def unpack(payload: bytes):
    buf = io.BytesIO(payload)
    line = buf.readline()
    try:
        header = json.loads(line)
    except ValueError as e:
        raise ChannelError(f"bad message header: {e}") from None
    if not isinstance(header, dict) or not isinstance(header.get("n_arrays"), int):
        raise ChannelError("bad message header")
    arrays = []
    for _ in range(header["n_arrays"]):
        try:
            a = np.lib.format.read_array(buf, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - anything malformed is a channel error
            raise ChannelError(f"bad array in message: {e}") from None
        if a.dtype.kind not in NUMERIC_KINDS or a.dtype.fields is not None:
            raise ChannelError(f"unsupported array dtype {a.dtype}")
        arrays.append(a)
    return header, arrays


def send(fd: int, header: dict, arrays=(), deadline: float | None = None) -> None:
    """Write one message to ``fd`` (blocking, or until ``deadline``)."""
    data = memoryview(pack(header, arrays))
    while data:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ChannelTimeout("timed out sending")
            _, w, _ = select.select([], [fd], [], left)
            if not w:
                continue
        try:
            n = os.write(fd, data)
        except BrokenPipeError:
            raise ChannelClosed("the other side closed the pipe") from None
        data = data[n:]


class Reader:
    """Reads whole messages from a pipe, with a deadline, never trusting sizes."""

    def __init__(self, fd: int, max_message: int = MAX_MESSAGE):
        self.fd = fd
        self.max = max_message
        self.buf = bytearray()

    def _fill(self, deadline: float | None) -> None:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ChannelTimeout("no reply in time")
            r, _, _ = select.select([self.fd], [], [], left)
            if not r:
                raise ChannelTimeout("no reply in time")
        chunk = os.read(self.fd, 1 << 20)
        if not chunk:
            raise ChannelClosed("the other side closed the pipe")
        self.buf += chunk

    def read(self, deadline: float | None = None):
        """(header, arrays) of the next message."""
        while len(self.buf) < HEADER.size:
            self._fill(deadline)
        magic, size = HEADER.unpack(bytes(self.buf[:HEADER.size]))
        if magic != MAGIC:
            raise ChannelError("garbage on the result channel")
        if size > self.max:
            raise ChannelError(f"message of {size} bytes is larger than the limit {self.max}")
        while len(self.buf) < HEADER.size + size:
            self._fill(deadline)
        payload = bytes(self.buf[HEADER.size:HEADER.size + size])
        del self.buf[:HEADER.size + size]
        return unpack(payload)
