"""Simulation rollouts during training: task success of the EMA policy, logged every N epochs."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn
from torchmetrics.aggregation import MeanMetric

from udit.ema import EMA
from udit.sim.rollout import run_episodes


class RolloutCallback(L.Callback):
    """Runs ``n_episodes`` seeded episodes every ``every_n_epochs`` epochs and at the end of training.

    Episodes use the EMA weights when an :class:`~udit.ema.EMA` callback is present, seeds
    ``seed, seed + 1, ...`` (fixed, so checkpoints compare), and are split over DDP ranks; the logged
    ``rollout/success_rate`` and ``rollout/mean_return`` cover all episodes. Each evaluation is also
    appended to ``rollouts.jsonl`` in the run directory. ``n_episodes=0`` turns rollouts off;
    ``n_workers >= 1`` runs the episodes in that many processes.
    """

    def __init__(
        self, every_n_epochs: int = 50, n_episodes: int = 10, seed: int = 100000, max_steps: int = 200,
        n_workers: int = 0,
    ) -> None:
        self.every_n_epochs, self.n_episodes, self.seed, self.max_steps = every_n_epochs, n_episodes, seed, max_steps
        self.n_workers = n_workers
        self._fit_start = time.perf_counter()
        self._last_step = -1

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._fit_start = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.n_episodes <= 0 or trainer.sanity_checking:
            return
        last = trainer.max_steps > 0 and trainer.global_step >= trainer.max_steps
        last |= (trainer.max_epochs or -1) > 0 and trainer.current_epoch + 1 >= trainer.max_epochs
        if last or (self.every_n_epochs > 0 and (trainer.current_epoch + 1) % self.every_n_epochs == 0):
            self.evaluate(trainer, pl_module)

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.n_episodes > 0:
            self.evaluate(trainer, pl_module)

    def evaluate(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict[str, Any] | None:
        """Roll out, log and record one evaluation; returns the summary on every rank."""
        if trainer.global_step == self._last_step:
            return None
        self._last_step = trainer.global_step
        env_args = pl_module.hparams.get("env_args")
        if not env_args:
            rank_zero_warn("rollouts skipped: the dataset has no data.attrs['env_args'] to build its environment")
            return None
        policy = _averaged_policy(trainer) or pl_module
        seeds = [self.seed + i for i in range(self.n_episodes)][trainer.global_rank :: trainer.world_size]
        episodes = run_episodes(policy, env_args, seeds, self.max_steps, n_workers=self.n_workers)
        success, returns = MeanMetric().to(pl_module.device), MeanMetric().to(pl_module.device)
        for e in episodes:
            success.update(float(e.success))
            returns.update(e.episode_return)
        failures = [e for e in episodes if e.error]
        for e in failures:
            rank_zero_warn(f"rollout seed {e.seed} crashed and counts as a failure: {e.error}")
        summary = {
            "step": trainer.global_step,
            "epoch": trainer.current_epoch,
            "minutes": (time.perf_counter() - self._fit_start) / 60,
            "success_rate": float(success.compute()),
            "mean_return": float(returns.compute()),
            "n_episodes": self.n_episodes,
        }
        pl_module.log_dict({"rollout/success_rate": summary["success_rate"],
                            "rollout/mean_return": summary["mean_return"]}, on_epoch=True)
        rank_zero_info(f"rollout at step {summary['step']}: success {summary['success_rate']:.2f} "
                       f"over {self.n_episodes} episodes")
        log_dir = trainer.log_dir  # on every rank: it is a collective broadcast under DDP
        if trainer.is_global_zero and log_dir and trainer.state.fn == "fit":
            path = Path(log_dir) / "rollouts.jsonl"
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a") as f:
                f.write(json.dumps(summary) + "\n")
        return summary


def _averaged_policy(trainer: L.Trainer) -> torch.nn.Module | None:
    for callback in trainer.callbacks:
        if isinstance(callback, EMA):
            return callback.averaged_module()
    return None
