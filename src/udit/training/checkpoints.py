"""Checkpoints: loading a udit checkpoint's policy, and evaluating it (``udit eval``)."""

from __future__ import annotations

import importlib
import json
import os
import pickle
from pathlib import Path
from typing import Any

import torch

from udit.errors import UditError
from udit.policy import DiffusionPolicy, Policy
from udit.sim.episode import VideoSpec
from udit.sim.evaluate import Evaluation, evaluate, write_video


def load_policy(ckpt_path: str | Path, device: str = "cpu") -> Policy:
    """The policy of a udit checkpoint, of whichever class trained it, in eval mode with its EMA weights."""
    path = Path(ckpt_path)
    if not path.is_file():
        raise UditError(f"--ckpt_path {path}: no such checkpoint")
    try:
        checkpoint = torch.load(path, map_location=device, weights_only=False)
        policy_class = policy_class_of(path, checkpoint)
        # The state dict holds the EMA weights: Lightning's WeightAveraging swaps them in when saving.
        hparams = {k: v for k, v in checkpoint["hyper_parameters"].items() if not k.startswith("_")}
        policy = policy_class(**hparams)
        policy.load_state_dict(checkpoint["state_dict"])
    except (RuntimeError, KeyError, EOFError, OSError, pickle.UnpicklingError, AttributeError) as e:
        raise UditError(f"{path}: not a udit checkpoint ({str(e).splitlines()[0]})") from None
    return policy.to(device).eval()


def policy_class_of(path: Path, checkpoint: dict[str, Any]) -> type[Policy]:
    """The Policy subclass a checkpoint was saved from (DiffusionPolicy for checkpoints before ACT existed)."""
    name = checkpoint.get("policy_class", "")
    module, _, cls = name.rpartition(".")
    policy_class = getattr(importlib.import_module(module), cls) if module else DiffusionPolicy
    if not (isinstance(policy_class, type) and issubclass(policy_class, Policy)):
        raise UditError(f"{path}: saved from {name}, which is not a udit Policy")
    return policy_class


def evaluate_checkpoint(
    ckpt_path: str, n_episodes: int, seed: int, max_steps: int | None, n_workers: int, device: str,
    out: str | None, n_videos: int, video_dir: str | None, video_camera: str, video_size: int,
) -> Evaluation:
    """``udit eval``: the checkpoint's policy over seeds ``seed .. seed + n_episodes - 1``; prints the
    result and writes it to ``out`` (never over an existing file) in the rollout callback's schema."""
    out_path = Path(out) if out else None
    if out_path is not None and out_path.exists():
        raise UditError(f"--out {out_path}: file exists; choose another path")
    policy = load_policy(ckpt_path, device)
    env_args = policy.hparams.get("env_args")
    if not env_args:
        raise UditError(f"{ckpt_path}: the checkpoint has no env_args to build its environment")
    seeds = [seed + i for i in range(n_episodes)]
    video = VideoSpec(tuple(seeds[:n_videos]), video_camera, video_size)
    result = evaluate(policy, env_args, seeds, max_steps, n_workers=n_workers, video=video, progress=True)
    ckpt = Path(ckpt_path)
    run_dir = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
    folder = Path(video_dir) if video_dir else run_dir / "videos"
    for e in result.episodes:
        if e.frames is not None:
            print(f"video: {write_video(folder / f'eval_{ckpt.stem}_seed{e.seed}.mp4', e.frames)}")
    print(f"success rate {result.success_rate:.3f} over {len(result.episodes)} episodes in {result.seconds:.1f} s "
          f"({ckpt_path})")
    if result.errors:
        print(f"{len(result.errors)} episodes crashed and count as failures: seeds {[e.seed for e in result.errors]}")
    if out_path is not None:
        write_json(out_path, {"ckpt_path": str(ckpt_path), "seed": seed, **result.to_dict()})
    return result


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON through a temporary file, so a kill never leaves a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)
