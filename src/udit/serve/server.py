"""``udit serve``: a trained policy behind a ZeroMQ ROUTER socket, for a robot-side client.

One ROUTER socket serves every client (ZeroMQ routes each reply to the peer that sent the request)
and the server answers requests one at a time, in arrival order. Messages follow
:mod:`udit.serve.protocol` (a JSON header, then raw array frames). A request's header holds:

``op``       ``info`` | ``reset`` | ``act``
``id``       the client's request id, echoed in the reply so it can match replies to requests
``session``  the client's session id (a string of at most 128 characters; ``reset`` and ``act``); a
             session belongs to the connection that reset it (its ZeroMQ routing identity)
``token``    the server's token, when it has one (compared with ``hmac.compare_digest``)
``seed``     ``reset``: an integer that fixes the session's sampling noise, or null (unseeded)
``chunk``    ``act``: how many chunks this session has received since its reset (0, 1, ...)
``span``     ``act``: ``executed`` (default: ``policy.predict_action``, the ``n_action_steps`` env
             actions to run) or ``future`` (every predicted env action from the present on,
             ``horizon - n_obs_steps + 1`` of them, for temporal ensembling on the client)
``arrays``   ``act``: one array per observation key of the policy, ``[n_obs_steps, *shape]``,
             float32 for low-dimensional keys and uint8 for camera images (``info`` lists them)

A reply's header holds ``id``, ``op``, ``ok`` and, on success, ``server_ms`` (the server's compute
time) and: for ``info`` an ``info`` object (below); for ``act``, ``chunk``, ``out_of_range`` (how
many of the chunk's values were outside the training data's action range: clipped to it, or under
``report`` sent as they were) and one array ``action``, float32 ``[n, action_dim]``. A refused
request gets ``ok: false`` and ``error``, one line naming the problem (``id`` null when the header
could not be read), and the server goes on serving.

``info`` (the contract a robot loop follows; format ``version`` 2):

``policy``          the policy class
``obs``             {key: {shape, dtype}}: ONE step's shape of each observation key (``act`` sends
                    ``[n_obs_steps, *shape]``); version 1 gave the window's, ``[n_obs_steps, *shape]``
``n_obs_steps``     the window length; ``n_action_steps``, ``horizon``: the chunk
``action_dim``      the width of each action sent (the data's; ``absolute_6d``: 7)
``action``          what the actions mean (:func:`udit.actions.semantics`): ``known``, ``space``,
                    ``kind`` (delta or absolute), ``controller``, ``position``, ``rotation``,
                    ``gripper``; for data without env_args ``known: false`` and a ``note``
``control_hz``      the rate the policy was trained at (env_args' ``control_freq``, or the
                    ``--data.control_hz`` it was trained with), null when unknown
``env_args``, ``out_of_range`` (``clip`` or ``report``), and from ``udit serve`` the ``source`` it
loaded, its ``sha256`` and the ``sampling`` it samples with.

Seeding: ``reset`` with a seed makes the session its own ``torch.Generator`` seeded so, as
``Policy.reset(seed=...)`` does in-process, and each ``act`` draws the next chunk's noise from it,
so a client that sends the same windows gets exactly the in-process chunks. ``act`` must carry the
session's next chunk number: a lost or repeated request would otherwise shift the noise of every
later chunk without a sign. Sessions are keyed by the connection's routing identity (ZeroMQ assigns
it; a second peer cannot take a connected one's) and the session id, so a client can neither drive
nor evict another's session: each connection keeps its newest ``max_sessions_per_client``, and when
the server holds ``max_sessions`` a new one replaces the oldest of the connection that holds the most.
"""

from __future__ import annotations

import collections
import hmac
import ipaddress
import math
import time
from typing import Any

import numpy as np
import torch
import zmq

from udit import actions as actions_lib
from udit.errors import UditError
from udit.policy import Policy
from udit.serve.protocol import (
    CLIENT_KEY,
    SERVER_KEY,
    VERSION,
    ProtocolError,
    check_token,
    curve_keys,
    decode_arrays,
    decode_header,
    encode,
)
from udit.shapes import is_image

OPS = ("info", "reset", "act")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # an interface name or a hostname: it may face a network


def check_bind(host: str, token: str | None, curve: str | None = None) -> None:
    """Refuse to serve beyond this machine without a token or CURVE keys: anyone who reaches the port
    could drive the robot."""
    if not is_loopback(host) and not token and not curve:
        raise UditError(f"--host {host} is reachable from other machines: give --token SECRET (clients send it), "
                        "or serve on 127.0.0.1")


class PolicyServer:
    """``policy`` served on ``tcp://host:port`` (port 0: a free port; :attr:`url` says which).

    ``max_message_mb`` bounds a request: a larger one is refused with an error reply, and one over
    four times the limit is dropped by ZeroMQ itself (``MAXMSGSIZE``) before it is read, which
    disconnects that client. ``out_of_range``: what the policy does with an action value outside
    the training data's range (``clip`` or ``report``, :meth:`udit.Policy.in_range`). ``curve``: a
    folder from ``udit serve keygen``; the traffic is then encrypted (ZeroMQ CURVE) and only clients
    holding a secret key whose public half (``*.key``) is in the folder may connect.
    """

    def __init__(self, policy: Policy, host: str = "127.0.0.1", port: int = 5555, token: str | None = None,
                 max_message_mb: float = 16.0, max_sessions: int = 1024, max_sessions_per_client: int = 16,
                 out_of_range: str = "clip", curve: str | None = None) -> None:
        check_bind(host, token, curve)
        if token is not None:
            check_token(token)
        if not max_message_mb > 0:
            raise UditError(f"--max_message_mb {max_message_mb}: must be a number > 0")
        if max_sessions < 1:
            raise UditError(f"--max_sessions {max_sessions}: must be at least 1")
        if not 1 <= max_sessions_per_client <= max_sessions:
            raise UditError(f"--max_sessions_per_client {max_sessions_per_client}: must be in 1..--max_sessions "
                            f"({max_sessions})")
        if policy.hparams.get("temporal_ensemble") is not None:
            raise UditError("this ACT policy ensembles its chunks in-process (temporal_ensemble): serve one without it "
                            "and ensemble on the client, PolicyClient(url, temporal_ensemble=m)")
        keys = curve_keys(curve, SERVER_KEY, CLIENT_KEY) if curve else None  # before anything is bound
        self.policy, self.token = policy.eval().set_out_of_range(out_of_range), token
        self.max_bytes = int(max_message_mb * 2**20)
        self.max_sessions, self.max_sessions_per_client = max_sessions, max_sessions_per_client
        # (routing identity, session id) -> its state, least recently used first.
        self.sessions: collections.OrderedDict[tuple[bytes, str], dict[str, Any]] = collections.OrderedDict()
        self.n_requests = 0
        hp, geometry = policy.hparams, policy.geometry
        self.expected = {k: ([geometry.n_obs_steps, *s], "uint8" if is_image(s) else "float32")
                         for k, s in (hp.obs_shapes or {}).items() if k in policy.obs_encoder.keys}
        space, env_args = hp.action_space, hp.get("env_args")
        self.info = {"version": VERSION, "policy": type(policy).__name__,
                     "obs": {k: {"shape": s[1:], "dtype": d} for k, (s, d) in self.expected.items()},
                     "n_obs_steps": geometry.n_obs_steps, "n_action_steps": geometry.n_action_steps,
                     "horizon": geometry.horizon, "action_dim": actions_lib.env_action_dim(space, hp.action_dim),
                     "action": actions_lib.semantics(space, hp.action_dim, env_args),
                     "control_hz": hp.get("control_hz"), "env_args": env_args, "out_of_range": out_of_range}
        # A context of its own: CURVE's authenticator answers every socket of its context.
        self.context, self.authenticator = zmq.Context(), None
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.MAXMSGSIZE, 4 * self.max_bytes)
        if keys is not None:
            from zmq.auth.thread import ThreadAuthenticator

            self.authenticator = ThreadAuthenticator(self.context)
            self.authenticator.start()
            self.authenticator.configure_curve(domain="*", location=curve)  # the public keys that may connect
            self.socket.curve_publickey, self.socket.curve_secretkey = keys[:2]
            self.socket.curve_server = True
        try:
            self.socket.bind(f"tcp://{host}:{port or '*'}")
        except zmq.ZMQError as e:
            self.close()
            raise UditError(f"--host {host} --port {port}: cannot listen there ({e})") from None
        self.url = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)

    def serve(self, stop: Any = None, poll_ms: int = 100) -> None:
        """Answer requests until ``stop`` (a ``threading.Event``) is set; it is checked every ``poll_ms``."""
        while stop is None or not stop.is_set():
            if not self.socket.poll(poll_ms):
                continue
            frames = self.socket.recv_multipart()
            route, message = frames[:1], frames[1:]
            if message[:1] == [b""]:  # a REQ client's envelope delimiter: keep it for the reply
                route, message = frames[:2], frames[2:]
            self.socket.send_multipart([*route, *self.handle(message, route[0])])

    def close(self) -> None:
        self.socket.close()
        if self.authenticator is not None:
            self.authenticator.stop()
        self.context.term()

    def handle(self, frames: list[bytes], peer: bytes = b"") -> list[bytes]:
        """One request's frames from the connection ``peer`` (its routing identity) -> the reply's
        frames; a bad request is an error reply, never an exception."""
        self.n_requests += 1
        header: dict[str, Any] = {}
        try:
            size = sum(len(f) for f in frames)
            if size > self.max_bytes:
                raise ProtocolError(f"the message is {size / 2**20:.1f} MB, over the server's --max_message_mb "
                                    f"{self.max_bytes / 2**20:g}")
            if not frames:
                raise ProtocolError("the message is empty: expected a JSON header frame")
            header = decode_header(frames[0])
            if self.token is not None and not hmac.compare_digest(str(header.get("token", "")).encode(),
                                                                  self.token.encode()):
                raise ProtocolError("missing or wrong token: this server needs the token it was started with")
            op = header.get("op")
            if op not in OPS:
                raise ProtocolError(f"unknown op {op!r:.40}: expected one of {', '.join(OPS)}")
            start = time.perf_counter()
            reply, arrays = getattr(self, f"_{op}")(header, frames[1:], peer)
            reply["server_ms"] = (time.perf_counter() - start) * 1e3
            return encode({"id": _id(header), "op": op, "ok": True, **reply}, arrays)
        except ProtocolError as e:
            return encode({"id": _id(header), "op": header.get("op"), "ok": False, "error": str(e)})
        except Exception as e:  # noqa: BLE001 - the policy failing on one request must not stop the server
            message = " ".join(str(e).split())
            return encode({"id": _id(header), "op": header.get("op"), "ok": False,
                           "error": f"the policy failed: {type(e).__name__}: {message}"})

    def _info(self, header: dict[str, Any], frames: list[bytes], peer: bytes) -> tuple[dict[str, Any], dict]:
        return {"info": self.info}, {}

    def _session(self, header: dict[str, Any]) -> str:
        session = header.get("session")
        if not (isinstance(session, str) and 0 < len(session) <= 128):
            raise ProtocolError(f"header 'session' must be a string of 1 to 128 characters, got {session!r:.40}")
        return session

    def _reset(self, header: dict[str, Any], frames: list[bytes], peer: bytes) -> tuple[dict[str, Any], dict]:
        session, seed = self._session(header), header.get("seed")
        if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**64):
            raise ProtocolError(f"header 'seed' must be null or an integer in 0..2**64-1, got {seed!r:.40}")
        # A list of one generator, as Policy.reset_envs makes: the noise is drawn the same way, row by row.
        generators = None if seed is None else [torch.Generator(device=self.policy.device).manual_seed(seed)]
        if self.sessions.pop((peer, session), None) is None:
            self._make_room(peer)
        self.sessions[peer, session] = {"generators": generators, "chunk": 0}
        return {"session": session, "seed": seed}, {}

    def _make_room(self, peer: bytes) -> None:
        """Drop a session for ``peer``'s new one: its own oldest at its limit; at the server's, the
        oldest of the connection holding the most (``peer`` first among equals), so no client can
        evict another's by resetting often."""
        mine = [key for key in self.sessions if key[0] == peer]
        if len(mine) >= self.max_sessions_per_client:
            del self.sessions[mine[0]]
        elif len(self.sessions) >= self.max_sessions:
            counts = collections.Counter(p for p, _ in self.sessions)
            most = max(counts.values())
            del self.sessions[mine[0] if len(mine) == most else next(k for k in self.sessions if counts[k[0]] == most)]

    def _act(self, header: dict[str, Any], frames: list[bytes], peer: bytes) -> tuple[dict[str, Any], dict]:
        session = self._session(header)
        state = self.sessions.get((peer, session))
        if state is None:
            if any(s == session for _, s in self.sessions):
                raise ProtocolError(f"session {session!r} belongs to another connection: a client acts only on "
                                    "the sessions it reset itself")
            raise ProtocolError(f"session {session!r} is unknown: send reset first (the server keeps the newest "
                                f"{self.max_sessions_per_client} sessions of each connection)")
        chunk, span = header.get("chunk"), header.get("span", "executed")
        if chunk != state["chunk"]:
            raise ProtocolError(f"header 'chunk' is {chunk!r:.40}, session {session!r} expects {state['chunk']}: a "
                                "request was lost or repeated, which would shift the noise of later chunks; reset")
        if span not in ("executed", "future"):
            raise ProtocolError(f"header 'span' {span!r:.40}: expected executed or future")
        window = self._window(decode_arrays(header, frames))
        policy = self.policy
        try:
            if span == "executed":
                action = policy.predict_action(window, state["generators"])
            else:
                action = policy.env_actions(policy.env_chunk(window, state["generators"])[:, policy.geometry.now:])
        except Exception:
            # Its generator may have moved part of a chunk: later chunks would not be in-process ones.
            del self.sessions[peer, session]
            raise
        state["chunk"] += 1
        self.sessions.move_to_end((peer, session))
        return {"chunk": chunk, "out_of_range": policy.last_out_of_range}, {"action": action[0].float().cpu().numpy()}

    def _window(self, arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        missing = [k for k in self.expected if k not in arrays]
        if missing:
            raise ProtocolError(f"observation is missing key(s) {missing}; the policy uses {list(self.expected)}")
        extra = [k for k in arrays if k not in self.expected]
        if extra:
            raise ProtocolError(f"observation key(s) {extra} are not the policy's; it uses {list(self.expected)}")
        for key, (shape, dtype) in self.expected.items():
            got = arrays[key]
            if list(got.shape) != shape:
                frames = f" ({got.shape[0]} frames, the policy sees n_obs_steps={shape[0]})" if got.ndim == len(
                    shape) and list(got.shape[1:]) == shape[1:] else ""
                raise ProtocolError(f"observation {key!r} has shape {list(got.shape)}, expected {shape}{frames}")
            if got.dtype.name != dtype:
                raise ProtocolError(f"observation {key!r} has dtype {got.dtype.name}, expected {dtype}")
            if dtype == "float32" and not np.isfinite(got).all():
                raise ProtocolError(f"observation {key!r} holds a non-finite value")
        return {k: torch.from_numpy(v)[None] for k, v in arrays.items()}


def _id(header: dict[str, Any]) -> Any:
    value = header.get("id")
    return value if isinstance(value, int | str) and not isinstance(value, bool) else None


def serve_checkpoint(ckpt_path: str, host: str, port: int, token: str | None, device: str, max_message_mb: float,
                     max_sessions: int, threads: int, max_sessions_per_client: int = 16, out_of_range: str = "clip",
                     curve: str | None = None, acting: str = "frozen") -> None:
    """``udit serve``: load ``ckpt_path`` and serve it until SIGINT or SIGTERM (``curve``: a folder of
    ``udit serve keygen``'s keys)."""
    import signal
    import threading

    from udit.checkpoints import check_device, load_policy, loaded_line, with_sampling

    check_bind(host, token, curve)  # before the checkpoint is read
    if curve:
        curve_keys(curve, SERVER_KEY, CLIENT_KEY)
    if threads < 1:
        raise UditError(f"--threads {threads}: must be at least 1")
    if not math.isfinite(max_message_mb):
        raise UditError(f"--max_message_mb {max_message_mb}: must be a finite number > 0")
    check_device(device)
    # One thread by default, as in-process evaluation acts, so both compute the same arithmetic.
    torch.set_num_threads(threads)
    policy = load_policy(ckpt_path, device, acting)
    server = PolicyServer(policy, host, port, token, max_message_mb, max_sessions, max_sessions_per_client,
                          out_of_range, curve)
    # So a result made through the server says what it evaluated, as udit eval --out does in-process.
    server.info.update(source=str(ckpt_path), sha256=policy.loaded_files, sampling=with_sampling(policy, None, None),
                       acting=policy.acting)
    policy.prepare_acting(1)  # the graph of a robot's one observation, traced before the banner and any request
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"serving {ckpt_path} ({server.info['policy']}) on {server.url}"
          f"{' (token required)' if token else ''}{' (CURVE encrypted)' if curve else ''}; Ctrl+C stops", flush=True)
    print(loaded_line(policy), flush=True)  # after the banner, which clients read as the first line
    print(policy.acting_line(), flush=True)
    try:
        server.serve(stop)
    finally:
        server.close()
    n = policy.out_of_range_values
    outside = f"; {n} action values were outside the training data's range ({out_of_range})" if n else ""
    print(f"stopped after {server.n_requests} requests{outside}", flush=True)
