"""Wall time of seeded rollouts against the number of worker processes, and whether outcomes agree.

The ratio is against the first worker count, measured in the same run; pool start-up is included,
because ``udit eval`` and the rollout callback pay it too.

    python benchmarks/rollout_workers.py --ckpt_path runs/udit_lift/version_0/checkpoints/last.ckpt
    python benchmarks/rollout_workers.py --ckpt_path last.ckpt --n_workers 1 2 4 --n_episodes 20
"""

from __future__ import annotations

import argparse
import json
import time

from udit.cli import load_policy
from udit.sim.rollout import run_episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt_path", required=True)
    p.add_argument("--n_workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--n_episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--max_steps", type=int, default=400)
    a = p.parse_args()

    policy = load_policy(a.ckpt_path)
    seeds = [a.seed + i for i in range(a.n_episodes)]
    rows, outcomes = [], []
    for n in a.n_workers:
        start = time.perf_counter()
        episodes = run_episodes(policy, policy.hparams.env_args, seeds, a.max_steps, n_workers=n)
        seconds = time.perf_counter() - start
        outcomes.append([(e.seed, e.success, e.length, e.episode_return) for e in episodes])
        rows.append({"n_workers": n, "seconds": seconds, "success_rate": sum(e.success for e in episodes) / len(seeds)})
    for row in rows:
        row["speedup"] = rows[0]["seconds"] / row["seconds"]
        print(f"{row['n_workers']} workers: {row['seconds']:6.1f} s for {a.n_episodes} episodes "
              f"({row['speedup']:.2f}x), success {row['success_rate']:.2f}")
    same = all(o == outcomes[0] for o in outcomes)
    print(f"per-episode outcomes identical across worker counts: {same}")
    print(json.dumps({"rows": rows, "identical_outcomes": same}))


if __name__ == "__main__":
    main()
