"""The policy server's wire format, shared by the server and the client: JSON and raw array bytes.

A message (request or reply) is one ZeroMQ multipart message: frame 0 is a UTF-8 JSON object, the
header; every further frame is the raw bytes of one array, in the order of ``header["arrays"]``,
which lists ``{"key", "dtype", "shape"}`` for each (C order, little-endian, ``dtype`` one of
:data:`DTYPES`). Nothing received is unpickled or evaluated: a header is read with ``json.loads``,
an array with ``numpy.frombuffer`` once its dtype is on the list and its byte length matches its
shape. This module imports numpy and the standard library only, so the client stays light.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

VERSION = 1
# A fixed list, so a header can never name an object or structured dtype.
DTYPES = {"uint8": np.dtype("<u1"), "float32": np.dtype("<f4"), "float64": np.dtype("<f8"),
          "int64": np.dtype("<i8")}


class ProtocolError(Exception):
    """A message that does not follow the format; its text is the error reply's."""


def encode(header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> list[bytes]:
    """``header`` and ``arrays`` as the frames of one message (``header["arrays"]`` is filled in)."""
    arrays = arrays or {}
    specs, frames = [], []
    for key, value in arrays.items():
        value = np.asarray(value)
        name = next((n for n, d in DTYPES.items() if d == value.dtype.newbyteorder("<")), None)
        if name is None:
            raise ProtocolError(f"array {key!r} has dtype {value.dtype}; the format carries {', '.join(DTYPES)}")
        specs.append({"key": key, "dtype": name, "shape": list(value.shape)})
        frames.append(np.ascontiguousarray(value, dtype=DTYPES[name]).tobytes())
    return [json.dumps({**header, "arrays": specs}).encode(), *frames]


def decode_header(frame: bytes) -> dict[str, Any]:
    """Frame 0 as a JSON object, or :class:`ProtocolError` saying why not."""
    try:
        header = json.loads(bytes(frame).decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ProtocolError(f"frame 0 ({len(frame)} bytes) is not a UTF-8 JSON header") from None
    if not isinstance(header, dict):
        raise ProtocolError(f"the header must be a JSON object, got {type(header).__name__}")
    return header


def decode_arrays(header: dict[str, Any], frames: list[bytes]) -> dict[str, np.ndarray]:
    """The arrays ``header["arrays"]`` describes, read from ``frames`` (the frames after the header)."""
    specs = header.get("arrays", [])
    if not isinstance(specs, list):
        raise ProtocolError("header 'arrays' must be a list of {key, dtype, shape}")
    if len(specs) != len(frames):
        raise ProtocolError(f"header 'arrays' lists {len(specs)} arrays but the message has {len(frames)} array frames")
    arrays = {}
    for spec, frame in zip(specs, frames, strict=True):
        if not (isinstance(spec, dict) and isinstance(spec.get("key"), str)):
            raise ProtocolError(f"each entry of 'arrays' must be an object with a string 'key', got {spec!r:.80}")
        key, dtype, shape = spec["key"], spec.get("dtype"), spec.get("shape")
        if key in arrays:
            raise ProtocolError(f"array {key!r} is sent twice")
        if dtype not in DTYPES:
            raise ProtocolError(f"array {key!r}: dtype {dtype!r:.40} is not one of {', '.join(DTYPES)}")
        if not (isinstance(shape, list) and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                                for n in shape)):
            raise ProtocolError(f"array {key!r}: shape must be a list of integers >= 0, got {shape!r:.80}")
        expected = math.prod(shape) * DTYPES[dtype].itemsize
        if len(frame) != expected:
            raise ProtocolError(f"array {key!r}: {dtype} {shape} is {expected} bytes, its frame holds {len(frame)}")
        # A copy: frombuffer's view of the frame is read-only, and torch.from_numpy wants to own its memory.
        arrays[key] = np.frombuffer(frame, dtype=DTYPES[dtype]).reshape(shape).copy()
    return arrays
