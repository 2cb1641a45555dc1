"""The one episode loop: an agent acts in a seeded robosuite episode.

An agent is anything with ``reset(env, seed)`` and ``act(obs) -> action``: the scripted experts
(:mod:`udit.sim.experts`) and the learned policies (``udit.Policy``) alike. Collection records the
episode as a demonstration; evaluation keeps its outcome, and may film it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from udit.data.robomimic import Demo
from udit.errors import UditError
from udit.sim.env import absolute_action, observation, render, reset
from udit.sim.tasks import success_check


class Agent(Protocol):
    def reset(self, env: Any, seed: int) -> None:
        """Start an episode in ``env``, which is already at ``seed``'s initial state."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The env action for this step's observation."""


@dataclass(frozen=True)
class VideoSpec:
    """Which episodes to film, from which camera, at what size."""

    seeds: tuple[int, ...] = ()
    camera: str = "agentview"
    size: int = 128


@dataclass
class EpisodeResult:
    """The outcome of one seeded episode; ``to_dict`` is the per-episode schema of every result file."""

    seed: int
    success: bool
    total_reward: float
    length: int
    seconds: float
    error: str | None = None
    frames: np.ndarray | None = field(default=None, repr=False)  # uint8 [T, H, W, 3] when filmed
    demo: Demo | None = field(default=None, repr=False)  # when recorded

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "success": self.success, "return": self.total_reward, "length": self.length,
                "seconds": self.seconds, "error": self.error}


class _Recorder:
    """Per-step records of an episode, for writing it as a demonstration."""

    def __init__(self, env: Any, seed: int) -> None:
        self.seed, self.model_file = seed, env.sim.model.get_xml()
        self.states, self.actions, self.actions_abs, self.rewards, self.obs, self.next_obs = [], [], [], [], [], []

    def step(self, env: Any, state: np.ndarray, obs: dict, action: np.ndarray, reward: float, next_obs: dict) -> None:
        self.states.append(state)
        self.actions.append(action)
        self.actions_abs.append(absolute_action(env, action))
        self.rewards.append(reward)
        self.obs.append(obs)
        self.next_obs.append(next_obs)

    def demo(self) -> Demo:
        def stacked(frames: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
            return {key: np.stack([frame[key] for frame in frames]) for key in frames[0]}

        return Demo(np.stack(self.states), np.stack(self.actions), np.stack(self.actions_abs),
                    np.asarray(self.rewards), stacked(self.obs), stacked(self.next_obs), self.model_file, self.seed)


class _SimulatorFailure(Exception):
    """An exception raised by the simulator: the episode fails, and the evaluation goes on."""


def _simulate(call: Any, *args: Any) -> Any:
    try:
        return call(*args)
    except Exception as e:  # noqa: BLE001 - an unstable simulation must not stop training or a study
        raise _SimulatorFailure(f"{type(e).__name__}: {e}") from e


def _act(agent: Agent, obs: dict[str, np.ndarray], seed: int, step: int) -> np.ndarray:
    """The agent's action; its exceptions and non-finite actions stop the evaluation with one line,
    since a broken policy must not look like bad luck in the simulator."""
    try:
        action = np.asarray(agent.act(obs))
    except UditError:
        raise
    except Exception as e:
        raise UditError(f"{type(agent).__name__} failed at step {step} of seed {seed}: "
                        f"{type(e).__name__}: {' '.join(str(e).split())}") from e
    if not np.isfinite(action).all():
        raise UditError(f"{type(agent).__name__} returned a non-finite action at step {step} of seed {seed}: "
                        f"{action.tolist()}")
    return action


def run_episode(agent: Agent, env: Any, env_name: str, seed: int, max_steps: int, video: VideoSpec = VideoSpec(),
                record: bool = False, steps_after_success: int = 0) -> EpisodeResult:
    """Run ``agent`` from the initial state of ``seed`` for at most ``max_steps`` control steps.

    The episode ends ``steps_after_success`` steps after the task first succeeds (collection keeps a
    few, so a demonstration's last frames show the solved scene) and succeeds if the task is solved
    at its end, so a demonstration that drops the cube again is not kept. An exception from the
    simulator ends the episode as a failure, with its message; one from the agent is an error
    (:func:`_act`). Seeds in ``video.seeds`` are filmed; rendering does not touch the physics, so
    the outcome is the same.
    """
    start, total, steps, error = time.perf_counter(), 0.0, 0, None
    success, first_success = False, None
    solved = success_check(env_name)
    frames: list[np.ndarray] | None = [] if seed in video.seeds else None
    recorder = None
    try:
        obs = _simulate(reset, env, seed)
        recorder = _Recorder(env, seed) if record else None
        agent.reset(env, seed)
        while steps < max_steps:
            if frames is not None:
                frames.append(_simulate(render, env, video.camera, video.size))
            # The state is taken before the action, so states[i] pairs with obs[i].
            state = np.array(env.sim.get_state().flatten()) if recorder else None
            action = _act(agent, obs, seed, steps)
            raw, reward, _, _ = _simulate(env.step, action)
            next_obs = observation(raw)
            if recorder:
                recorder.step(env, state, obs, action, float(reward), next_obs)
            obs, total, steps = next_obs, total + float(reward), steps + 1
            if first_success is None and _simulate(solved, env):
                first_success = steps
            if first_success is not None and steps - first_success >= steps_after_success:
                break
        success = _simulate(solved, env)
    except _SimulatorFailure as e:
        success, error = False, str(e)
    if frames is not None and error is None:
        frames.append(render(env, video.camera, video.size))
    return EpisodeResult(seed, success, total, steps, time.perf_counter() - start, error,
                         np.stack(frames) if frames else None,
                         recorder.demo() if recorder and steps and error is None else None)
