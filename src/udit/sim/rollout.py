"""Closed-loop episodes of a policy in robosuite, with receding-horizon execution."""

from __future__ import annotations

import collections
import multiprocessing as mp
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from udit.sim.env import is_success, make_env, observation, reset


@dataclass
class Episode:
    """The outcome of one seeded episode."""

    seed: int
    success: bool
    episode_return: float
    length: int
    seconds: float
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_episode(policy: Any, env: Any, seed: int, max_steps: int) -> Episode:
    """Run one episode from the initial state of ``seed``; a simulator failure counts as a failed episode."""
    start, total, steps = time.perf_counter(), 0.0, 0
    keys = policy.obs_encoder.keys
    n_obs = policy.hparams.n_obs_steps
    generator = torch.Generator(device=policy.device).manual_seed(seed)
    try:
        obs = reset(env, seed)
        history = collections.deque([obs] * n_obs, maxlen=n_obs)  # pad the start with the first frame
        plan: collections.deque = collections.deque()
        while steps < max_steps:
            if not plan:
                batch = {k: torch.from_numpy(np.stack([o[k] for o in history]))[None] for k in keys}
                plan.extend(policy.predict_action(batch, generator)[0].cpu().numpy())
            raw, reward, _, _ = env.step(plan.popleft())
            history.append(observation(raw))
            total += float(reward)
            steps += 1
            if is_success(env):
                return Episode(seed, True, total, steps, time.perf_counter() - start)
    except Exception as e:  # noqa: BLE001 - an unstable simulation must not stop training
        return Episode(seed, False, total, steps, time.perf_counter() - start, f"{type(e).__name__}: {e}")
    return Episode(seed, False, total, steps, time.perf_counter() - start)


def run_episodes(
    policy: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int = 400, progress: bool = False,
    n_workers: int = 0,
) -> list[Episode]:
    """One episode per seed, in seed order; an episode's outcome depends only on its seed.

    ``n_workers=0`` runs them here, in one environment. ``n_workers >= 1`` runs them in that many
    processes, each with a single-threaded copy of the policy on the CPU, so the outcomes are the
    same for any number of workers.
    """
    if n_workers > 0:
        return _run_in_workers(policy, env_args, seeds, max_steps, progress, n_workers)
    env = make_env(env_args)
    was_training = policy.training
    policy.eval()
    try:
        return _collect(progress, seeds, (run_episode(policy, env, seed, max_steps) for seed in seeds))
    finally:
        policy.train(was_training)
        env.close()


def _collect(progress: bool, seeds: list[int], episodes: Any) -> list[Episode]:
    done: list[Episode] = []
    with tqdm(episodes, total=len(seeds), desc="rollout", unit="episode", disable=not progress) as bar:
        for episode in bar:
            done.append(episode)
            bar.set_postfix(success=f"{sum(e.success for e in done) / len(done):.2f}")
    return done


_worker: dict[str, Any] = {}


def _init_worker(policy_class: type, hparams: dict[str, Any], state: dict[str, torch.Tensor],
                 env_args: dict[str, Any], max_steps: int) -> None:
    torch.set_num_threads(1)  # one core per worker, and the same arithmetic in every worker
    policy = policy_class(**{k: v for k, v in hparams.items() if not k.startswith("_")})
    policy.load_state_dict(state)
    _worker.update(policy=policy.eval(), env=make_env(env_args), max_steps=max_steps)


def _worker_episode(seed: int) -> Episode:
    return run_episode(_worker["policy"], _worker["env"], seed, _worker["max_steps"])


def _run_in_workers(policy: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int, progress: bool,
                    n_workers: int) -> list[Episode]:
    state = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    init = (type(policy), dict(policy.hparams), state, env_args, max_steps)
    # spawn, not fork: a forked copy of a process running torch threads can deadlock.
    with mp.get_context("spawn").Pool(min(n_workers, len(seeds)), _init_worker, init) as pool:
        return _collect(progress, seeds, pool.imap(_worker_episode, seeds))
