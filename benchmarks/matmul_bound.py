"""How much of a batch-1 noise-network call is its matrix products, on this machine.

A sampling step at batch 1 multiplies a handful of tokens (U-DiT: 16, 8 and 4 per stage at
horizon 16) by every weight matrix of the network once. This script records each matrix product
of one network call (as a chunk's step runs it, with the step's conditioning precomputed) and
times each again on its own, on one thread: with its weights in cache (the same product
repeated), and with them fetched from memory (a new copy of the weights each time). The call's
time against those two sums says whether latency is per-operator overhead (sums far below the
call) or the products themselves (sums near it), and the GFLOP/s of these few-row products
against a 256-row product of the same weights says what the processor makes of them. Attention's
products (``F.scaled_dot_product_attention``) are not recorded, so they count as work around the
products; DP-U's convolutions are (a convolution is a product over its taps), its 256-row rate is its
largest linear layer's; "from memory" is fresh copies of the weights, 8 MB of them, which a large L3 may still hold.

    python benchmarks/matmul_bound.py                                   # configs/cpu: U-DiT, DiT, DP-U
    python benchmarks/matmul_bound.py --configs configs/cpu/udit.yaml --horizon 32
    python benchmarks/matmul_bound.py --runs 5                          # each ratio five times, and its median

The call is timed eagerly and frozen (:mod:`udit.frozen`, one ONNX Runtime graph, as udit eval and
udit serve act), each against the products alone.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from policy_speed import build
from torch.overrides import TorchFunctionMode

from udit.frozen import FrozenFunction

PRODUCTS = {F.linear, torch.matmul, torch.mm, torch.addmm, torch.bmm, torch.Tensor.__matmul__, torch.Tensor.matmul}
CONVOLUTIONS = {F.conv1d, F.conv_transpose1d}  # DP-U's products: a convolution is a matrix product over taps


class Recorder(TorchFunctionMode):
    """Keeps every matrix product called under it, with its arguments."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[Callable, tuple, dict]] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):  # noqa: ANN001 - torch's signature
        kwargs = kwargs or {}
        if func in PRODUCTS or func in CONVOLUTIONS:
            self.calls.append((func, args, kwargs))
        return func(*args, **kwargs)


def p50(fn: Callable[[], Any], repeats: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def flops(func: Callable, args: tuple) -> int:
    """Multiply-adds x 2 of one product (the weight is the last matrix argument)."""
    if func is F.conv1d:  # weight [out, in / groups, taps]: each output element sums in / groups x taps
        return 2 * func(*args).numel() * args[1].shape[1] * args[1].shape[2]
    if func is F.conv_transpose1d:  # weight [in, out / groups, taps]: each input element feeds out x taps
        return 2 * args[0].numel() * args[1].shape[1] * args[1].shape[2]
    a, b = (args[1], args[2]) if func is torch.addmm else (args[0], args[1])
    rows = a.numel() // a.shape[-1]
    out = b.shape[0] if func is F.linear else b.shape[-1]
    return 2 * rows * a.shape[-1] * out


def weight_index(func: Callable) -> int:
    return 2 if func is torch.addmm else 1


def measure(config: str, horizon: int | None, repeats: int) -> dict[str, Any]:
    policy = build(config, horizon, None, "cpu").eval()
    hp, net = policy.hparams, policy.noise_net
    obs = {k: torch.rand(1, hp.n_obs_steps, *s) for k, s in hp.obs_shapes.items()}
    with torch.inference_mode():
        cond = policy.condition(obs)
        x = torch.randn(1, hp.horizon, hp.action_dim)
        policy.sampler.set_timesteps(hp.num_inference_steps)
        t = policy.sampler.timesteps[:1]
        conditioning = policy.step_conditions(t, cond)[0]
        args = (x, t.expand(1), cond) + (() if conditioning is None else (conditioning,))
        call_s = p50(lambda: net(*args), repeats)
        # The same call frozen (udit.frozen, as udit eval and udit serve act): one ONNX Runtime graph.
        flat = (x, t.expand(1), cond, *(conditioning or []))
        frozen_net = FrozenFunction(net, lambda x, t, cond, *c: net(x, t, cond, list(c)) if c else net(x, t, cond))
        frozen_call_s = p50(lambda: frozen_net(*flat), repeats)
        # The whole chunk as acting runs it (normalisation, encoders, every sampling step), for scale.
        chunk_s = p50(lambda: policy.predict_action(obs), max(10, repeats // 5))
        with Recorder() as recorder:
            net(*args)
        hot = cold = 0.0
        total_flops = 0
        for func, a, kw in recorder.calls:
            i = weight_index(func)
            hot += p50(lambda func=func, a=a, kw=kw: func(*a, **kw), repeats)
            copies = [a[i].clone() for _ in range(max(2, (8 << 20) // max(1, a[i].numel() * 4)))]  # > L2

            def fresh(func=func, a=a, kw=kw, copies=copies, i=i, n=[0]) -> None:  # noqa: B006 - a counter
                n[0] = (n[0] + 1) % len(copies)
                func(*a[:i], copies[n[0]], *a[i + 1:], **kw)

            cold += p50(fresh, repeats)
            total_flops += flops(func, a)
        # The same weights at 256 rows: the rate these products could reach with rows enough.
        func, a, kw = max((c for c in recorder.calls if c[0] not in CONVOLUTIONS),
                          key=lambda c: c[1][weight_index(c[0])].numel())
        i = weight_index(func)
        wide = a[i - 1].new_empty(256, a[i - 1].shape[-1]).normal_()
        big = (a[:i - 1] + (wide,) + a[i:])
        big_s = p50(lambda: func(*big, **kw), max(10, repeats // 10))
    return {"config": config, "horizon": hp.horizon, "steps": hp.num_inference_steps, "chunk_ms": chunk_s * 1e3,
            "products": len(recorder.calls), "call_ms": call_s * 1e3, "frozen_call_ms": frozen_call_s * 1e3,
            "frozen_call_over_products_hot": frozen_call_s / hot,
            "products_hot_ms": hot * 1e3, "products_cold_ms": cold * 1e3,
            "gflops_per_s_hot": total_flops / hot / 1e9, "gflops_per_s_cold": total_flops / cold / 1e9,
            "gflops_per_s_256_rows": flops(func, big) / big_s / 1e9}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", nargs="+", default=["configs/cpu/udit.yaml", "configs/cpu/dit.yaml",
                                                    "configs/cpu/dp_unet.yaml"])
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--repeats", type=int, default=100)
    p.add_argument("--runs", type=int, default=1,
                   help="measure each config this many times and print each frozen / products ratio and their "
                        "median (the products' side moves most between runs)")
    a = p.parse_args()
    torch.set_num_threads(1)  # as evaluations act
    rows = []
    for c in a.configs:
        runs = sorted((measure(c, a.horizon, a.repeats) for _ in range(a.runs)),
                      key=lambda r: r["frozen_call_over_products_hot"])
        ratios = [r["frozen_call_over_products_hot"] for r in runs]
        if a.runs > 1:
            print(f"{c}: frozen / products over {a.runs} runs: {', '.join(f'{x:.2f}' for x in ratios)} "
                  f"(median {statistics.median(ratios):.2f}x)")
        rows.append(runs[len(runs) // 2])  # the median run
    for r in rows:
        print(f"{r['config']} (horizon {r['horizon']}): a {r['steps']}-step chunk {r['chunk_ms']:.2f} ms; one network "
              f"call {r['call_ms']:.2f} ms eager, {r['frozen_call_ms']:.2f} ms frozen "
              f"({r['frozen_call_over_products_hot']:.2f}x its products in cache); its {r['products']} matrix "
              f"products alone {r['products_hot_ms']:.2f} ms with weights in cache, {r['products_cold_ms']:.2f} ms "
              f"from memory ({r['gflops_per_s_hot']:.0f} / {r['gflops_per_s_cold']:.0f} GFLOP/s; the largest "
              f"weight at 256 rows: {r['gflops_per_s_256_rows']:.0f} GFLOP/s)")
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
