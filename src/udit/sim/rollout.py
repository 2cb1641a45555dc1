"""Closed-loop episodes of a policy in robosuite, with receding-horizon execution."""

from __future__ import annotations

import collections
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
    policy: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int = 400, progress: bool = False
) -> list[Episode]:
    """One environment, one episode per seed; the outcome of a seed does not depend on the others."""
    env = make_env(env_args)
    was_training = policy.training
    policy.eval()
    episodes: list[Episode] = []
    try:
        with tqdm(seeds, desc="rollout", unit="episode", disable=not progress) as bar:
            for seed in bar:
                episodes.append(run_episode(policy, env, seed, max_steps))
                bar.set_postfix(success=f"{sum(e.success for e in episodes) / len(episodes):.2f}")
        return episodes
    finally:
        policy.train(was_training)
        env.close()
