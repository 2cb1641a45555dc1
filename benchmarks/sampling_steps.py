"""Success and action latency against the number of sampling steps, for trained checkpoints.

Each checkpoint is evaluated at each step count on the same seeded episodes (``udit eval``'s
path, with its ``--num_inference_steps`` override), and its batch-1 action latency (one thread,
as evaluations act) is measured in this process. Writes ``<out>.csv``, ``<out>.md`` and
``<out>.png`` (success and latency against steps).

    python benchmarks/sampling_steps.py --ckpt flow=runs/flow/version_0/checkpoints/last.ckpt \\
        --ckpt epsilon=runs/eps/version_0/checkpoints/last.ckpt \\
        --ckpt epsilon-trailing=runs/eps/version_0/checkpoints/last.ckpt,timestep_spacing=trailing \\
        --steps 1 2 4 8 16 --out docs/sampling_steps

A checkpoint's ``,key=value`` suffixes (``sampler``, ``timestep_spacing``) change its sampling as
``udit eval``'s flags of those names do.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import torch

from udit.checkpoints import load_policy
from udit.sim.rollouts import roll_out


def latency_ms(policy, repeats: int = 200) -> tuple[float, float]:
    """p50 and p99 milliseconds of one batch-1 action chunk, on one thread."""
    window = {k: torch.rand(1, policy.hparams.n_obs_steps, *s) for k, s in policy.hparams.obs_shapes.items()}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(5):
            policy.predict_action(window)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            policy.predict_action(window)
            times.append((time.perf_counter() - start) * 1000)
    finally:
        torch.set_num_threads(threads)
    times.sort()
    return times[len(times) // 2], times[round(0.99 * (len(times) - 1))]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", action="append", required=True, metavar="NAME=PATH[,key=value...]",
                   help="a labelled checkpoint, with optional sampler= and timestep_spacing= overrides")
    p.add_argument("--steps", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    p.add_argument("--n_episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--n_envs", type=int, default=10, help="environments in lockstep")
    p.add_argument("--out", required=True, help="path prefix of the .csv, .md and .png written")
    a = p.parse_args()

    rows = []
    seeds = [a.seed + i for i in range(a.n_episodes)]
    for item in a.ckpt:
        name, _, spec = item.partition("=")
        path, *options = spec.split(",")
        sampling = dict(option.split("=", 1) for option in options)
        unknown = set(sampling) - {"sampler", "timestep_spacing"}
        if unknown:
            p.error(f"--ckpt {item}: unknown option(s) {', '.join(sorted(unknown))}; "
                    "expected sampler, timestep_spacing")
        policy = load_policy(path).set_sampling(**sampling)
        latencies = {}
        for k in a.steps:  # all before the evaluations, whose environments fill the memory and caches
            latencies[k] = latency_ms(policy.set_sampling(num_inference_steps=k))
        for k in a.steps:
            policy.set_sampling(num_inference_steps=k)
            p50, p99 = latencies[k]
            result = roll_out(policy, policy.hparams.env_args, seeds, n_envs=a.n_envs)
            spacing = getattr(policy.sampler, "config", {}).get("timestep_spacing", "")
            row = {"policy": name, "objective": policy.hparams.objective, "sampler": policy.hparams.sampler,
                   "timestep_spacing": spacing, "steps": k, "success_rate": result.success_rate,
                   "n_episodes": len(result.episodes),
                   "act_p50_ms": round(p50, 2), "act_p99_ms": round(p99, 2), "eval_seconds": round(result.seconds, 1),
                   "ckpt": path}
            rows.append(row)
            print(f"{name} {row['sampler']} {k} steps: success {row['success_rate']:.2f} over "
                  f"{row['n_episodes']} episodes, act p50 {p50:.1f} ms, p99 {p99:.1f} ms", flush=True)

    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    names = list(dict.fromkeys(r["policy"] for r in rows))
    lines = ["| steps | " + " | ".join(f"{n}: success | {n}: act p50 ms" for n in names) + " |",
             "|---:|" + "---:|---:|" * len(names)]
    for k in a.steps:
        cells = []
        for n in names:
            r = next(r for r in rows if r["policy"] == n and r["steps"] == k)
            cells += [f"{r['success_rate']:.2f}", f"{r['act_p50_ms']:.1f}"]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    note = (f"\n{a.n_episodes} episodes per cell (seeds {seeds[0]}-{seeds[-1]}); latency: one batch-1 action chunk "
            "on one CPU thread, median of 200.\n")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n" + note)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.5))
    for n in names:
        mine = [r for r in rows if r["policy"] == n]
        left.plot([r["steps"] for r in mine], [r["success_rate"] for r in mine], marker="o", label=n)
        right.plot([r["steps"] for r in mine], [r["act_p50_ms"] for r in mine], marker="o", label=n)
    for ax, label in ((left, "success rate"), (right, "act latency p50 (ms)")):
        ax.set_xscale("log", base=2)
        ax.set_xticks(a.steps, [str(k) for k in a.steps])
        ax.set_xlabel("sampling steps per chunk")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    left.set_ylim(-0.02, 1.02)
    left.legend()
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    print(out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
