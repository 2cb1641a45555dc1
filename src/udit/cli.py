"""The ``udit`` command: LightningCLI's fit / validate / test, plus collect, eval and params."""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import re
import sys
import time
from pathlib import Path
from typing import Any, Literal

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.loggers import WandbLogger
from lightning.pytorch.plugins.io import CheckpointIO
from lightning.pytorch.utilities import rank_zero_warn

from udit import registry
from udit.data.robomimic import RobomimicDataModule
from udit.ema import EMA
from udit.errors import UditError
from udit.policy import DiffusionPolicy, Policy
from udit.runs import AtomicCheckpointIO, latest_run_dir, new_run_dir, wandb_logger, wandb_mode
from udit.sim.callback import RolloutCallback

TRAINER_DEFAULTS = {
    "max_steps": 2000,
    "default_root_dir": "runs/udit_lift",
    "check_val_every_n_epoch": 10,
    "log_every_n_steps": 10,
    "num_sanity_val_steps": 0,
}
CHECKPOINT_DEFAULTS = {
    "checkpoint.filename": "epoch{epoch:04d}-step{step:06d}",
    "checkpoint.auto_insert_metric_name": False,
    "checkpoint.every_n_epochs": 5,
    "checkpoint.save_on_train_epoch_end": True,  # on schedule, whether or not validation ran
    "checkpoint.save_top_k": 1,
    "checkpoint.save_last": True,  # a copy, not a link: a link dangles while its target is replaced
}
# Which registry kind each model flag chooses from, for one-line errors that list the choices.
MODEL_CHOICES = {"backbone": "backbone", "block": "block", "mask": "mask", "decoder": "decoder",
                 "obs_encoder": "obs_encoder", "sampler": "scheduler"}


class UditParser(LightningArgumentParser):
    """LightningCLI's parser, but a bad flag is reported in one line, without usage or traceback."""

    def error(self, message: str, ex: Exception | None = None) -> None:
        if not self.exit_on_error:
            super().error(message, ex)
        sys.stderr.write(f"udit: error: {_one_line(message)}\n")
        raise SystemExit(2)


def _one_line(message: str) -> str:
    # Flat (`model.block`) or, through the subclass union, nested under `Parser key "model"`.
    key = re.search(r'key "(?:\w+\.)?model\.(?:init_args\.)?(\w+)"', message)
    if key is None and 'key "model"' in message:
        key = re.search(r'Parser key "(\w+)":\s+Expected a typing.Literal', message)
    if key and key.group(1) in MODEL_CHOICES:
        kind = MODEL_CHOICES[key.group(1)]
        got = re.search(r"Got value: (\S+)", message)
        value = f" {got.group(1)!r}" if got else ""
        choices = ", ".join(registry.names(kind))
        return f"--model.{key.group(1)}:{value} is not a registered {kind}; choose from {choices}"
    return " ".join(message.split())


class UditCLI(LightningCLI):
    """LightningCLI over the policies and RobomimicDataModule, with EMA, rollouts and run directories.

    The model is any :class:`~udit.policy.Policy`, DiffusionPolicy by default; ``--model ACTPolicy``
    switches class and keeps every argument the new class shares with the old one.
    """

    def __init__(self, args: list[str] | None = None, run: bool = True) -> None:
        super().__init__(
            Policy, RobomimicDataModule, subclass_mode_model=True, parser_class=UditParser,
            trainer_defaults=TRAINER_DEFAULTS, save_config_kwargs={"overwrite": True}, seed_everything_default=0,
            auto_configure_optimizers=False, args=args, run=run,
        )

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        # A flat `model:` section (no class_path) configures the default class.
        parser.set_defaults({"model": {"class_path": f"{DiffusionPolicy.__module__}.{DiffusionPolicy.__name__}"}})
        parser.add_lightning_class_args(EMA, "ema")
        parser.add_lightning_class_args(RolloutCallback, "rollout")
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults(CHECKPOINT_DEFAULTS)
        parser.add_argument("--wandb.mode", type=Literal["auto", "online", "offline", "disabled"], default="auto",
                            help="auto: online when logged in and reachable, else offline")
        parser.add_argument("--wandb.project", type=str, default="udit")
        parser.add_argument("--wandb.name", type=str | None, default=None)
        for key in ("horizon", "n_obs_steps", "n_action_steps"):
            parser.link_arguments(f"model.init_args.{key}", f"data.{key}")
        parser.link_arguments("data.action_space", "model.init_args.action_space")
        for key in ("action_dim", "obs_shapes", "env_args"):
            parser.link_arguments(f"data.{key}", f"model.init_args.{key}", apply_on="instantiate")

    def before_instantiate_classes(self) -> None:
        if self.subcommand != "fit":
            return
        config = self.config.fit
        self.run_dir = self._resolve_run_dir(config)
        config.trainer.default_root_dir = str(self.run_dir)
        config.checkpoint.dirpath = str(self.run_dir / "checkpoints")

    def _resolve_run_dir(self, config: Any) -> Path:
        root = Path(config.trainer.default_root_dir)
        # A DDP worker process joins the run that its launcher made.
        joined = os.environ.get("UDIT_RUN_DIR") if os.environ.get("LOCAL_RANK", "0") != "0" else None
        ckpt = config.ckpt_path
        if ckpt == "last":
            run = Path(joined) if joined else latest_run_dir(root)
            last = run / "checkpoints" / "last.ckpt" if run is not None else None
            if last is None or not last.is_file():
                rank_zero_warn(f"--ckpt_path last: no {root}/*/checkpoints/last.ckpt yet, training from scratch")
                config.ckpt_path = None
            else:
                config.ckpt_path = str(last)
        elif ckpt and not Path(ckpt).is_file():
            raise UditError(f"--ckpt_path {ckpt}: no such checkpoint")
        if joined:
            return Path(joined)
        ckpt = config.ckpt_path
        if ckpt and Path(ckpt).parent.name == "checkpoints":
            run = Path(ckpt).parent.parent
        else:
            run = new_run_dir(root)
        os.environ["UDIT_RUN_DIR"] = str(run)
        return run

    def after_fit(self) -> None:
        # Close the wandb run, so a later fit in the same process (a notebook) starts its own.
        for logger in self.trainer.loggers:
            if isinstance(logger, WandbLogger) and logger._experiment is not None:
                logger.experiment.finish()

    def instantiate_trainer(self, **kwargs: Any) -> Any:
        config = self._get(self.config_init, "trainer", default={})
        plugins = config.get("plugins") or []
        plugins = list(plugins) if isinstance(plugins, list) else [plugins]
        if not any(isinstance(p, CheckpointIO) for p in plugins):
            plugins.append(AtomicCheckpointIO())
        kwargs["plugins"] = plugins
        if config.get("logger") in (None, True):
            if self.subcommand == "fit":
                wandb = self._get(self.config, "wandb")
                mode = wandb_mode(wandb.mode)
                kwargs["logger"] = wandb_logger(self.run_dir, wandb.project, wandb.name, mode,
                                                resume=bool(self.config.fit.ckpt_path))
            else:
                kwargs["logger"] = False
        return super().instantiate_trainer(**kwargs)


# ---- tools outside LightningCLI -------------------------------------------------------------------


def collect_main(argv: list[str]) -> None:
    """udit collect: scripted demonstrations in robosuite, written in the robomimic layout."""
    from udit.data.collect import collect

    p = argparse.ArgumentParser(prog="udit collect", description=collect_main.__doc__)
    p.add_argument("--task", default="Lift", help="Lift, PickPlaceCan, NutAssemblySquare, Stack or Door")
    p.add_argument("--n_episodes", type=int, default=100)
    p.add_argument("--out", required=True, help="output .hdf5 (never overwritten unless --overwrite)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed; episode i uses seed + i")
    p.add_argument("--max_steps", type=int, default=400)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--cameras", nargs="+", default=None, metavar="CAMERA",
                   help="also record obs/<camera>_image, e.g. --cameras agentview robot0_eye_in_hand")
    p.add_argument("--image_size", type=int, default=84, help="camera image height and width in pixels")
    a = p.parse_args(argv)
    report = collect(a.task, a.n_episodes, a.out, seed=a.seed, max_steps=a.max_steps, overwrite=a.overwrite,
                     cameras=a.cameras, image_size=a.image_size)
    print(f"kept {report['n_kept']}/{report['n_attempted']} episodes (expert success rate "
          f"{report['success_rate']:.2f}, mean length {report['mean_length']:.0f}) -> {report['path']}")


def eval_main(argv: list[str]) -> None:
    """udit eval: success rate of a checkpoint over seeded robosuite episodes."""
    import torch

    from udit.sim.rollout import VideoSpec, run_episodes, write_video

    p = argparse.ArgumentParser(prog="udit eval", description=eval_main.__doc__)
    p.add_argument("--ckpt_path", required=True)
    p.add_argument("--n_episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=100000, help="episode i starts from seed + i")
    p.add_argument("--max_steps", type=int, default=400)
    p.add_argument("--n_workers", type=int, default=0,
                   help="0: run episodes in this process; N: in N single-threaded worker processes")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--out", help="write a JSON result here (an existing file is never overwritten)")
    p.add_argument("--video", type=int, default=0, metavar="N",
                   help="film the first N episodes as mp4 files in --video_dir")
    p.add_argument("--video_dir", help="default: videos/ in the checkpoint's run directory")
    p.add_argument("--video_camera", default="agentview")
    p.add_argument("--video_size", type=int, default=128, help="frame height and width in pixels")
    a = p.parse_args(argv)
    out = Path(a.out) if a.out else None
    if out is not None and out.exists():
        raise UditError(f"--out {out}: file exists; choose another path")
    policy = load_policy(a.ckpt_path, a.device)
    if not policy.hparams.get("env_args"):
        raise UditError(f"{a.ckpt_path}: the checkpoint has no env_args to build its environment")
    seeds = [a.seed + i for i in range(a.n_episodes)]
    video = VideoSpec(tuple(seeds[: a.video]), a.video_camera, a.video_size)
    start = time.perf_counter()
    episodes = run_episodes(policy, policy.hparams.env_args, seeds, a.max_steps, progress=True, n_workers=a.n_workers,
                            video=video)
    seconds = time.perf_counter() - start  # the rollouts, worker start-up included
    ckpt = Path(a.ckpt_path)
    run_dir = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
    video_dir = Path(a.video_dir) if a.video_dir else run_dir / "videos"
    for e in episodes:
        if e.frames is not None:
            print(f"video: {write_video(video_dir / f'eval_{ckpt.stem}_seed{e.seed}.mp4', e.frames)}")
    rate = sum(e.success for e in episodes) / max(1, len(episodes))
    print(f"success rate {rate:.3f} over {len(episodes)} episodes in {seconds:.1f} s ({a.ckpt_path})")
    crashed = [e.seed for e in episodes if e.error]
    if crashed:
        print(f"{len(crashed)} episodes crashed and count as failures: seeds {crashed}")
    if out is not None:
        result = {"ckpt_path": str(a.ckpt_path), "success_rate": rate, "n_episodes": len(episodes),
                  "seed": a.seed, "max_steps": a.max_steps, "n_workers": a.n_workers, "seconds": seconds,
                  "episodes": [e.to_dict() for e in episodes]}
        _write_json(out, result)


def load_policy(ckpt_path: str | Path, device: str = "cpu") -> Policy:
    """The policy of a udit checkpoint, of whichever class trained it (a one-line error if it is not one)."""
    path = Path(ckpt_path)
    if not path.is_file():
        raise UditError(f"--ckpt_path {path}: no such checkpoint")
    try:
        policy_class = policy_class_of(path)
        policy = policy_class.load_from_checkpoint(path, map_location=device)
    except (RuntimeError, KeyError, EOFError, OSError, pickle.UnpicklingError) as e:
        raise UditError(f"{path}: not a udit checkpoint ({str(e).splitlines()[0]})") from None
    return policy.eval()


def policy_class_of(path: Path) -> type[Policy]:
    """The Policy subclass a checkpoint was saved from (DiffusionPolicy for checkpoints before ACT existed)."""
    import importlib

    import torch

    name = torch.load(path, map_location="cpu", weights_only=False).get("policy_class", "")
    module, _, cls = name.rpartition(".")
    policy_class = getattr(importlib.import_module(module), cls) if module else DiffusionPolicy
    if not (isinstance(policy_class, type) and issubclass(policy_class, Policy)):
        raise UditError(f"{path}: saved from {name}, which is not a udit Policy")
    return policy_class


def params_main(argv: list[str]) -> None:
    """udit params: parameter counts per component and inference FLOPs for a config (same flags as udit fit)."""
    import warnings

    as_json = "--json" in argv
    argv = [a for a in argv if a != "--json"]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
        logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # the Trainer's device banner
        cli = UditCLI(args=argv, run=False)
    counts = {name: sum(p.numel() for p in module.parameters()) for name, module in cli.model.named_children()}
    counts = {k: v for k, v in counts.items() if v}
    counts["total"] = sum(p.numel() for p in cli.model.parameters())
    flops = inference_flops(cli.model)
    if as_json:
        print(json.dumps({"params": counts, "flops": flops}))
        return
    width = max(len(k) for k in counts)
    for name, n in counts.items():
        print(f"{name:<{width}}  {n:>12,d}  ({n / 1e6:.2f}M)")
    if "noise_net" in flops:
        print(f"FLOPs, one noise prediction (batch 1): {flops['noise_net'] / 1e9:.3f} G")
    print(f"FLOPs, one action chunk (batch 1, encoder included): {flops['per_chunk'] / 1e9:.3f} G")


def inference_flops(policy: Policy) -> dict[str, int]:
    """Forward FLOPs (a multiply-add is 2) at batch 1: one sampled action chunk, encoder included, and for
    diffusion policies one noise prediction (the chunk costs ``num_inference_steps`` of those)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    hp = policy.hparams
    obs = {k: torch.zeros(1, hp.n_obs_steps, *s) for k, s in (hp.obs_shapes or {}).items()}
    was_training = policy.training
    policy.eval()
    flops = {}
    with torch.no_grad():
        with FlopCounterMode(display=False) as encoder:
            cond = policy.obs_encoder(obs)
        with FlopCounterMode(display=False) as chunk:
            policy.chunk(cond)
        flops["per_chunk"] = encoder.get_total_flops() + chunk.get_total_flops()
        if isinstance(policy, DiffusionPolicy):
            with FlopCounterMode(display=False) as net:
                policy.noise_net(torch.zeros(1, hp.horizon, hp.action_dim), torch.zeros(1, dtype=torch.long), cond)
            flops["noise_net"] = net.get_total_flops()
    policy.train(was_training)
    return flops


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


TOOLS = {"collect": collect_main, "eval": eval_main, "params": params_main}


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``udit`` console script."""
    args = sys.argv[1:] if argv is None else list(argv)
    logging.getLogger("lightning.fabric.utilities.seed").setLevel(logging.WARNING)  # "Seed set to 0"
    try:
        if args and args[0] in TOOLS:
            TOOLS[args[0]](args[1:])
        else:
            UditCLI(args=None if argv is None else args)
    except UditError as e:
        sys.stderr.write(f"udit: error: {e}\n")
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
