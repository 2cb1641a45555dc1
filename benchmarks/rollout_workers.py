"""Rollout wall time against the number of worker processes, and whether the outcomes agree.

Each worker count runs as a fresh ``udit eval`` process. Two times are reported: the rollouts
(``udit.sim.rollouts.roll_out``, worker start-up included: what the workers speed up) and the whole command
(plus Python, torch and checkpoint start-up, the same for any worker count). Speed-ups are against
the first worker count, measured in the same run.

    python benchmarks/rollout_workers.py --ckpt_path runs/udit_lift/version_0/checkpoints/last.ckpt
    python benchmarks/rollout_workers.py --ckpt_path last.ckpt --n_workers 1 2 4 --n_episodes 20
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed_eval(ckpt_path: str, n_workers: int, n_episodes: int, seed: int, max_steps: int) -> tuple[float, dict]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        command = [sys.executable, "-m", "udit.cli", "eval", "--ckpt_path", ckpt_path, "--n_workers", str(n_workers),
                   "--n_episodes", str(n_episodes), "--seed", str(seed), "--max_steps", str(max_steps),
                   "--device", "cpu", "--out", str(out)]
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        return time.perf_counter() - start, json.loads(out.read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt_path", required=True)
    p.add_argument("--n_workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--n_episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--max_steps", type=int, default=400)
    a = p.parse_args()

    rows, outcomes = [], []
    for n in a.n_workers:
        seconds, result = timed_eval(a.ckpt_path, n, a.n_episodes, a.seed, a.max_steps)
        outcomes.append([(e["seed"], e["success"], e["length"], e["return"]) for e in result["episodes"]])
        rows.append({"n_workers": n, "rollout_seconds": result["seconds"], "command_seconds": seconds,
                     "success_rate": result["success_rate"]})
    for row in rows:
        row["rollout_speedup"] = rows[0]["rollout_seconds"] / row["rollout_seconds"]
        row["command_speedup"] = rows[0]["command_seconds"] / row["command_seconds"]
        print(f"{row['n_workers']} workers: {a.n_episodes} episodes in {row['rollout_seconds']:5.1f} s "
              f"({row['rollout_speedup']:.2f}x); whole command {row['command_seconds']:5.1f} s "
              f"({row['command_speedup']:.2f}x); success {row['success_rate']:.2f}")
    same = all(o == outcomes[0] for o in outcomes)
    print(f"per-episode outcomes identical across worker counts: {same}")
    print(json.dumps({"rows": rows, "identical_outcomes": same}))


if __name__ == "__main__":
    main()
