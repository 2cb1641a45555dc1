"""Training throughput and action latency of udit's policies, side by side, on any device.

Each config's policy is built from its ``model`` section (through udit's own parser, so every
base and default applies) with Lift's observation shapes (cameras: 84 x 84 x 3), and measured in
this one process: a full training step (normaliser, encoder, objective, AdamW) in samples/s, and
the latency of one batch-1 action chunk at each number of sampling steps (p50 and p99). Ratios
are against the first config, against fp32 and against eager mode, all from this run.
On the CPU, acting runs on one thread, as udit's evaluations do; training on all of them.

    python benchmarks/policy_speed.py                                   # configs/cpu: U-DiT, DP-U, DiT
    python benchmarks/policy_speed.py --configs configs/cpu/udit.yaml --steps 1 2 4 8 16 --compile
    python benchmarks/policy_speed.py --frozen --steps 1 2 4 10   # eager against frozen acting (udit eval's)
    python benchmarks/policy_speed.py --gpu        # the GPU script: paper sizes, fp32 and bf16, in minutes
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from udit.policy import DiffusionPolicy, Policy, policy_classes
from udit.training.cli import UditCLI

ROOT = Path(__file__).resolve().parents[1]
LOWDIM = {"object": [10], "robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2]}
CPU_CONFIGS = ["configs/cpu/udit.yaml", "configs/cpu/dp_unet.yaml", "configs/cpu/dit.yaml"]
GPU_CONFIGS = ["configs/paper/udit.yaml", "configs/paper/dit.yaml", "configs/paper/dp_unet_93m.yaml"]


def build(config: str, horizon: int | None, objective: str | None, device: str) -> Policy:
    """The policy a config trains, with Lift's observation shapes; ``horizon`` and ``objective`` override."""
    flags = ["--config", str(ROOT / config)]
    if horizon:
        flags += ["--model.horizon", str(horizon)]
    if objective:
        flags += ["--model.objective", objective, "--model.sampler", "euler" if objective == "flow" else "ddim"]
    cli = UditCLI(flags, run=False, instantiate=False)
    model, keys = cli.config.model, cli.config.data.obs_keys
    shapes = {k: [84, 84, 3] if k.endswith("_image") else LOWDIM[k] for k in keys}
    torch.manual_seed(0)
    policy = policy_classes()[model.class_path](**{**model.init_args.as_dict(), "obs_shapes": shapes})
    policy.normalizer.fit({k: {"min": -torch.ones(d[0]), "max": torch.ones(d[0])}
                           for k, d in {**shapes, "action": [policy.hparams.action_dim]}.items() if len(d) == 1})
    return policy.to(device)


def percentiles(fn: Callable[[], Any], device: str, repeats: int, warmup: int = 3) -> tuple[float, float]:
    """p50 and p99 seconds per call."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2], times[min(len(times) - 1, round(0.99 * (len(times) - 1)))]


def interleaved(fns: dict[str, Callable[[], Any]], repeats: int, warmup: int = 3) -> dict[str, tuple[float, float]]:
    """p50 and p99 seconds per call of each function, called in turn, so that a machine whose load
    moves (this CPU's does by 30%) moves every one of them alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    out = {}
    for name, t in times.items():
        t.sort()
        out[name] = (t[len(t) // 2], t[min(len(t) - 1, round(0.99 * (len(t) - 1)))])
    return out


def measure(policy: Policy, precision: str, compiled: bool, device: str, batch_size: int, steps: list[int],
            train_repeats: int, act_repeats: int, frozen: bool = False) -> dict[str, Any]:
    hp = policy.hparams
    B, To = batch_size, hp.n_obs_steps
    shapes = hp.obs_shapes

    def obs(n: int) -> dict[str, torch.Tensor]:
        return {k: (torch.randint(0, 255, (n, To, *s), dtype=torch.uint8) if len(s) == 3
                    else torch.rand(n, To, *s) * 2 - 1).to(device) for k, s in shapes.items()}

    batch = {"obs": obs(B), "action": (torch.rand(B, hp.horizon, hp.action_dim) * 2 - 1).to(device)}
    window = obs(1)
    diffusion = isinstance(policy, DiffusionPolicy)
    eager = policy.noise_net if diffusion else policy.transformer
    if diffusion:
        policy.hparams.compile = compiled  # --model.compile
    elif compiled:
        policy.transformer = torch.compile(eager)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    autocast = torch.autocast(device, dtype=torch.bfloat16, enabled=precision == "bf16")

    def train_step() -> None:
        with autocast:
            loss = policy.loss(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    policy.train()
    # train_repeats 0: acting alone (a paper-size training step on a CPU takes the better part of a minute)
    step_s = percentiles(train_step, device, train_repeats)[0] if train_repeats else None
    row: dict[str, Any] = {"samples_per_s": B / step_s if step_s else None, "act_ms": {}}
    policy.eval()
    threads = torch.get_num_threads()
    if device == "cpu":
        torch.set_num_threads(1)
    try:
        for k in steps if isinstance(policy, DiffusionPolicy) else [None]:
            if k is not None:
                policy.set_sampling(num_inference_steps=k)

            def act() -> None:
                with autocast:
                    policy.predict_action(window)

            key = str(k or "one pass")
            if frozen:  # eager and frozen acting, call by call, in this one thread
                begin = time.perf_counter()
                policy.set_acting("frozen").prepare_acting(1)
                trace_s = time.perf_counter() - begin
                graph = policy._frozen  # one traced graph, swapped in and out rather than traced again

                def eager_act() -> None:
                    policy._frozen = None
                    act()

                def frozen_act(graph: Any = graph) -> None:
                    policy._frozen = graph
                    act()

                both = interleaved({"eager": eager_act, "frozen": frozen_act}, act_repeats)
                policy.set_acting("eager")
                (p50, p99), (f50, f99) = both["eager"], both["frozen"]
                row.setdefault("frozen_act_ms", {})[key] = {"p50": f50 * 1000, "p99": f99 * 1000,
                                                            "eager_over_frozen_p50": p50 / f50, "trace_s": trace_s}
            else:
                p50, p99 = percentiles(act, device, act_repeats)
            row["act_ms"][key] = {"p50": p50 * 1000, "p99": p99 * 1000}
    finally:
        torch.set_num_threads(threads)
        if not diffusion:
            policy.transformer = eager
    if device == "cuda":
        row["peak_memory_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", nargs="+", default=None, help="udit configs to compare (default: configs/cpu's)")
    p.add_argument("--gpu", action="store_true",
                   help="the GPU script: configs/paper's U-DiT, DiT and 93M DP-U, fp32 and bf16, steps 2 and 10")
    p.add_argument("--device", default=None, help="default: cuda with --gpu, else cpu")
    p.add_argument("--precision", nargs="+", default=None, choices=["fp32", "bf16"])
    p.add_argument("--compile", action="store_true", help="also measure torch.compile'd networks")
    p.add_argument("--frozen", action="store_true",
                   help="also measure frozen acting (udit eval's and udit serve's), interleaved with eager")
    p.add_argument("--steps", type=int, nargs="+", default=None, help="sampling steps per chunk (default 2 10)")
    p.add_argument("--objective", choices=["epsilon", "flow"], help="override the configs' objective")
    p.add_argument("--horizon", type=int, default=None, help="override the configs' horizon")
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--train_repeats", type=int, default=10)
    p.add_argument("--act_repeats", type=int, default=50)
    a = p.parse_args()
    configs = a.configs or (GPU_CONFIGS if a.gpu else CPU_CONFIGS)
    device = a.device or ("cuda" if a.gpu else "cpu")
    precisions = a.precision or (["fp32", "bf16"] if a.gpu else ["fp32"])
    steps = a.steps or [2, 10]
    modes = [False, True] if a.compile else [False]

    results: list[dict[str, Any]] = []
    for config in configs:
        policy = build(config, a.horizon, a.objective, device)
        hp = policy.hparams
        for precision in precisions:
            for compiled in modes:
                row = measure(policy, precision, compiled, device, a.batch_size, steps, a.train_repeats,
                              a.act_repeats, frozen=a.frozen and device == "cpu" and not compiled)
                row.update(config=config, precision=precision, compiled=compiled, horizon=hp.horizon,
                           objective=hp.get("objective"), params=sum(q.numel() for q in policy.parameters()))
                results.append(row)
                acts = ", ".join(f"{k}: {v['p50']:.1f} / {v['p99']:.1f}" for k, v in row["act_ms"].items())
                if "frozen_act_ms" in row:
                    acts += "; frozen " + ", ".join(f"{k}: {v['p50']:.1f} / {v['p99']:.1f} "
                                                    f"({v['eager_over_frozen_p50']:.1f}x)"
                                                    for k, v in row["frozen_act_ms"].items())
                print(f"{config} {precision}{' compiled' if compiled else ''}: {row['params'] / 1e6:.2f}M params, "
                      f"train {row['samples_per_s']:.0f} samples/s; act p50 / p99 ms by steps {acts}", flush=True)
    base = results[0]
    for row in results:
        same = next(r for r in results if r["config"] == row["config"] and r["precision"] == "fp32"
                    and not r["compiled"]) if "fp32" in precisions else row
        row["train_vs_first"] = row["samples_per_s"] / base["samples_per_s"]
        row["train_vs_fp32_eager"] = row["samples_per_s"] / same["samples_per_s"]
    summary = {"device": device, "gpu": torch.cuda.get_device_name() if device == "cuda" else None,
               "threads": torch.get_num_threads(), "batch_size": a.batch_size, "rows": results}
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
