"""A low-dim episode's simulator time with robosuite's controller substeps against udit's cheaper ones.

Both environments come from ``udit.sim.env.make_env``, one with ``fast=False`` (robosuite's own
substeps, which is all udit had before) and one with the default (``udit.sim.fast``). Each repeat runs
the same seeded episode in both, alternating which goes first, so a busy machine slows both alike; the
ratio of the medians is the number. The agent wanders (a seeded, smoothed random action, never lifting
the cube), so the episode fails and runs its whole step budget, as a failing policy's does; its
observations, rewards, simulator states and success must agree exactly, step for step, or the script
says where they differ and exits non-zero.

    python benchmarks/sim_steps.py                       # Lift, 400 steps, 5 repeats
    python benchmarks/sim_steps.py --task PickPlaceCan --repeats 3
    python benchmarks/sim_steps.py --profile             # and each path's cProfile, by own time
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import sys
import time
from typing import Any

import numpy as np

from udit.sim.env import default_env_args, make_env
from udit.sim.episode import run_episode
from udit.sim.tasks import step_budget


class Wander:
    """A seeded, smoothed random action, gripper included; it records what the episode showed it."""

    def __init__(self) -> None:
        self.rng, self.action, self.env = np.random.default_rng(0), np.zeros(7), None
        self.seen: list[tuple[str, Any]] = []

    def reset(self, env: Any, seed: int) -> None:
        self.rng, self.action, self.env, self.seen = np.random.default_rng(seed), np.zeros(7), env, []

    def act(self, obs: dict) -> np.ndarray:
        self.seen += [(f"obs {k}", v) for k, v in obs.items()]
        self.seen.append(("state", self.env.sim.get_state().flatten()))
        self.action = 0.9 * self.action + 0.1 * self.rng.uniform(-0.5, 0.5, 7)
        return self.action.copy()


def first_difference(a: list, b: list) -> str | None:
    for i, ((name, x), (_, y)) in enumerate(zip(a, b, strict=True)):
        if not np.array_equal(x, y):
            return f"record {i} ({name})"
    return None


# Where an episode's time goes: each part is the functions that own it (file name, function name; "~" for
# C), summed; a part with two ways (robosuite's, and udit.sim.fast's around it) counts the larger.
PARTS = {
    "controller, before each substep": [[("robot_env.py", "_pre_action")], [("fast.py", "pre_action")]],
    "physics (mj_step1, mj_step2)": [[("~", "<built-in method mujoco._functions.mj_step1>"),
                                      ("~", "<built-in method mujoco._functions.mj_step2>")]],
    "observables' clocks and sensors, each substep": [[("base.py", "_update_observables")],
                                                      [("fast.py", "update_observables")]],
    "reward, success, observation dict, each step": [[("base.py", "_post_action"),
                                                      ("base.py", "_get_observations")]],
}


def profile(env: Any, task: str, seed: int, steps: int, top: int) -> str:
    """One episode under cProfile: its time by part (:data:`PARTS`), then the top functions by own time."""
    profiler = cProfile.Profile()
    profiler.enable()
    run_episode(Wander(), env, task, seed, steps)
    profiler.disable()
    out = io.StringIO()
    stats = pstats.Stats(profiler, stream=out)
    total = stats.total_tt
    lines = [f"episode under cProfile: {total:.2f} s"]
    owned = 0.0
    for part, ways in PARTS.items():
        seconds = max(sum(cumulative for (file, _, name), (_, _, _, cumulative, _) in stats.stats.items()
                          if any(file.endswith(f) and name == n for f, n in functions)) for functions in ways)
        owned += seconds
        lines.append(f"  {part:48s} {seconds:6.2f} s {seconds / total:4.0%}")
    lines.append(f"  {'the rest (reset, udit loop, agent)':48s} {total - owned:6.2f} s {(total - owned) / total:4.0%}")
    stats.sort_stats("tottime").print_stats(top)
    return "\n".join(lines) + "\n" + out.getvalue()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Lift")
    p.add_argument("--max_steps", type=int, default=None, help="default: the task's step budget")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=300000)
    p.add_argument("--profile", action="store_true", help="print each path's cProfile (own time, top 20)")
    a = p.parse_args()

    steps = step_budget(a.task, a.max_steps)
    env_args = default_env_args(a.task)
    envs = {"robosuite's substeps": make_env(env_args, fast=False), "udit's substeps": make_env(env_args)}
    if not getattr(envs["udit's substeps"], "udit_fast_steps", False):
        sys.exit(f"{a.task}: udit.sim.fast does not apply to this environment")
    seconds: dict[str, list[float]] = {name: [] for name in envs}
    cpu: dict[str, list[float]] = {name: [] for name in envs}
    for env in envs.values():  # warm: numba's kernels, first allocations
        run_episode(Wander(), env, a.task, a.seed, 5)
    for repeat in range(a.repeats):
        seed = a.seed + repeat
        order = list(envs) if repeat % 2 == 0 else list(reversed(envs))
        records, outcomes = {}, {}
        for name in order:
            agent = Wander()
            start, start_cpu = time.perf_counter(), time.process_time()
            episode = run_episode(agent, envs[name], a.task, seed, steps)
            seconds[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
            records[name], outcomes[name] = agent.seen, (episode.success, episode.length, episode.total_reward)
        old, new = envs
        difference = first_difference(records[old], records[new])
        if difference or outcomes[old] != outcomes[new]:
            sys.exit(f"seed {seed}: the paths differ at {difference or 'the outcome'}: {outcomes}")
        print(f"seed {seed}: {outcomes[new]} identical; " + ", ".join(
            f"{name} {seconds[name][-1]:.2f} s" for name in envs), flush=True)
    old, new = envs
    wall = {name: statistics.median(v) for name, v in seconds.items()}
    proc = {name: statistics.median(v) for name, v in cpu.items()}
    print(f"{a.task}, {steps} steps, median of {a.repeats}: {old} {wall[old]:.2f} s ({proc[old]:.2f} s CPU), "
          f"{new} {wall[new]:.2f} s ({proc[new]:.2f} s CPU): {wall[old] / wall[new]:.2f}x faster "
          f"({proc[old] / proc[new]:.2f}x in CPU time)")
    if a.profile:
        for name, env in envs.items():
            print(f"\n== {name}\n" + profile(env, a.task, a.seed, steps, 20))
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
