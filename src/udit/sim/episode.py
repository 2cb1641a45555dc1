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
from udit.errors import NonFiniteAction, ObservationOutOfRange, UditError
from udit.sim.env import absolute_action, observation, render, reset, set_cameras
from udit.sim.tasks import success_check

# How an episode's error begins when it ended where the policy refused an observation (_Episode.refuse).
REFUSED = "the policy refused to act at step "


class Agent(Protocol):
    def reset(self, env: Any, seed: int) -> None:
        """Start an episode in ``env``, which is already at ``seed``'s initial state."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The env action for this step's observation."""


@dataclass(frozen=True)
class VideoSpec:
    """Which episodes to film, from which camera, at what size, and how often: a frame every
    ``control_freq // fps`` control steps (and the last), so the video plays in real time at ``fps``.
    Rendering is most of a filmed episode's time on a CPU; Diffusion Policy films robomimic's 20 Hz
    tasks at 10 fps, every other step, which halves it."""

    seeds: tuple[int, ...] = ()
    camera: str = "agentview"
    size: int = 128
    fps: int = 20
    control_freq: int = 20

    def __post_init__(self) -> None:
        if self.fps < 1 or self.control_freq % self.fps:  # udit.sim.rollouts.video_spec says so in a flag's words
            raise ValueError(f"a video at {self.fps} fps of a {self.control_freq} Hz task: fps must divide it")

    @property
    def every(self) -> int:
        return self.control_freq // self.fps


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
    except UditError:
        raise  # udit's own refusal (a condition that cannot be set up), not the simulator's
    except Exception as e:  # noqa: BLE001 - an unstable simulation must not stop training or a study
        raise _SimulatorFailure(f"{type(e).__name__}: {e}") from e


def _checked(agent: Any, act: Any, obs: Any, seeds: list[int], step: int) -> np.ndarray:
    """The agent's action(s); its exceptions and non-finite actions stop the evaluation with one line,
    since a broken policy must not look like bad luck in the simulator."""
    def where() -> str:  # only on the error paths: this runs at every control step
        return f"step {step} of seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"

    try:
        action = np.asarray(act(obs))
    except NonFiniteAction:  # the policy stopped it itself; say where
        raise UditError(f"{type(agent).__name__} returned a non-finite action at {where()}: none was sent") from None
    except UditError:
        raise
    except Exception as e:
        message = " ".join(str(e).split())
        raise UditError(f"{type(agent).__name__} failed at {where()}: {type(e).__name__}: {message}") from e
    if not np.isfinite(action).all():
        raise UditError(f"{type(agent).__name__} returned a non-finite action at {where()}: {action.tolist()}")
    return action


class _Episode:
    """One seeded episode, stepped from outside: :func:`run_episode` steps one with its agent's
    ``act``, :func:`run_episodes` several in lockstep with one batched ``act_envs``.

    The episode ends ``steps_after_success`` steps after the task first succeeds (collection keeps a
    few, so a demonstration's last frames show the solved scene), or at ``max_steps``, and succeeds
    if the task is solved at its end, so a demonstration that drops the cube again is not kept. An
    exception from the simulator ends the episode as a failure, with its message. Seeds in
    ``video.seeds`` are filmed; rendering does not touch the physics, so the outcome is the same.
    """

    def __init__(self, env: Any, env_name: str, seed: int, max_steps: int, video: VideoSpec, record: bool,
                 steps_after_success: int) -> None:
        self.env, self.seed, self.max_steps, self.video = env, seed, max_steps, video
        self.steps_after_success = steps_after_success
        self.solved = success_check(env_name)
        self.start, self.total, self.steps, self.error = time.perf_counter(), 0.0, 0, None
        self.success, self.first_success, self.ended = False, None, False
        self.frames: list[np.ndarray] | None = [] if seed in video.seeds else None
        self.recorder: _Recorder | None = None
        self.obs: dict[str, np.ndarray] = {}
        try:
            set_cameras(env, True)  # an earlier episode in this env may have left them off
            self.obs = _simulate(reset, env, seed)
            self.recorder = _Recorder(env, seed) if record else None
            if max_steps < 1:
                self._end(None)
            else:
                self._film()
        except _SimulatorFailure as e:
            self._end(str(e))

    def _film(self, last: bool = False) -> None:
        if self.frames is not None and (last or self.steps % self.video.every == 0):
            self.frames.append(_simulate(render, self.env, self.video.camera, self.video.size))

    def step(self, action: np.ndarray, state: np.ndarray | None, observed: bool = True) -> None:
        """Take one control step; ``state`` is the simulator state before it (recording only).
        ``observed`` False: no one will see this step's camera images, which are not rendered."""
        try:
            set_cameras(self.env, observed or self.recorder is not None)
            raw, reward, _, _ = _simulate(self.env.step, action)
            next_obs = observation(raw)
            if self.recorder:
                self.recorder.step(self.env, state, self.obs, action, float(reward), next_obs)
            self.obs, self.total, self.steps = next_obs, self.total + float(reward), self.steps + 1
            if self.first_success is None and _simulate(self.solved, self.env):
                self.first_success = self.steps
            if self.steps >= self.max_steps or (self.first_success is not None
                                                and self.steps - self.first_success >= self.steps_after_success):
                self._end(None)
            else:
                self._film()
        except _SimulatorFailure as e:
            self._end(str(e))

    def state(self) -> np.ndarray | None:
        # The state is taken before the action, so states[i] pairs with obs[i].
        return np.array(self.env.sim.get_state().flatten()) if self.recorder else None

    def _end(self, error: str | None) -> None:
        self.ended, self.error = True, error
        if error is None:
            try:
                self.success = _simulate(self.solved, self.env)
                self._film(last=True)  # the scene the episode ended in
            except _SimulatorFailure as e:
                self.error = str(e)
        self.seconds = time.perf_counter() - self.start

    def refuse(self, why: str) -> None:
        """End the episode where the policy refused to act on what it observed: failed, and saying why."""
        self._end(f"{REFUSED}{self.steps}: {why}")

    def result(self) -> EpisodeResult:
        ok = self.error is None
        return EpisodeResult(self.seed, self.success and ok, self.total, self.steps, self.seconds, self.error,
                             np.stack(self.frames) if self.frames else None,
                             self.recorder.demo() if self.recorder and self.steps and ok else None)


def run_episode(agent: Agent, env: Any, env_name: str, seed: int, max_steps: int, video: VideoSpec = VideoSpec(),
                record: bool = False, steps_after_success: int = 0) -> EpisodeResult:
    """Run ``agent`` from the initial state of ``seed`` for at most ``max_steps`` control steps
    (:class:`_Episode` says when it ends and succeeds). An exception from the agent is an error
    (:func:`_checked`), not a failed episode, but for a policy's refusal of an observation far outside
    its training data, which ends the episode failed (:class:`udit.errors.ObservationOutOfRange`)."""
    episode = _Episode(env, env_name, seed, max_steps, video, record, steps_after_success)
    if not episode.ended:
        agent.reset(env, seed)
    observed = _observed(agent)
    while not episode.ended:
        state = episode.state()
        try:
            action = _checked(agent, agent.act, episode.obs, [seed], episode.steps)
        except ObservationOutOfRange as refusal:
            episode.refuse(str(refusal))
            break
        episode.step(action, state, observed())
    return episode.result()


def _observed(agent: Any) -> Any:
    """Whether the agent will see the observation after the action it just chose: a policy knows
    (``uses_next_observation``); any other agent (an expert, a remote policy) sees every one."""
    return getattr(agent, "uses_next_observation", lambda: True)


def run_episodes(agent: Any, envs: list[Any], env_name: str, seeds: list[int], max_steps: int,
                 video: VideoSpec = VideoSpec(), stop: Any = None) -> list[EpisodeResult]:
    """One episode per seed, in ``envs[i]`` for ``seeds[i]``, stepped in lockstep: every step, one
    call of ``agent.act_envs`` (a ``udit.Policy``) acts for all of them. An episode that ended keeps
    its last observation in the batch, so the batch and the agent's queues stay aligned; its action
    is dropped. ``stop`` is called before every step, and raises to end them all."""
    episodes = [_Episode(env, env_name, seed, max_steps, video, False, 0)
                for env, seed in zip(envs, seeds, strict=True)]
    agent.reset_envs(seeds)
    observed = _observed(agent)
    step = 0
    stand_ins: set[int] = set()  # refused rows: a running episode's observation stands in for theirs
    while not all(e.ended for e in episodes):
        if stop is not None:
            stop()  # raises to stop
        running = next(e for e in episodes if not e.ended)
        batch = [running.obs if i in stand_ins else e.obs for i, e in enumerate(episodes)]
        try:
            actions = _checked(agent, agent.act_envs, batch, seeds, step)
        except ObservationOutOfRange as refusal:  # the policy took none of this step's observations
            for i, why in refusal.rows.items():
                if not episodes[i].ended:
                    episodes[i].refuse(why)
                stand_ins.add(i)
            continue
        seen = observed()  # one queue for all of them
        for episode, action in zip(episodes, actions, strict=True):
            if not episode.ended:
                episode.step(action, None, seen)
        step += 1
    return [e.result() for e in episodes]
