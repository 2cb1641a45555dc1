"""Closed-loop episodes of a policy in robosuite, with receding-horizon execution."""

from __future__ import annotations

import collections
import multiprocessing as mp
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from udit.sim.env import is_success, make_env, observation, render, reset, with_renderer


@dataclass(frozen=True)
class VideoSpec:
    """Which episodes to film, from which camera, at what size."""

    seeds: tuple[int, ...] = ()
    camera: str = "agentview"
    size: int = 128


@dataclass
class Episode:
    """The outcome of one seeded episode."""

    seed: int
    success: bool
    episode_return: float
    length: int
    seconds: float
    error: str | None = None
    frames: np.ndarray | None = field(default=None, repr=False)  # uint8 [T, H, W, 3] when filmed

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready outcome (without the frames)."""
        return {k: v for k, v in asdict(self).items() if k != "frames"}


def run_episode(policy: Any, env: Any, seed: int, max_steps: int, video: VideoSpec = VideoSpec()) -> Episode:
    """Run one episode from the initial state of ``seed``; a simulator failure counts as a failed episode.

    Seeds in ``video.seeds`` are filmed; rendering does not touch the physics, so the outcome is the same.
    """
    start, total, steps, success, error = time.perf_counter(), 0.0, 0, False, None
    keys = policy.obs_encoder.keys
    n_obs = policy.hparams.n_obs_steps
    generator = torch.Generator(device=policy.device).manual_seed(seed)
    frames: list[np.ndarray] | None = [] if seed in video.seeds else None
    try:
        obs = reset(env, seed)
        policy.reset()  # per-episode policy state (ACT's temporal ensemble)
        history = collections.deque([obs] * n_obs, maxlen=n_obs)  # pad the start with the first frame
        plan: collections.deque = collections.deque()
        while steps < max_steps and not success:
            if frames is not None:
                frames.append(render(env, video.camera, video.size))
            if not plan:
                batch = {k: torch.from_numpy(np.stack([o[k] for o in history]))[None] for k in keys}
                plan.extend(policy.predict_action(batch, generator)[0].cpu().numpy())
            raw, reward, _, _ = env.step(plan.popleft())
            history.append(observation(raw))
            total += float(reward)
            steps += 1
            success = is_success(env)
    except Exception as e:  # noqa: BLE001 - an unstable simulation must not stop training
        success, error = False, f"{type(e).__name__}: {e}"
    if frames is not None and error is None:
        frames.append(render(env, video.camera, video.size))
    return Episode(seed, success, total, steps, time.perf_counter() - start, error,
                   np.stack(frames) if frames else None)


def run_episodes(
    policy: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int = 400, progress: bool = False,
    n_workers: int = 0, video: VideoSpec = VideoSpec(),
) -> list[Episode]:
    """One episode per seed, in seed order; an episode's outcome depends only on its seed.

    ``n_workers=0`` runs them here, in one environment. ``n_workers >= 1`` runs them in that many
    processes, each with a single-threaded copy of the policy on the CPU, so the outcomes are the
    same for any number of workers. Episodes whose seed is in ``video.seeds`` carry their frames.
    """
    if video.seeds:
        env_args = with_renderer(env_args)
    if n_workers > 0:
        return _run_in_workers(policy, env_args, seeds, max_steps, progress, n_workers, video)
    env = make_env(env_args)
    was_training = policy.training
    policy.eval()
    try:
        return _collect(progress, seeds, (run_episode(policy, env, seed, max_steps, video) for seed in seeds))
    finally:
        policy.train(was_training)
        env.close()


def write_video(path: Path, frames: np.ndarray, fps: int = 20) -> Path:
    """Frames uint8 [T, H, W, 3] -> an H.264 mp4 that browsers and wandb play."""
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, frames, fps=fps, codec="libx264", macro_block_size=1)
    return path


def _collect(progress: bool, seeds: list[int], episodes: Any) -> list[Episode]:
    done: list[Episode] = []
    with tqdm(episodes, total=len(seeds), desc="rollout", unit="episode", disable=not progress) as bar:
        for episode in bar:
            done.append(episode)
            bar.set_postfix(success=f"{sum(e.success for e in done) / len(done):.2f}")
    return done


_worker: dict[str, Any] = {}


def _init_worker(policy_class: type, hparams: dict[str, Any], state: dict[str, torch.Tensor],
                 env_args: dict[str, Any], max_steps: int, video: VideoSpec) -> None:
    torch.set_num_threads(1)  # one core per worker, and the same arithmetic in every worker
    policy = policy_class(**{k: v for k, v in hparams.items() if not k.startswith("_")})
    policy.load_state_dict(state)
    _worker.update(policy=policy.eval(), env=make_env(env_args), max_steps=max_steps, video=video)


def _worker_episode(seed: int) -> Episode:
    return run_episode(_worker["policy"], _worker["env"], seed, _worker["max_steps"], _worker["video"])


def _context() -> mp.context.BaseContext:
    """Process start method for rollout workers.

    Not plain fork: the trainer may hold CUDA, GL contexts or torch threads that a forked child
    cannot use. forkserver forks workers from a clean server that has imported torch and robosuite
    once, so a pool starts in about a second instead of paying those imports in every worker.
    """
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")  # macOS, Windows
    context = mp.get_context("forkserver")
    context.set_forkserver_preload(["udit.sim.rollout", "udit.policy"])
    return context


def _run_in_workers(policy: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int, progress: bool,
                    n_workers: int, video: VideoSpec) -> list[Episode]:
    state = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    init = (type(policy), dict(policy.hparams), state, env_args, max_steps, video)
    with _context().Pool(min(n_workers, len(seeds)), _init_worker, init) as pool:
        return _collect(progress, seeds, pool.imap(_worker_episode, seeds))
