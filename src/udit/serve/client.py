"""The robot-side client of ``udit serve``: an agent that acts as a ``udit.Policy`` does, remotely.

It imports numpy, ZeroMQ and the standard library only (no torch), so a robot-side process stays
light. :class:`PolicyClient` keeps the observation window and the queue of planned actions, as
``Policy.act_envs`` does in-process, sends the window when the queue runs out and queues the chunk
the server returns; ``reset(seed=s)`` makes the server seed the session's noise as
``Policy.reset(seed=s)`` does, so the actions are exactly the in-process ones. The message format
is documented in :mod:`udit.serve.server`.
"""

from __future__ import annotations

import collections
import math
import time
import uuid
from typing import Any

import numpy as np
import zmq

# Relative, so that the udit-client distribution (client/), which ships these files as udit_client,
# imports them from itself.
from ..errors import UditError
from .protocol import ProtocolError, decode_arrays, decode_header, encode


def endpoint(url: str) -> str:
    """``tcp://host:port``, or ``host:port``, as a ZeroMQ endpoint."""
    address = url if "://" in url else f"tcp://{url}"
    if not address.startswith("tcp://") or ":" not in address[len("tcp://"):]:
        raise UditError(f"--server {url}: expected tcp://HOST:PORT or HOST:PORT")
    return address


class PolicyClient:
    """A policy served at ``url``; the agent contract of ``udit.sim.episode`` (``reset``, ``act``).

    Args:
        url: ``tcp://host:port`` (or ``host:port``) of ``udit serve``.
        token: the server's ``--token``, if it has one.
        timeout_s: how long to wait for each reply before raising.
        prefetch: latency hiding. Off (the default), the next chunk is requested when the queue runs
            out, from the window that ends with that step's observation: exactly ``Policy.act``.
            On, it is requested one step earlier, right after the last queued action is handed out,
            from the window ending with the observation that action was chosen for; the server
            computes while the robot executes that action, and the next ``act`` only collects the
            reply. Each chunk after the first is then conditioned on observations one step older
            than in-process (the same noise: the session's generator advances chunk by chunk).
        temporal_ensemble: ACT's m (e.g. 0.01). Requests a chunk at every step (``span: future``,
            every predicted action from the present on) and returns the average of the actions that
            all chunks still covering this step give it, weighted ``exp(-m * i)`` with i = 0 for the
            oldest. The chunks are averaged as env actions (ACT in-process averages before the
            ``absolute_6d`` rotation conversion; the two agree for delta and absolute actions). It
            does not combine with ``prefetch``.
    """

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 10.0, prefetch: bool = False,
                 temporal_ensemble: float | None = None) -> None:
        if not timeout_s > 0:
            raise UditError(f"timeout_s {timeout_s}: must be a number > 0")
        if temporal_ensemble is not None and not (math.isfinite(temporal_ensemble) and temporal_ensemble >= 0):
            raise UditError(f"temporal_ensemble {temporal_ensemble}: must be a number >= 0 (ACT's m, e.g. 0.01)")
        if temporal_ensemble is not None and prefetch:
            raise UditError("temporal_ensemble requests a chunk at every step: it does not combine with prefetch")
        self.url, self.token, self.timeout_ms = endpoint(url), token, int(timeout_s * 1000)
        self.prefetch, self.temporal_ensemble = prefetch, temporal_ensemble
        self.session = uuid.uuid4().hex
        self.socket = zmq.Context.instance().socket(zmq.DEALER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.connect(self.url)
        self._next_id = 0
        self._pending: int | None = None  # a prefetched request's id
        self.last_reply: dict[str, Any] = {}
        try:
            self.info: dict[str, Any] = self.request("info")[0]["info"]
        except UditError:
            self.socket.close()
            raise
        self.n_obs_steps = self.info["n_obs_steps"]
        # The server sends images as uint8 and everything else as float32 (udit.serve.protocol).
        self.camera_keys = [k for k, spec in self.info["obs"].items() if spec["dtype"] == "uint8"]
        self._reset_state()

    # ---- the agent contract -----------------------------------------------------------------------

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        """Start an episode; ``seed`` fixes the server-side sampling noise of the whole episode
        (``env`` is unused, as in ``Policy.reset``)."""
        pending, self._pending = self._pending, None
        if pending is not None:
            try:
                self._receive(pending)  # a prefetched chunk of the last episode: dropped, and so is its error
            except UditError:
                pass
        self.request("reset", seed=seed)
        self._reset_state()

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """One observation (per-step arrays, env units) -> the env action to take now [7]."""
        self._history.extend([obs] * (self._history.maxlen if not self._history else 1))
        if self.temporal_ensemble is not None:
            return self._ensembled()
        if not self._queue:
            if self._pending is not None:
                pending, self._pending = self._pending, None  # cleared first: a failed receive must not stick
                chunk = self._chunk(self._receive(pending))
            else:
                chunk = self._chunk(self.request("act", self.window(), chunk=self._chunks_received))
            self._queue.extend(chunk)
        action = self._queue.popleft()
        if self.prefetch and not self._queue:
            self._pending = self._send("act", self.window(), chunk=self._chunks_received)
        return action

    def predict(self, window: dict[str, np.ndarray], span: str = "executed") -> np.ndarray:
        """One chunk for ``window`` (``[n_obs_steps, ...]`` per key): ``executed`` -> [n_action_steps, 7],
        ``future`` -> every predicted action from the present on. It advances the session's noise."""
        return self._chunk(self.request("act", window, chunk=self._chunks_received, span=span))

    def window(self) -> dict[str, np.ndarray]:
        """The observation window as the server takes it: float32 for low-dim keys (the policy casts
        them to float32 before normalising, so nothing changes), uint8 camera images."""
        return {k: np.stack([np.asarray(o[k]) for o in self._history]).astype(spec["dtype"], copy=False)
                for k, spec in self.info["obs"].items()}

    def close(self) -> None:
        self.socket.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---- underneath -------------------------------------------------------------------------------

    def _reset_state(self) -> None:
        self._history: collections.deque = collections.deque(maxlen=self.n_obs_steps)
        self._queue: collections.deque = collections.deque()
        self._chunks: list[np.ndarray] = []  # temporal ensembling: the chunks that may still cover a step
        self._chunks_received = 0

    def _chunk(self, reply: tuple[dict[str, Any], dict[str, np.ndarray]]) -> np.ndarray:
        self._chunks_received += 1
        action = reply[1]["action"]
        # Checked again here, whatever the server: a non-finite action never reaches the robot.
        if not np.isfinite(action).all():
            raise UditError(f"{self.url}: the server sent a non-finite action (NaN or inf): refused, act again "
                            "after a reset or stop the robot")
        return action

    def _ensembled(self) -> np.ndarray:
        m = self.temporal_ensemble
        self._chunks.append(self.predict(self.window(), span="future"))
        self._chunks = self._chunks[-len(self._chunks[-1]):]  # older chunks no longer cover this step
        # The chunk received k steps ago covers this step at its index k.
        oldest_first = [(k, c) for k, c in enumerate(reversed(self._chunks)) if k < len(c)][::-1]
        weights = np.exp(-m * np.arange(len(oldest_first), dtype=np.float32))
        stacked = np.stack([c[k] for k, c in oldest_first])
        return (weights[:, None] * stacked).sum(0) / weights.sum()

    def request(self, op: str, arrays: dict[str, np.ndarray] | None = None,
                **fields: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Send one request and wait for its reply: (header, arrays); an error reply raises UditError."""
        return self._receive(self._send(op, arrays, **fields))

    def _send(self, op: str, arrays: dict[str, np.ndarray] | None = None, **fields: Any) -> int:
        self._next_id += 1
        header = {"op": op, "id": self._next_id, "session": self.session, **fields}
        if self.token is not None:
            header["token"] = self.token
        self.socket.send_multipart(encode(header, arrays))
        return self._next_id

    def _receive(self, request_id: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        deadline = time.monotonic() + self.timeout_ms / 1000
        while True:
            left = int((deadline - time.monotonic()) * 1000)
            if left <= 0 or not self.socket.poll(left):
                raise UditError(f"{self.url}: no reply to request {request_id} in {self.timeout_ms / 1000:g} s "
                                "(is udit serve running there?)")
            frames = self.socket.recv_multipart()
            try:
                header = decode_header(frames[0])
                if header.get("id") != request_id:
                    continue  # the late reply to a request that timed out
                if not header.get("ok"):
                    raise UditError(f"{self.url}: {header.get('op')} refused: {header.get('error')}")
                arrays = decode_arrays(header, frames[1:])
            except ProtocolError as e:
                raise UditError(f"{self.url}: an unreadable reply ({e})") from None
            self.last_reply = header
            return header, arrays
