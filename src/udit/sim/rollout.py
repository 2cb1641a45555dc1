"""Closed-loop episodes of a policy in robosuite, with receding-horizon execution."""

from __future__ import annotations

import collections
import copy
import multiprocessing as mp
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from udit.sim.env import is_success, make_env, observation, render, renders, reset, with_renderer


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
    n_workers: int = 0, video: VideoSpec = VideoSpec(), start_method: str | None = None,
) -> list[Episode]:
    """One episode per seed, in seed order; an episode's outcome depends only on its seed.

    ``n_workers=0`` runs them here, in one environment. ``n_workers >= 1`` runs them in that many
    processes, each with a single-threaded copy of the policy on the CPU, so the outcomes are the
    same for any number of workers. Episodes whose seed is in ``video.seeds`` carry their frames.
    ``start_method`` (fork, forkserver, spawn) overrides the choice made by :func:`_context`.
    """
    if video.seeds:
        env_args = with_renderer(env_args)
    if n_workers > 0:
        return _run_in_workers(policy, env_args, seeds, max_steps, progress, n_workers, video, start_method)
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


def _context(start_method: str | None = None) -> mp.context.BaseContext:
    """Process start method for rollout workers: ``start_method``, or the fastest safe one.

    fork starts a pool in a fraction of a second, but a child may only inherit a process with one
    Python thread (a trainer has logger and loader threads), no CUDA context and no GL context.
    Otherwise forkserver: workers fork from a clean server that imports torch and robosuite once per
    process (a few seconds, paid by the first pool only). spawn where neither exists (Windows).
    """
    import udit.sim.env as env

    methods = mp.get_all_start_methods()
    if start_method is None:
        # tqdm's monitor thread only sleeps and checks progress bars, which workers never draw.
        threads = [t for t in threading.enumerate() if t.name != "tqdm_monitor"]
        clean = len(threads) == 1 and not torch.cuda.is_initialized() and not env.RENDERER_CREATED
        start_method = "fork" if clean and "fork" in methods else "forkserver" if "forkserver" in methods else "spawn"
    context = mp.get_context(start_method)
    if start_method == "forkserver":
        context.set_forkserver_preload(["udit.sim.rollout", "udit.policy"])
    return context


def _run_in_workers(policy: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int, progress: bool,
                    n_workers: int, video: VideoSpec, start_method: str | None) -> list[Episode]:
    context = _context(start_method)
    n = min(n_workers, len(seeds))
    if context.get_start_method() == "fork" and not renders(env_args):
        # Forked children inherit a built env and a CPU copy of the policy, so the pool starts at once.
        _worker.update(policy=copy.deepcopy(policy).cpu().eval(), env=make_env(env_args), max_steps=max_steps,
                       video=video)
        try:
            with context.Pool(n, torch.set_num_threads, (1,)) as pool:
                return _collect(progress, seeds, pool.imap(_worker_episode, seeds))
        finally:
            _worker.pop("env").close()
            _worker.clear()
    state = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    init = (type(policy), dict(policy.hparams), state, env_args, max_steps, video)
    with context.Pool(n, _init_worker, init) as pool:
        return _collect(progress, seeds, pool.imap(_worker_episode, seeds))

