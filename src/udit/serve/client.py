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
import difflib
import math
import time
import uuid
from collections.abc import Mapping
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


def step_specs(info: dict[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
    """{key: (one step's shape, dtype)} from a server's ``info``; protocol version 1 listed the
    window's shape, ``[n_obs_steps, *shape]``."""
    lead = 1 if info.get("version", 1) < 2 else 0
    return {k: (tuple(spec["shape"][lead:]), spec["dtype"]) for k, spec in info["obs"].items()}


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
        prefetch: latency hiding, in control steps (True: 1). Off (the default), the next chunk is
            requested when the queue runs out, from the window that ends with that step's
            observation: exactly ``Policy.act``. With ``prefetch=k`` it is requested k steps earlier,
            when the action handed out leaves k - 1 queued, from the window ending with the
            observation that action was chosen for, as every action the policy predicts from that
            present on (``span: future``); the server computes while the robot executes those k
            actions, and the ``act`` that finds the queue empty only collects the reply and queues
            its ``n_action_steps`` actions from k steps past that present, the steps they were
            predicted for. Each chunk after the first is then conditioned on observations k steps
            older than in-process (the same noise: the session's generator advances chunk by
            chunk). k is at most ``n_action_steps`` and ``horizon - n_obs_steps + 1 -
            n_action_steps`` (a chunk must reach past the k steps it skips).
        temporal_ensemble: ACT's m (e.g. 0.01). Requests a chunk at every step (``span: future``,
            every predicted action from the present on) and returns the average of the actions that
            all chunks still covering this step give it, weighted ``exp(-m * i)`` with i = 0 for the
            oldest. The chunks are averaged as env actions (ACT in-process averages before the
            ``absolute_6d`` rotation conversion; the two agree for delta and absolute actions). It
            does not combine with ``prefetch``.
    """

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 10.0, prefetch: bool | int = False,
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
        if not (isinstance(prefetch, int) and prefetch >= 0):  # a bool is an int: True is 1
            raise UditError(f"prefetch {prefetch!r}: must be False, True or a number of control steps >= 1")
        self.prefetch, self.temporal_ensemble = int(prefetch), temporal_ensemble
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
        self.obs_specs = step_specs(self.info)
        # A server of protocol version 1 served 7-D actions only, and did not say so.
        self.action_dim: int = self.info.get("action_dim", 7)
        self.control_hz: float | None = self.info.get("control_hz")  # None: the server does not know it
        # The server sends images as uint8 and everything else as float32 (udit.serve.protocol).
        self.camera_keys = [k for k, (_, dtype) in self.obs_specs.items() if dtype == "uint8"]
        self._check_prefetch()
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
        """One observation (per-step arrays, env units) -> the env action to take now [action_dim].

        ``obs`` holds at least the policy's keys (``info["obs"]``, one step's shape each; other keys
        are ignored): a missing key, a wrong shape or dtype, or a non-finite value is refused with a
        :class:`~udit.errors.UditError` before anything is sent (:meth:`check_observation`).
        ``deadline_s``: when a chunk must be asked for, the seconds its reply may take; later,
        :class:`~udit.errors.DeadlineExceeded` is raised, for the robot loop to hold or stop, and the
        client refuses to act until ``reset`` (the server may have moved the session on)."""
        self.check_observation(obs)
        deadline = self._deadline(deadline_s)
        self._history.extend([obs] * (self._history.maxlen if not self._history else 1))
        if self.temporal_ensemble is not None:
            return self._ensembled(deadline)
        if not self._queue:
            if self._pending is not None:
                pending, self._pending = self._pending, None  # cleared first: a failed receive must not stick
                ahead = self.prefetch  # the future chunk's first k actions are for steps already taken
                chunk = self._chunk(self._receive(pending, deadline))[ahead:ahead + self.info["n_action_steps"]]
            else:
                chunk = self._chunk(self.request("act", self.window(), deadline=deadline, chunk=self._chunks_received))
            self._queue.extend(chunk)
        action = self._queue.popleft()
        if self.prefetch and self._pending is None and len(self._queue) == self.prefetch - 1:
            self._pending = self._send("act", self.window(), chunk=self._chunks_received, span="future")
        return action

    def predict(self, window: dict[str, np.ndarray], span: str = "executed", deadline_s: float | None = None,
                deadline: float | None = None) -> np.ndarray:
        """One chunk for ``window`` (``[n_obs_steps, ...]`` per key, checked as :meth:`act` checks a step):
        ``executed`` -> [n_action_steps, action_dim], ``future`` -> every predicted action from the present
        on. It advances the session's noise. ``deadline_s`` as in :meth:`act` (``deadline``: the same as a
        ``time.monotonic()`` instant)."""
        self.check_observation(window, steps=self.n_obs_steps)
        deadline = self._deadline(deadline_s) if deadline is None else deadline
        return self._chunk(self.request("act", window, deadline=deadline, chunk=self._chunks_received, span=span))

    def window(self) -> dict[str, np.ndarray]:
        """The observation window as the server takes it: float32 for low-dim keys (the policy casts
        them to float32 before normalising, so nothing changes), uint8 camera images."""
        return {k: np.stack([np.asarray(o[k]) for o in self._history]).astype(dtype, copy=False)
                for k, (_, dtype) in self.obs_specs.items()}

    def check_observation(self, obs: Any, steps: int | None = None) -> None:
        """Refuse in one line what the server would refuse, before it is sent: ``obs`` must hold every
        key of ``info["obs"]`` (a close match to a missing one is named), each of its per-step shape
        (``steps``: a window, ``[steps, *shape]``), camera images as uint8, low-dim values as finite
        real numbers (cast to float32 when sent)."""
        what = "observation" if steps is None else "observation window"
        if not isinstance(obs, Mapping):
            raise UditError(f"{what}: expected a dict of arrays keyed {', '.join(self.obs_specs)}, "
                            f"got {type(obs).__name__}")
        missing = [k for k in self.obs_specs if k not in obs]
        if missing:
            close = difflib.get_close_matches(missing[0], [str(k) for k in obs if k not in self.obs_specs], n=1)
            hint = f" (is {close[0]!r} it?)" if close else ""
            raise UditError(f"{what} is missing key {missing[0]!r}{hint}: the policy takes "
                            f"{', '.join(self.obs_specs)}; it has {', '.join(map(str, obs)) or 'none'}")
        for key, (shape, dtype) in self.obs_specs.items():
            value = np.asarray(obs[key])
            want = shape if steps is None else (steps, *shape)
            if value.shape != want:
                hint = ""
                if steps is None and value.shape == (self.n_obs_steps, *shape):
                    hint = f" (a window of {self.n_obs_steps} steps: act takes one step, predict a window)"
                elif steps is None:
                    hint = " (one step)"
                raise UditError(f"{what} {key!r} has shape {list(value.shape)}, expected {list(want)}{hint}")
            if dtype == "uint8" and value.dtype != np.uint8:
                raise UditError(f"{what} {key!r} has dtype {value.dtype}, expected uint8 (a camera image, 0..255)")
            if dtype != "uint8" and value.dtype.kind not in "biuf":
                raise UditError(f"{what} {key!r} has dtype {value.dtype}, expected real numbers (sent as float32)")
            if dtype != "uint8" and not np.isfinite(value.astype(np.float32)).all():
                raise UditError(f"{what} {key!r} holds a non-finite value (NaN or inf): nothing was sent")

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

    def _check_prefetch(self) -> None:
        """Refuse a ``prefetch`` that the served chunk cannot cover (see the class's docstring)."""
        k, info = self.prefetch, self.info
        most = min(info["n_action_steps"], info["horizon"] - info["n_obs_steps"] + 1 - info["n_action_steps"])
        if k > most:
            self.socket.close()
            raise UditError(f"prefetch {k}: the served policy allows at most {most} (n_action_steps "
                            f"{info['n_action_steps']}, horizon {info['horizon']}, n_obs_steps {info['n_obs_steps']}: "
                            "a chunk predicted k steps ahead must still hold n_action_steps actions)")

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
        if not (isinstance(action, np.ndarray) and action.ndim == 2 and action.shape[1] == self.action_dim):
            raise UditError(f"{self.url}: the server's chunk is not an array of {self.action_dim}-D actions "
                            "(its info's action_dim): refused")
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
