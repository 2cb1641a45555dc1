"""Image episodes with every camera frame rendered, against only the frames a prediction sees.

A policy that executes ``n_action_steps`` actions of each chunk, predicted from its last
``n_obs_steps`` observations, sees ``n_obs_steps`` of every ``n_action_steps`` steps' images; the
episode loop renders only those (``Policy.uses_next_observation``). Both ways run here, in this
process and alternating seed by seed, so a busy machine slows both alike; the ratio is the number,
and the outcomes must agree exactly.

    python benchmarks/camera_skip.py --ckpt_path runs/udit_lift_image/version_0/checkpoints/last.ckpt
    python benchmarks/camera_skip.py --ckpt_path last.ckpt --n_episodes 6 --seed 200000
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import torch


class EveryFrame:
    """The policy, without ``uses_next_observation``: the loop renders every step's images."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def reset(self, env: Any, seed: int) -> None:
        self.policy.reset(env, seed)

    def act(self, obs: dict) -> Any:
        return self.policy.act(obs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt_path", required=True)
    p.add_argument("--n_episodes", type=int, default=4)
    p.add_argument("--seed", type=int, default=200000)
    p.add_argument("--max_steps", type=int, default=None, help="default: the task's step budget")
    a = p.parse_args()

    from udit.checkpoints import load_policy
    from udit.sim.env import make_env
    from udit.sim.episode import run_episode
    from udit.sim.tasks import step_budget

    torch.set_num_threads(1)  # as udit eval acts
    policy = load_policy(a.ckpt_path).eval()
    env_args = policy.hparams["env_args"]
    task = env_args["env_name"]
    max_steps = step_budget(task, a.max_steps)
    env = make_env(env_args)
    seconds = {"every frame": 0.0, "seen frames": 0.0}
    try:
        for seed in range(a.seed, a.seed + a.n_episodes):
            outcomes = {}
            for name, agent in (("every frame", EveryFrame(policy)), ("seen frames", policy)):
                start = time.perf_counter()
                episode = run_episode(agent, env, task, seed, max_steps)
                seconds[name] += time.perf_counter() - start
                outcomes[name] = (episode.success, episode.length, episode.total_reward)
            same = outcomes["every frame"] == outcomes["seen frames"]
            print(f"seed {seed}: {outcomes['seen frames']} {'same' if same else 'DIFFERENT: ' + str(outcomes)}",
                  flush=True)
    finally:
        env.close()
    every, seen = seconds["every frame"], seconds["seen frames"]
    print(f"{a.n_episodes} episodes of {task}: every frame {every:.1f} s, seen frames {seen:.1f} s, "
          f"{every / seen:.2f}x faster")


if __name__ == "__main__":
    main()
