"""What the sampled-action error costs against the validation it rides on, for a config's policy.

Builds the config's policy and data (``udit fit --config``'s parse, nothing trained), then times,
in this process: one validation pass (the denoising loss over every validation window, as
``validation_step`` computes it) and one sampled-action error (``--val_action.n_windows`` windows,
``--val_action.n_samples`` chunks each). Prints both, their ratio, and the share of validation
time the measurement costs at ``--val_action.every_n_validations``.

    python benchmarks/action_error_cost.py --config configs/udit.yaml --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from udit.training.cli import UditCLI
from udit.training.metrics import sampled_errors, window_indices


def seconds(works: list, repeats: int) -> list[float]:
    """The median seconds of each of ``works``, run in turn (a busy machine slows them alike)."""
    times: list[list[float]] = [[] for _ in works]
    for i in range(repeats + 1):
        for work, kept in zip(works, times, strict=True):
            start = time.perf_counter()
            work()
            if i:  # the first round warms up: first-call allocations
                kept.append(time.perf_counter() - start)
    return [statistics.median(t) for t in times]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="udit.yaml")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("overrides", nargs="*", help="more udit fit flags, e.g. --val_action.n_windows 8")
    args = p.parse_args()
    cli = UditCLI(["--config", args.config, "--wandb.mode", "disabled", *args.overrides], run=False)
    policy, dm = cli.model.to(args.device).eval(), cli.datamodule
    dm.setup("fit")
    policy.normalizer.fit(dm.stats())
    loader = dm.val_dataloader()
    callback = next(c for c in cli.trainer.callbacks if type(c).__name__ == "SampledActionError")

    @torch.inference_mode()
    def validation() -> None:
        for i, batch in enumerate(loader):
            policy.loss({"obs": {k: v.to(args.device) for k, v in batch["obs"].items()},
                         "action": batch["action"].to(args.device)},
                        torch.Generator(device=args.device).manual_seed(i))
        if args.device == "cuda":
            torch.cuda.synchronize()

    indices = window_indices(callback.n_windows, len(loader.dataset))

    @torch.inference_mode()
    def action_error() -> None:
        sampled_errors(policy, loader.dataset, indices, callback.samples(policy))
        if args.device == "cuda":
            torch.cuda.synchronize()

    val, err = seconds([validation, action_error], args.repeats)
    every = callback.every_n_validations
    print(f"{args.device}, {torch.get_num_threads()} threads: validation {val * 1000:.1f} ms over "
          f"{len(loader.dataset)} windows; sampled-action error {err * 1000:.1f} ms ({len(indices)} windows x "
          f"{callback.samples(policy)} samples x {policy.hparams.get('num_inference_steps', 1)} steps) = "
          f"{err / val:.2f} of one validation; every {every} validations: {err / val / max(every, 1):.1%} "
          "of validation time")


if __name__ == "__main__":
    main()
