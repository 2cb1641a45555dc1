"""In-training rollout time on a quiet machine and beside a busy process, in one process.

A rollout is ``udit.sim.rollouts.roll_out`` of a checkpoint's policy, as the rollout callback runs
it. Each way of running it is timed quiet, then with a second process spinning on one core (a
trainer's data worker, another job), and the ratio is printed; the ways are: in this process on one
thread (udit's way), in this process on torch's default threads (udit's way before), N
environments in lockstep, and 1 or 2 worker processes. Run it on an otherwise idle machine.

    python benchmarks/rollout_load.py --ckpt_path runs/udit_lift/version_0/checkpoints/last.ckpt
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
from unittest import mock

import torch

import udit.sim.rollouts as rollouts
from udit.checkpoints import load_policy


@contextlib.contextmanager
def busy_core(on: bool):
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if on else None
    try:
        yield
    finally:
        if spinner:
            spinner.kill()
            spinner.wait()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt_path", required=True)
    p.add_argument("--n_episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--max_steps", type=int, default=None)
    p.add_argument("--n_envs", type=int, default=10)
    a = p.parse_args()

    policy = load_policy(a.ckpt_path)
    env_args = policy.hparams.env_args
    seeds = [a.seed + i for i in range(a.n_episodes)]
    default_threads = mock.patch.object(rollouts, "_one_thread", contextlib.nullcontext)
    ways = {
        "this process, one thread": ({}, contextlib.nullcontext()),
        f"this process, torch's {torch.get_num_threads()} threads": ({}, default_threads),
        f"{a.n_envs} environments in lockstep": ({"n_envs": a.n_envs}, contextlib.nullcontext()),
        "1 worker": ({"n_workers": 1}, contextlib.nullcontext()),
        "2 workers": ({"n_workers": 2}, contextlib.nullcontext()),
    }
    rollouts.roll_out(policy, env_args, seeds[:1], a.max_steps)  # warm: first env build, first calls
    rows = []
    for name, (kwargs, patch) in ways.items():
        seconds = {}
        for busy in (False, True):
            with patch, busy_core(busy):
                result = rollouts.roll_out(policy, env_args, seeds, a.max_steps, **kwargs)
            seconds["busy" if busy else "quiet"] = result.seconds
        row = {"way": name, **seconds, "busy_over_quiet": seconds["busy"] / seconds["quiet"],
               "success_rate": result.success_rate}
        rows.append(row)
        print(f"{name}: quiet {seconds['quiet']:.1f} s, busy {seconds['busy']:.1f} s "
              f"({row['busy_over_quiet']:.2f}x); success {result.success_rate:.2f}", flush=True)
    one = next(r for r in rows if r["way"] == "1 worker")["quiet"]
    two = next(r for r in rows if r["way"] == "2 workers")["quiet"]
    print(f"2 workers against 1, quiet: {one / two:.2f}x faster")
    print(json.dumps({"rows": rows, "two_workers_speedup": one / two}))


if __name__ == "__main__":
    main()
