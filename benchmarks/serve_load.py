"""udit serve under load: N concurrent PolicyClients, each sending M observation windows to one
server on loopback, with every reply's latency. A small U-DiT (width 16, one sampling step) keeps the
policy's own arithmetic small, so the numbers are the server's and the protocol's; the tests check
that each reply is its client's own chunk (tests/test_serve.py), this measures how fast.

    python benchmarks/serve_load.py                      # 8 clients x 500 requests
    python benchmarks/serve_load.py --clients 32 --requests 200
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np
import torch

from udit.policy import DiffusionPolicy
from udit.serve.client import PolicyClient
from udit.serve.server import PolicyServer

OBS = {"object": [10], "robot0_eef_pos": [3]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--clients", type=int, default=8)
    p.add_argument("--requests", type=int, default=500, help="per client")
    a = p.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    policy = DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, num_inference_steps=1).eval()
    dims = {k: r.scale.numel() for k, r in policy.normalizer.ranges.items()}
    policy.normalizer.fit({k: {"min": -torch.ones(d), "max": torch.ones(d)} for k, d in dims.items()})
    latency: list[float] = []
    errors: list[BaseException] = []

    def client(c: int, url: str) -> None:
        rng = np.random.default_rng(c)
        try:
            with PolicyClient(url) as policy_client:
                policy_client.reset(seed=c)
                for _ in range(a.requests):
                    window = {k: rng.normal(size=(2, *s)).astype(np.float32) for k, s in OBS.items()}
                    start = time.perf_counter()
                    policy_client.predict(window)
                    latency.append(time.perf_counter() - start)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    server = PolicyServer(policy, port=0)
    stop = threading.Event()
    serving = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    serving.start()
    try:
        start = time.perf_counter()
        threads = [threading.Thread(target=client, args=(c, server.url)) for c in range(a.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        seconds = time.perf_counter() - start
    finally:
        stop.set()
        serving.join()
        server.close()
    if errors:
        raise SystemExit(f"a client failed: {errors[0]!r}")
    p50, p99 = np.percentile(np.array(latency) * 1e3, [50, 99])
    print(f"{a.clients} clients x {a.requests} requests in {seconds:.1f} s ({len(latency) / seconds:.0f} replies/s): "
          f"p50 {p50:.2f} ms, p99 {p99:.2f} ms")


if __name__ == "__main__":
    main()
