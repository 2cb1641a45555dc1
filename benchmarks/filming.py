"""What filming costs an episode, in one process: the same seeded Lift episode of an agent that holds
still (the physics and the arm's controller run; no policy, so the numbers are the simulator's and
the renderer's), unfilmed, filmed every step (20 fps) and every other step (10 fps, the default).

    MUJOCO_GL=egl python benchmarks/filming.py --steps 200 --size 128
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from udit.sim.env import default_env_args
from udit.sim.episode import VideoSpec
from udit.sim.rollouts import roll_out, video_spec


class HoldStill:
    def reset(self, env: object = None, seed: int | None = None) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.zeros(7)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--repeats", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(1)
    env_args = default_env_args("Lift")
    ways = {"unfilmed": VideoSpec(), "20 fps": VideoSpec((1,), "agentview", a.size),
            "10 fps": video_spec((1,), "agentview", a.size, 10, env_args, "--video_fps")}
    roll_out(HoldStill(), env_args, [1], max_steps=a.steps)  # builds and warms the environment
    best: dict[str, float] = {}
    for _ in range(a.repeats):  # interleaved, so a change in the machine's load touches each way alike
        for name, video in ways.items():
            start = time.perf_counter()
            roll_out(HoldStill(), env_args, [1], max_steps=a.steps, video=video)
            best[name] = min(best.get(name, float("inf")), time.perf_counter() - start)
    for name, seconds in best.items():
        print(f"{name}: {seconds:.1f} s for {a.steps} steps ({seconds / best['unfilmed']:.1f}x unfilmed)")
    print(f"10 fps films an episode {best['20 fps'] / best['10 fps']:.2f}x faster than 20 fps")


if __name__ == "__main__":
    main()
