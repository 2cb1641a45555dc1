"""A fake robot at a fixed control rate against ``udit serve``: the loop a real arm's driver runs.

    udit serve --ckpt_path lift_udit                       # prints the address it serves on
    python examples/robot_loop.py --server tcp://127.0.0.1:5555 --steps 200 --hz 20

Each control step the robot observes, asks :class:`PolicyClient` for the action to take now, sends
it and sleeps to the step's end. A step's deadline is the end of its period: the client is given
what is left of it (``act(obs, deadline_s=...)``), and a step whose action is sent late, or never
(:class:`DeadlineExceeded`: the robot holds still, the session is reset and the loop restarts when
the next chunk is in), is a missed deadline. Latency is hidden with ``PolicyClient(prefetch=k)``:
the next chunk is asked for k steps before the queue runs out, so the server computes while the
robot executes those k actions. ``--prefetch`` sets k; by default it is measured: the slowest of
three chunks asked for before the loop starts, with half again as margin, in control steps, up to
what the policy's chunk allows (a smaller k keeps the observations a chunk is conditioned on
fresher). The first chunk is asked for before the clock starts, with the robot at rest.

The fake robot makes observations of the shapes the server's ``info`` lists (smooth low-dim
signals, noise images), or replays a recorded demo's (``--replay FILE.hdf5``, which needs h5py), and
checks every action it is sent: as wide as ``info["action_dim"]`` and finite. The loop prints the
policy it drove, the missed deadlines, and percentiles of the time ``act`` took per step and of the
server's compute time per chunk (``--out FILE`` writes them as JSON). It imports numpy, pyzmq and
the client only, as a robot's process would (``udit_client`` where udit itself is not installed).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

try:
    from udit.errors import DeadlineExceeded, UditError
    from udit.serve.client import PolicyClient
except ImportError:  # the robot's environment: the udit-client distribution (client/)
    from udit_client import PolicyClient
    from udit_client.errors import DeadlineExceeded, UditError

PERCENTILES = (50, 90, 99)
MARGIN = 1.5  # --prefetch by default: the slowest measured chunk times this, in control steps
PROBES = 3


class FakeRobot:
    """Observations of the served policy's keys and shapes; the actions it is sent, checked and kept."""

    def __init__(self, info: dict[str, Any], replay: str | None = None, seed: int = 0) -> None:
        self.specs = {k: (tuple(s["shape"]), s["dtype"]) for k, s in info["obs"].items()}
        self.action_dim, self.t = info["action_dim"], 0
        self.actions: list[np.ndarray] = []
        self.holds = 0
        rng = np.random.default_rng(seed)
        self.phase = {k: rng.uniform(0, 2 * np.pi, s) for k, (s, d) in self.specs.items() if d != "uint8"}
        self.rng = rng
        self.recorded = _recorded(replay, list(self.specs)) if replay else None

    def observe(self) -> dict[str, np.ndarray]:
        """One step's observation, float64 for low-dim keys as a robot's drivers give them."""
        self.t += 1
        if self.recorded is not None:
            n = len(next(iter(self.recorded.values())))
            return {k: v[self.t % n] for k, v in self.recorded.items()}
        return {k: (self.rng.integers(0, 256, s, dtype=np.uint8) if d == "uint8"
                    else 0.1 * np.sin(self.phase[k] + 0.05 * self.t)) for k, (s, d) in self.specs.items()}

    def send(self, action: np.ndarray) -> None:
        if action.shape != (self.action_dim,) or not np.isfinite(action).all():
            raise RuntimeError(f"the robot was sent an action of shape {action.shape}, expected ({self.action_dim},)")
        self.actions.append(action)

    def hold(self) -> None:
        self.holds += 1


def _recorded(path: str, keys: list[str]) -> dict[str, np.ndarray]:
    """The first demo's observations of ``keys`` in a robomimic-layout HDF5 file."""
    import h5py

    with h5py.File(path, "r") as f:
        demo = f["data"][sorted(f["data"], key=lambda n: int(n.split("_")[-1]))[0]]
        return {k: demo["obs"][k][()] for k in keys}


def percentiles(values_ms: list[float]) -> dict[str, float]:
    if not values_ms:
        return {}
    found = np.percentile(values_ms, PERCENTILES)
    return {**{f"p{p}": float(v) for p, v in zip(PERCENTILES, found)}, "max": float(max(values_ms))}


def run(client: PolicyClient, robot: FakeRobot, steps: int, hz: float, seed: int = 0) -> dict[str, Any]:
    """``steps`` control steps at ``hz`` after the first (untimed) one; what happened, in numbers."""
    period = 1.0 / hz
    act_ms: list[float] = []
    server_ms: list[float] = []
    missed = restarts = 0
    seen = None

    def collect() -> None:
        nonlocal seen
        reply = client.last_reply
        if reply.get("op") == "act" and reply.get("id") != seen:  # a new chunk came in
            seen = reply.get("id")
            server_ms.append(float(reply.get("server_ms", math.nan)))

    client.reset(seed=seed)
    start = time.monotonic()
    robot.send(client.act(robot.observe()))  # the first chunk, with the robot at rest: no deadline yet
    first_ms = (time.monotonic() - start) * 1e3
    collect()
    tick = time.monotonic()
    for _ in range(steps):
        end = tick + period
        obs = robot.observe()
        began = time.monotonic()
        try:
            action = client.act(obs, deadline_s=max(end - began, 1e-3))
        except DeadlineExceeded:
            # No action in time: keep still, start the session again, and restart the clock once the
            # next chunk is in (the steps spent waiting count as missed).
            act_ms.append((time.monotonic() - began) * 1e3)
            robot.hold()
            missed += 1
            restarts += 1
            client.reset(seed=seed)
            began = time.monotonic()
            robot.send(client.act(robot.observe()))
            waited = time.monotonic() - began
            missed += math.floor(waited / period)
            collect()
            tick = time.monotonic()
            continue
        act_ms.append((time.monotonic() - began) * 1e3)
        collect()
        robot.send(action)
        now = time.monotonic()
        if now > end:
            missed += 1
            tick = now  # late: the next step starts now, not in the past
        else:
            time.sleep(end - now)
            tick = end
    return {"steps": steps, "hz": hz, "missed_deadlines": missed, "restarts": restarts, "holds": robot.holds,
            "chunks": len(server_ms), "first_chunk_ms": first_ms, "act_ms": percentiles(act_ms),
            "server_ms": percentiles(server_ms), "actions": len(robot.actions), "action_dim": robot.action_dim}


def slowest_chunk(client: PolicyClient, robot: FakeRobot) -> float:
    """The longest of :data:`PROBES` chunk round trips, in seconds (the robot at rest)."""
    times = []
    for _ in range(PROBES):
        client.reset()
        start = time.monotonic()
        client.act(robot.observe())
        times.append(time.monotonic() - start)
    return max(times)


def _line(name: str, stats: dict[str, float]) -> str:
    return f"{name:<18}" + "  ".join(f"{k} {v:7.2f}" for k, v in stats.items())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", default="tcp://127.0.0.1:5555", help="udit serve's address")
    parser.add_argument("--steps", type=int, default=200, help="timed control steps, after the first")
    parser.add_argument("--hz", type=float, default=None,
                        help="the control rate (default: the policy's control_hz from info, else 20)")
    parser.add_argument("--prefetch", type=int, default=None,
                        help="control steps ahead to ask for the next chunk (0: off; default: measured, see above)")
    parser.add_argument("--replay", default=None, help="a robomimic-layout HDF5 file whose first demo is observed")
    parser.add_argument("--token_file", default=None, help="the server's token, if it has one")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the numbers to this JSON file")
    args = parser.parse_args(argv)
    if args.steps < 1 or (args.hz is not None and not args.hz > 0):
        parser.error("--steps must be at least 1 and --hz a rate > 0")
    try:
        with PolicyClient(args.server, token_file=args.token_file) as probe:  # what the policy allows, and how fast
            info = probe.info
            hz = args.hz or info.get("control_hz") or 20.0
            chunk_s = slowest_chunk(probe, FakeRobot(info, args.replay, args.seed)) if args.prefetch is None else None
        most = max(0, min(info["n_action_steps"], info["horizon"] - info["n_obs_steps"] + 1 - info["n_action_steps"]))
        prefetch = args.prefetch if chunk_s is None else min(most, math.ceil(MARGIN * chunk_s * hz))
        if chunk_s is not None and MARGIN * chunk_s * hz > most:
            print(f"robot loop: a chunk took up to {chunk_s * 1e3:.0f} ms, more than the {most} steps at {hz:g} Hz "
                  "that prefetch can hide: expect missed deadlines", flush=True)
        rate = ("--hz" if args.hz else "the policy's control_hz" if info.get("control_hz")
                else "the default; the policy does not record its rate")
        with PolicyClient(args.server, token_file=args.token_file, prefetch=prefetch) as client:
            semantics = info.get("action", {})
            meaning = semantics.get("kind") or "meaning unknown"
            print(f"robot loop: {args.server}, {info['policy']}, {info['action_dim']}-D actions ({meaning}), "
                  f"observations {', '.join(info['obs'])}; {hz:g} Hz ({rate}), prefetch {prefetch}", flush=True)
            result = run(client, FakeRobot(info, args.replay, args.seed), args.steps, hz, args.seed)
    except UditError as e:
        print(f"robot_loop: error: {e}", file=sys.stderr)
        return 2
    print(f"{result['steps']} steps at {hz:g} Hz: {result['missed_deadlines']} missed deadlines, "
          f"{result['chunks']} chunks, {result['restarts']} restarts; first chunk {result['first_chunk_ms']:.1f} ms")
    print(_line("act ms per step", result["act_ms"]))
    print(_line("server ms/chunk", result["server_ms"]))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"server": args.server, "prefetch": prefetch, **result}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
