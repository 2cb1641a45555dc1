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
from ..errors import DeadlineExceeded, UditError
from .protocol import (
    CLIENT_KEY,
    SERVER_KEY,
    ProtocolError,
    curve_keys,
    decode_arrays,
    decode_header,
    encode,
    read_token,
)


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
        token, token_file: the server's token, if it has one, or a file holding it (one of the two);
            neither: the environment variable ``UDIT_TOKEN``, if set.
        curve: a folder holding ``udit serve keygen``'s ``client.key_secret`` and ``server.key``, for a
            server started with ``--curve_keys`` (the traffic is then encrypted).
        timeout_s: how long to wait for each reply before raising (``act``'s ``deadline_s`` is the
            robot loop's own, shorter, bound).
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
                 temporal_ensemble: float | None = None, token_file: str | None = None,
                 curve: str | None = None) -> None:
        if not timeout_s > 0:
            raise UditError(f"timeout_s {timeout_s}: must be a number > 0")
        if temporal_ensemble is not None and not (math.isfinite(temporal_ensemble) and temporal_ensemble >= 0):
            raise UditError(f"temporal_ensemble {temporal_ensemble}: must be a number >= 0 (ACT's m, e.g. 0.01)")
        if temporal_ensemble is not None and prefetch:
            raise UditError("temporal_ensemble requests a chunk at every step: it does not combine with prefetch")
        self.url, self.timeout_ms = endpoint(url), int(timeout_s * 1000)
        self.token = read_token(token, token_file)
        self.curve = curve
        keys = curve_keys(curve, CLIENT_KEY, SERVER_KEY) if curve else None
        self.prefetch, self.temporal_ensemble = prefetch, temporal_ensemble
        self.session = uuid.uuid4().hex
        self.socket = zmq.Context.instance().socket(zmq.DEALER)
        self.socket.setsockopt(zmq.LINGER, 0)
        if keys is not None:
            self.socket.curve_publickey, self.socket.curve_secretkey, self.socket.curve_serverkey = keys
        self.socket.connect(self.url)
        self._next_id = 0
        self._pending: int | None = None  # a prefetched request's id
        self._missed: str | None = None  # why the session must be reset before acting again
        self.last_reply: dict[str, Any] = {}
        self.out_of_range_values = 0  # the chunks' values outside the training range, as the server counted
        try:
            self.info: dict[str, Any] = self.request("info")[0]["info"]
        except UditError:
            self.socket.close()
            raise
        self.n_obs_steps = self.info["n_obs_steps"]
        self.out_of_range = self.info.get("out_of_range")  # the server's: clip or report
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
        self._missed = None
        self._reset_state()

    def act(self, obs: dict[str, np.ndarray], deadline_s: float | None = None) -> np.ndarray:
        """One observation (per-step arrays, env units) -> the env action to take now [7].

        ``deadline_s``: when a chunk must be asked for, the seconds its reply may take; later,
        :class:`~udit.errors.DeadlineExceeded` is raised, for the robot loop to hold or stop, and the
        client refuses to act until ``reset`` (the server may have moved the session on)."""
        deadline = self._deadline(deadline_s)
        self._history.extend([obs] * (self._history.maxlen if not self._history else 1))
        if self.temporal_ensemble is not None:
            return self._ensembled(deadline)
        if not self._queue:
            if self._pending is not None:
                pending, self._pending = self._pending, None  # cleared first: a failed receive must not stick
                chunk = self._chunk(self._receive(pending, deadline))
            else:
                chunk = self._chunk(self.request("act", self.window(), deadline=deadline, chunk=self._chunks_received))
            self._queue.extend(chunk)
        action = self._queue.popleft()
        if self.prefetch and not self._queue:
            self._pending = self._send("act", self.window(), chunk=self._chunks_received)
        return action

    def predict(self, window: dict[str, np.ndarray], span: str = "executed", deadline_s: float | None = None,
                deadline: float | None = None) -> np.ndarray:
        """One chunk for ``window`` (``[n_obs_steps, ...]`` per key): ``executed`` -> [n_action_steps, 7],
        ``future`` -> every predicted action from the present on. It advances the session's noise.
        ``deadline_s`` as in :meth:`act` (``deadline``: the same as a ``time.monotonic()`` instant)."""
        deadline = self._deadline(deadline_s) if deadline is None else deadline
        return self._chunk(self.request("act", window, deadline=deadline, chunk=self._chunks_received, span=span))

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

    def _deadline(self, deadline_s: float | None) -> float | None:
        if self._missed is not None:
            raise UditError(f"{self.url}: {self._missed}; reset() before acting again")
        if deadline_s is None:
            return None
        if not (isinstance(deadline_s, int | float) and math.isfinite(deadline_s) and deadline_s > 0):
            raise UditError(f"deadline_s {deadline_s!r}: must be a number of seconds > 0")
        return time.monotonic() + deadline_s

    def _chunk(self, reply: tuple[dict[str, Any], dict[str, np.ndarray]]) -> np.ndarray:
        self._chunks_received += 1
        count = reply[0].get("out_of_range")
        self.out_of_range_values += count if isinstance(count, int) else 0
        action = reply[1].get("action")
        if not (isinstance(action, np.ndarray) and action.ndim == 2 and action.shape[1] == 7):
            raise UditError(f"{self.url}: the server's chunk is not an array of 7-D actions: refused")
        # Checked again here, whatever the server: a non-finite action never reaches the robot.
        if not np.isfinite(action).all():
            raise UditError(f"{self.url}: the server sent a non-finite action (NaN or inf): refused, act again "
                            "after a reset or stop the robot")
        return action

    def _ensembled(self, deadline: float | None) -> np.ndarray:
        m = self.temporal_ensemble
        self._chunks.append(self.predict(self.window(), span="future", deadline=deadline))
        self._chunks = self._chunks[-len(self._chunks[-1]):]  # older chunks no longer cover this step
        # The chunk received k steps ago covers this step at its index k.
        oldest_first = [(k, c) for k, c in enumerate(reversed(self._chunks)) if k < len(c)][::-1]
        weights = np.exp(-m * np.arange(len(oldest_first), dtype=np.float32))
        stacked = np.stack([c[k] for k, c in oldest_first])
        return (weights[:, None] * stacked).sum(0) / weights.sum()

    def request(self, op: str, arrays: dict[str, np.ndarray] | None = None, deadline: float | None = None,
                **fields: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Send one request and wait for its reply: (header, arrays); an error reply raises UditError,
        no reply by ``deadline`` (a ``time.monotonic()`` instant) DeadlineExceeded."""
        return self._receive(self._send(op, arrays, **fields), deadline)

    def _send(self, op: str, arrays: dict[str, np.ndarray] | None = None, **fields: Any) -> int:
        self._next_id += 1
        header = {"op": op, "id": self._next_id, "session": self.session, **fields}
        if self.token is not None:
            header["token"] = self.token
        self.socket.send_multipart(encode(header, arrays))
        return self._next_id

    def _receive(self, request_id: int, deadline: float | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        timeout = time.monotonic() + self.timeout_ms / 1000
        end = timeout if deadline is None else min(timeout, deadline)
        while True:
            left = math.ceil((end - time.monotonic()) * 1000)
            if left <= 0 or not self.socket.poll(left):
                if end == deadline:
                    self._missed = f"request {request_id} missed its deadline"
                    raise DeadlineExceeded(f"{self.url}: no reply to request {request_id} by its deadline: hold or "
                                           "stop the robot, then reset()")
                keys = ", with these CURVE keys" if self.curve else ""
                raise UditError(f"{self.url}: no reply to request {request_id} in {self.timeout_ms / 1000:g} s "
                                f"(is udit serve running there{keys}?)")
            frames = self.socket.recv_multipart()
            try:
                header = decode_header(frames[0])
                if header.get("id") != request_id:
                    continue  # the late reply to a request that timed out or missed its deadline
                if not header.get("ok"):
                    raise UditError(f"{self.url}: {header.get('op')} refused: {header.get('error')}")
                arrays = decode_arrays(header, frames[1:])
            except ProtocolError as e:
                raise UditError(f"{self.url}: an unreadable reply ({e})") from None
            self.last_reply = header
            return header, arrays
