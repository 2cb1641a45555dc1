"""The policy server's wire format, shared by the server and the client: JSON and raw array bytes.

A message (request or reply) is one ZeroMQ multipart message: frame 0 is a UTF-8 JSON object, the
header; every further frame is the raw bytes of one array, in the order of ``header["arrays"]``,
which lists ``{"key", "dtype", "shape"}`` for each (C order, little-endian, ``dtype`` one of
:data:`DTYPES`). Nothing received is unpickled or evaluated: a header is read with ``json.loads``,
an array with ``numpy.frombuffer`` once its dtype is on the list and its byte length matches its
shape. This module imports numpy and the standard library only (ZeroMQ for CURVE keys, when asked),
so the client stays light.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from ..errors import UditError  # relative: the udit-client distribution ships this file as udit_client.serve

# 2: ``info["obs"]`` gives one step's shape of each key (1: the window's), and ``info`` says the
# action width, what the actions mean and the control rate; requests and replies are unchanged.
VERSION = 2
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
    except (UnicodeDecodeError, ValueError, RecursionError):  # RecursionError: nested deeper than Python parses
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


# ---- who may connect: the token and CURVE keys, read alike by the server and the client ------------

MIN_TOKEN_LENGTH = 16  # a token is a secret, not a password to remember: `openssl rand -hex 16` is 32
TOKEN_VARIABLE = "UDIT_TOKEN"
# `udit serve keygen DIR`'s files, named as zmq.auth.create_certificates names them.
SERVER_KEY, CLIENT_KEY = "server", "client"


def read_token(token: str | None = None, token_file: str | None = None,
               environ: dict[str, str] | None = None) -> str | None:
    """The token from ``token`` or the file ``token_file`` (at most one of the two; its text, without
    the trailing newline), else from the environment variable ``UDIT_TOKEN``, else None; one shorter
    than :data:`MIN_TOKEN_LENGTH` characters is refused (naming its source)."""
    if token is not None and token_file is not None:
        raise UditError("give the token once: --token or --token_file, not both")
    source = "--token"
    if token_file is not None:
        source = f"--token_file {token_file}"
        try:
            token = open(token_file, encoding="utf-8").read().rstrip("\r\n")  # noqa: SIM115 - read whole at once
        except FileNotFoundError:
            raise UditError(f"{source}: no such file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise UditError(f"{source}: cannot be read as text ({getattr(e, 'strerror', None) or e})") from None
    elif token is None:
        token, source = (os.environ if environ is None else environ).get(TOKEN_VARIABLE), TOKEN_VARIABLE
        if token is None:
            return None
    return check_token(token, source)


def check_token(token: str, source: str = "--token") -> str:
    """``token``, unless it is shorter than :data:`MIN_TOKEN_LENGTH` or padded with spaces."""
    if not isinstance(token, str) or len(token) < MIN_TOKEN_LENGTH or token != token.strip():
        length = len(token) if isinstance(token, str) else type(token).__name__
        raise UditError(f"{source}: a token must be at least {MIN_TOKEN_LENGTH} characters with no surrounding "
                        f"spaces, got {length} (make one with: openssl rand -hex 16)")
    return token


def curve_keys(folder: str, mine: str, theirs: str) -> tuple[bytes, bytes, bytes]:
    """(my public key, my secret key, the peer's public key) from ``udit serve keygen``'s ``folder``:
    ``mine.key_secret`` and ``theirs.key``; a missing or unreadable file is refused naming it."""
    import zmq
    import zmq.auth

    if not zmq.has("curve"):
        raise UditError(f"--curve_keys {folder}: this pyzmq's libzmq has no CURVE encryption "
                         "(zmq.has('curve') is False); install a pyzmq wheel, which has it")
    try:
        public, secret = zmq.auth.load_certificate(os.path.join(folder, f"{mine}.key_secret"))
        peer, _ = zmq.auth.load_certificate(os.path.join(folder, f"{theirs}.key"))
    except (OSError, ValueError) as e:
        raise UditError(f"--curve_keys {folder}: {' '.join(str(e).split())} (make the keys with: udit serve "
                         "keygen DIR)") from None
    if secret is None:
        raise UditError(f"--curve_keys {folder}: {mine}.key_secret holds no secret key")
    return public, secret, peer


def write_curve_keys(folder: str) -> list[str]:
    """A server and a client key pair in ``folder`` (made if absent; existing keys are never replaced),
    the secret halves readable by their owner only; the files written."""
    import zmq
    import zmq.auth

    if not zmq.has("curve"):
        raise UditError("udit serve keygen: this pyzmq's libzmq has no CURVE encryption (zmq.has('curve') is "
                         "False); install a pyzmq wheel, which has it")
    names = [f"{n}.{ext}" for n in (SERVER_KEY, CLIENT_KEY) for ext in ("key", "key_secret")]
    there = [n for n in names if os.path.exists(os.path.join(folder, n))]
    if there:
        raise UditError(f"udit serve keygen {folder}: {there[0]} exists already; keys are never replaced "
                         "(choose a new folder)")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise UditError(f"udit serve keygen {folder}: cannot make the folder ({e.strerror or e})") from None
    previous = os.umask(0o077)  # the secret keys are never readable by another user, even for a moment
    try:
        for name in (SERVER_KEY, CLIENT_KEY):
            zmq.auth.create_certificates(folder, name)
    finally:
        os.umask(previous)
    return [os.path.join(folder, n) for n in names]
