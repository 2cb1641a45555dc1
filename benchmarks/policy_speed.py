"""Training-step throughput and action latency of DiffusionPolicy, on any device.

Reports ratios against baselines measured in the same run: the full policy step (normaliser,
encoder, DDPM loss, AdamW) against the bare noise network's step, and each precision against fp32.

    python benchmarks/policy_speed.py                       # CPU, the default config's sizes
    python benchmarks/policy_speed.py --device cuda --precision fp32 bf16 --horizon 32 --width 256
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from udit.policy import DiffusionPolicy

OBS_SHAPES = {"object": [10], "robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2]}


def timed(fn, device: str, repeats: int, warmup: int = 3) -> float:
    """Median seconds per call."""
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
    return sorted(times)[len(times) // 2]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--precision", nargs="+", default=["fp32"], choices=["fp32", "bf16"])
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--depth", type=int, nargs="+", default=[1, 1, 1])
    p.add_argument("--block", default="adaln")
    p.add_argument("--repeats", type=int, default=10)
    a = p.parse_args()

    torch.manual_seed(0)
    policy = DiffusionPolicy(width=a.width, depth=a.depth, horizon=a.horizon, block=a.block,
                             obs_shapes=OBS_SHAPES).to(a.device)
    policy.normalizer.fit({k: {"min": -torch.ones(d[0]), "max": torch.ones(d[0])}
                           for k, d in {**OBS_SHAPES, "action": [7]}.items()})
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    B, To = a.batch_size, policy.hparams.n_obs_steps
    batch = {"obs": {k: torch.randn(B, To, *s, device=a.device) for k, s in OBS_SHAPES.items()},
             "action": torch.rand(B, a.horizon, 7, device=a.device) * 2 - 1}
    sample = torch.randn(B, a.horizon, 7, device=a.device)
    t = torch.randint(0, 100, (B,), device=a.device)
    cond = torch.randn(B, To, policy.obs_encoder.output_dim, device=a.device)
    obs1 = {k: v[:1] for k, v in batch["obs"].items()}

    results = {"device": a.device, "batch_size": B, "horizon": a.horizon, "width": a.width,
               "noise_net_params": sum(p.numel() for p in policy.noise_net.parameters())}
    if a.device == "cuda":
        results["gpu"] = torch.cuda.get_device_name()
    for precision in a.precision:
        bf16 = precision == "bf16"

        def autocast(enabled: bool = bf16) -> torch.autocast:
            return torch.autocast(a.device, dtype=torch.bfloat16, enabled=enabled)

        def policy_step() -> None:
            with autocast():
                loss = policy.loss(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        def net_step() -> None:
            with autocast():
                loss = (policy.noise_net(sample, t, cond) - sample).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        def act() -> None:
            with autocast():
                policy.predict_action(obs1)

        if a.device == "cuda":
            torch.cuda.reset_peak_memory_stats()
        step = timed(policy_step, a.device, a.repeats)
        net = timed(net_step, a.device, a.repeats)
        latency = timed(act, a.device, a.repeats)
        results[precision] = {
            "policy_step_s": step, "noise_net_step_s": net, "policy_over_net": step / net,
            "samples_per_s": B / step, "predict_action_ms": latency * 1000,
        }
        if a.device == "cuda":
            results[precision]["peak_memory_mb"] = torch.cuda.max_memory_allocated() / 2**20
    if "fp32" in results and "bf16" in results:
        results["bf16_speedup"] = results["fp32"]["policy_step_s"] / results["bf16"]["policy_step_s"]
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
