"""Issue 36's numbers in one run: where acting and evaluation spend their time, on this machine.

One process measures, in order (ratios are the result; absolute times on a shared CPU move by 30%
between runs, so every ratio's two sides are timed in this run, side by side):

1. per configs/cpu backbone (U-DiT, DP-U, DiT): train samples/s, and a batch-1 chunk's p50 / p99 at
   1, 2, 4 and 10 DDIM steps, eager and frozen (udit eval's and udit serve's acting), interleaved;
2. flow-matching U-DiT at 2 steps, eager and frozen (the issue's other target);
3. per backbone, one frozen network call against its matrix products alone (matmul_bound.py);
4. the paper-size U-DiT (configs/paper/udit.yaml) at 2 and 10 steps, eager and frozen (no training);
5. a 400-step failing low-dim Lift episode, split into the policy's time and the simulator's, with
   udit's simulator substeps and with robosuite's own (the same episode, outcomes compared).

    python benchmarks/speed_report.py                 # all of it (~15 minutes on a quiet 2-core CPU)
    python benchmarks/speed_report.py --out speed.json --act_repeats 30
    python benchmarks/policy_speed.py --gpu           # on a GPU: the GPU script, as before
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matmul_bound import measure as floor
from policy_speed import CPU_CONFIGS, build, measure

from udit.sim.env import default_env_args, make_env
from udit.sim.episode import run_episode

STEPS = [1, 2, 4, 10]


class Timed:
    """A policy as an episode's agent, with the seconds its act() calls took."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.seconds = policy, 0.0

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        self.policy.reset(env, seed)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        start = time.perf_counter()
        action = self.policy.act(obs)
        self.seconds += time.perf_counter() - start
        return action

    def uses_next_observation(self) -> bool:
        return self.policy.uses_next_observation()


def episode_split(config: str, seed: int, max_steps: int) -> dict[str, Any]:
    """One seeded Lift episode of an untrained policy (it fails, so it runs all ``max_steps``), frozen
    acting on one thread, in udit's environment and in robosuite's own substeps, in turn."""
    policy = build(config, None, None, "cpu").eval().set_acting("frozen")
    start = time.perf_counter()
    policy.prepare_acting(1)  # the graph is traced once, before either episode (its cost is reported apart)
    rows: dict[str, Any] = {"trace_s": time.perf_counter() - start}
    env_args = default_env_args("Lift")
    for name, fast in (("udit", True), ("robosuite", False)):
        env, agent = make_env(env_args, fast=fast), Timed(policy)
        start = time.perf_counter()
        result = run_episode(agent, env, "Lift", seed, max_steps)
        total = time.perf_counter() - start
        env.close()
        rows[name] = {"episode_s": total, "policy_s": agent.seconds, "simulator_s": total - agent.seconds,
                      "steps": result.length, "success": result.success}
    same = all(rows["udit"][k] == rows["robosuite"][k] for k in ("steps", "success"))
    return {"config": config, "seed": seed, **rows, "outcomes_identical": same,
            "simulator_robosuite_over_udit": rows["robosuite"]["simulator_s"] / rows["udit"]["simulator_s"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", nargs="+", default=CPU_CONFIGS)
    p.add_argument("--paper", default="configs/paper/udit.yaml", help="the paper-size policy ('' skips it)")
    p.add_argument("--act_repeats", type=int, default=50)
    p.add_argument("--train_repeats", type=int, default=10)
    p.add_argument("--floor_repeats", type=int, default=100)
    p.add_argument("--seed", type=int, default=300000, help="the episode's seed")
    p.add_argument("--max_steps", type=int, default=400)
    p.add_argument("--out", type=Path, help="also write the report as JSON here")
    a = p.parse_args()
    report: dict[str, Any] = {"threads": torch.get_num_threads(), "backbones": [], "floor": []}

    def say(line: str) -> None:
        print(line, flush=True)

    for config in a.configs:
        row = measure(build(config, None, None, "cpu"), "fp32", False, "cpu", 256, STEPS, a.train_repeats,
                      a.act_repeats, frozen=True)
        report["backbones"].append({"config": config, **row})
        say(f"{config}: train {row['samples_per_s']:.0f} samples/s; chunk p50 / p99 ms, eager -> frozen: " + ", ".join(
            f"{k} steps {row['act_ms'][k]['p50']:.1f} / {row['act_ms'][k]['p99']:.1f} -> {f['p50']:.1f} / "
            f"{f['p99']:.1f} ({f['eager_over_frozen_p50']:.2f}x)" for k, f in row["frozen_act_ms"].items()))
    flow = measure(build(a.configs[0], None, "flow", "cpu"), "fp32", False, "cpu", 256, [2], 3, a.act_repeats,
                   frozen=True)
    report["flow_2_steps"] = {"config": a.configs[0], **flow}
    f = flow["frozen_act_ms"]["2"]
    say(f"{a.configs[0]} flow, 2 steps: {flow['act_ms']['2']['p50']:.1f} / {flow['act_ms']['2']['p99']:.1f} ms eager "
        f"-> {f['p50']:.1f} / {f['p99']:.1f} frozen ({f['eager_over_frozen_p50']:.2f}x)")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as evaluations act
    try:
        for config in a.configs:
            r = floor(config, None, a.floor_repeats)
            report["floor"].append(r)
            say(f"{config}: one network call {r['call_ms']:.3f} ms eager, {r['frozen_call_ms']:.3f} ms frozen, its "
                f"{r['products']} products alone {r['products_hot_ms']:.3f} ms: frozen call "
                f"{r['frozen_call_over_products_hot']:.2f}x its products")
    finally:
        torch.set_num_threads(threads)
    if a.paper:
        paper = measure(build(a.paper, None, None, "cpu"), "fp32", False, "cpu", 256, [2, 10], 0,
                        max(5, a.act_repeats // 5), frozen=True)
        report["paper"] = {"config": a.paper, **paper}
        say(f"{a.paper}: chunk p50 ms eager -> frozen: " + ", ".join(
            f"{k} steps {paper['act_ms'][k]['p50']:.0f} -> {f['p50']:.0f} ({f['eager_over_frozen_p50']:.2f}x)"
            for k, f in paper["frozen_act_ms"].items()))
    torch.set_num_threads(1)
    try:
        split = episode_split(a.configs[0], a.seed, a.max_steps)
    finally:
        torch.set_num_threads(threads)
    report["episode"] = split
    u, r = split["udit"], split["robosuite"]
    say(f"a {u['steps']}-step failing Lift episode ({a.configs[0]}, frozen, traced in {split['trace_s']:.1f} s "
        f"before it): {u['episode_s']:.1f} s, policy {u['policy_s']:.1f} s, simulator {u['simulator_s']:.1f} s; "
        f"with robosuite's own substeps the simulator took {r['simulator_s']:.1f} s "
        f"({split['simulator_robosuite_over_udit']:.2f}x), outcomes "
        f"{'identical' if split['outcomes_identical'] else 'DIFFERENT'}")
    if a.out:
        a.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
