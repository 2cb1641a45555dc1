"""Metrics synced across DDP processes by torchmetrics: rollout episodes, and the error of sampled actions.

:class:`EpisodeOutcomes` holds every episode of a rollout, whichever process ran it, so the rollout
callback builds its record and logged values from one merged :class:`~udit.sim.rollouts.Evaluation`.
:class:`SampledActionError` samples action chunks for a fixed, seeded subset of validation windows
with the policy's own sampler, under the weights validation uses (the EMA weights), and logs their
error against the demonstrated chunk in normalised units (``val_action/...``; see docs/evaluation.md).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from jsonargparse.typing import NonNegativeInt, PositiveInt
from lightning.pytorch.utilities import rank_zero_info
from torch import Tensor
from torchmetrics import Metric

from udit.chunking import ChunkGeometry
from udit.errors import UditError
from udit.sim.episode import EpisodeResult
from udit.sim.rollouts import Evaluation
from udit.training.runs import VAL_ACTION, stop_together

# ---- rollout episodes -------------------------------------------------------------------------------

_FIELDS = ("seed", "success", "total_reward", "length", "seconds", "error_length")


class EpisodeOutcomes(Metric):
    """Every episode's outcome (frames left out), gathered from every process when computed.

    Each field is a float64 ``cat`` state, which holds a seed, a length, a reward and a duration
    exactly; an error message travels as its UTF-8 bytes (``error_length`` -1: no error). A process
    with no episode (more processes than episodes) adds none.
    """

    full_state_update = False

    def __init__(self) -> None:
        super().__init__()
        for name in (*_FIELDS, "error_bytes"):
            self.add_state(name, default=[], dist_reduce_fx="cat")
        self.add_state("wall_seconds", default=torch.tensor(0.0), dist_reduce_fx="max")
        self.set_dtype(torch.float64)

    def update(self, evaluation: Evaluation) -> None:
        f64 = {"dtype": torch.float64, "device": self.device}
        episodes = evaluation.episodes
        errors = [(e.error or "").encode() for e in episodes]
        values = {"seed": [e.seed for e in episodes], "success": [float(e.success) for e in episodes],
                  "total_reward": [e.total_reward for e in episodes], "length": [e.length for e in episodes],
                  "seconds": [e.seconds for e in episodes],
                  "error_length": [-1 if e.error is None else len(b) for e, b in zip(episodes, errors, strict=True)]}
        for name, column in values.items():
            getattr(self, name).append(torch.tensor(column, **f64))
        self.error_bytes.append(torch.tensor(list(b"".join(errors)), **f64))
        self.wall_seconds = torch.maximum(self.wall_seconds, torch.tensor(evaluation.seconds, **f64))

    def compute(self) -> tuple[list[EpisodeResult], float]:
        """The episodes in seed order, and the slowest process's wall-clock seconds."""
        columns = {name: _cat(getattr(self, name)).tolist() for name in (*_FIELDS, "error_bytes")}
        text, episodes, at = bytes(int(b) for b in columns["error_bytes"]), [], 0
        for seed, success, reward, length, seconds, n in zip(*(columns[f] for f in _FIELDS), strict=True):
            error = None if n < 0 else text[at : at + int(n)].decode()
            at += max(0, int(n))
            episodes.append(EpisodeResult(int(seed), bool(success), reward, int(length), seconds, error))
        return sorted(episodes, key=lambda e: e.seed), float(self.wall_seconds)


def _cat(state: Tensor | list[Tensor]) -> Tensor:
    """A ``cat`` state as one tensor: a list before it is synced, one tensor after."""
    if isinstance(state, Tensor):
        return state
    return torch.cat(state) if state else torch.zeros(0, dtype=torch.float64)


def merged(mine: Evaluation, device: torch.device | str = "cpu") -> Evaluation:
    """This process's evaluation joined with every other DDP process's (called on each, in step; on
    ``device``, where the process group's backend can send tensors); alone, the same evaluation."""
    outcomes = EpisodeOutcomes().to(device)
    outcomes.update(mine)
    episodes, seconds = outcomes.compute()
    return Evaluation(mine.task, mine.max_steps, episodes, seconds, mine.n_workers, mine.n_envs)


# ---- sampled-action error -------------------------------------------------------------------------------


def action_groups(action_dim: int, action_space: str) -> dict[str, slice]:
    """The dimension groups of the action layouts udit knows (:mod:`udit.actions`): position,
    rotation (3 numbers, or absolute_6d's 6) and gripper; none for another width."""
    rotation = 6 if action_space == "absolute_6d" else 3
    if action_dim != 3 + rotation + 1:
        return {}
    return {"position": slice(0, 3), "rotation": slice(3, 3 + rotation), "gripper": slice(3 + rotation, action_dim)}


def quantity_names(groups: dict[str, slice], n_samples: int) -> list[str]:
    """What :func:`chunk_errors` measures, in its column order: for one sample, and (``n_samples`` > 1)
    for the sample nearest the demonstration (``min_``)."""
    one = ["mse", *(f"{g}_mse" for g in groups), "executed_mse", "rest_mse"]
    return one + ([f"min_{n}" for n in one] if n_samples > 1 else [])


def chunk_errors(sampled: Tensor, demo: Tensor, geometry: ChunkGeometry, groups: dict[str, slice]) -> Tensor:
    """Squared errors of K sampled chunks [W, K, horizon, Da] against the demonstrated ones [W,
    horizon, Da] (normalised units) -> per window [W, Q], in :func:`quantity_names`' order. Sample 0
    is "one sample"; the nearest is the sample of least MSE over the whole chunk, whose every
    quantity is reported (the chunk a user would keep, not the best of each quantity apart)."""
    squared = (sampled.double() - demo.double()[:, None]) ** 2  # [W, K, H, Da]
    executed = torch.zeros(geometry.horizon, dtype=torch.bool, device=squared.device)
    executed[geometry.executed] = True
    parts = [squared.mean((-2, -1))]
    parts += [squared[..., g].mean((-2, -1)) for g in groups.values()]
    parts += [squared[:, :, executed].mean((-2, -1))]
    parts += [squared[:, :, ~executed].mean((-2, -1)) if (~executed).any() else torch.zeros_like(parts[0])]
    per_sample = torch.stack(parts, -1)  # [W, K, Q]
    if sampled.shape[1] == 1:
        return per_sample[:, 0]
    nearest = per_sample[..., 0].argmin(1)
    return torch.cat([per_sample[:, 0], per_sample[torch.arange(len(nearest)), nearest]], -1)


class MeanErrors(Metric):
    """The mean over windows of each quantity, whichever process computed a window: sums, reduced by sum."""

    full_state_update = False

    def __init__(self, n_quantities: int) -> None:
        super().__init__()
        self.add_state("sums", default=torch.zeros(n_quantities, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.set_dtype(torch.float64)

    def update(self, per_window: Tensor) -> None:
        self.sums += per_window.sum(0).to(self.sums)
        self.count += len(per_window)

    def compute(self) -> Tensor:
        return self.sums / self.count


def window_indices(n_windows: int, available: int) -> list[int]:
    """``n_windows`` windows spread evenly over the validation set (all of them if it has fewer): the
    same windows at every validation, covering every demonstration rather than the first."""
    if available <= n_windows:
        return list(range(available))
    return sorted({int(i) for i in np.linspace(0, available - 1, n_windows).round()})


def sampled_errors(policy: Any, dataset: Any, indices: list[int], n_samples: int) -> Tensor:
    """Per window of ``indices`` [len, Q]: ``n_samples`` chunks sampled by ``policy``, sample k of
    window i from its own noise (seed ``i * n_samples + k``), so a window's error is the same however
    the windows are split over processes or batched."""
    if not indices:
        return torch.zeros(0, len(quantity_names(_groups(policy), n_samples)), dtype=torch.float64)
    batch = dataset.__getitems__(indices)
    device = policy.device
    obs = {k: v.to(device) for k, v in batch["obs"].items()}
    cond = policy.condition(obs).repeat_interleave(n_samples, 0)
    seeds = [i * n_samples + k for i in indices for k in range(n_samples)]
    generators = [torch.Generator(device=device).manual_seed(s) for s in seeds]
    chunk = policy.normalized_chunk(cond, generators)
    sampled = chunk.reshape(len(indices), n_samples, *chunk.shape[1:])
    demo = policy.normalizer.normalize("action", batch["action"].to(device))
    return chunk_errors(sampled, demo, policy.geometry, _groups(policy))


def _groups(policy: Any) -> dict[str, slice]:
    return action_groups(policy.hparams.action_dim, policy.hparams.action_space)


class SampledActionError(L.Callback):
    """The error of the actions the policy samples, on a fixed subset of the validation windows.

    Every ``every_n_validations``-th validation of a fit, and every ``udit validate`` / ``udit
    test``, samples
    ``n_samples`` chunks for each of ``n_windows`` validation windows (spread evenly over the
    validation demos) with the policy's own sampler and the weights validation uses (the EMA
    weights), each from its own seeded noise, and logs their mean squared error against the
    demonstrated chunk in normalised units, under ``val_action/`` (``test_action/``): overall,
    per dimension group (position, rotation, gripper, for 7- and 10-wide actions), over the
    executed steps and the rest, for one sample and (``min_``) for the sample nearest the
    demonstration. The windows are split over DDP processes and their errors synced by
    torchmetrics, so the values do not depend on the number of processes. A fit also appends each
    to ``val_action.jsonl`` in the run directory, with step, epoch and ``val/loss``. A policy that
    samples no noise (ACT) is sampled once per window. ``every_n_validations=0`` turns it off.

    Args:
        every_n_validations: how often, in validations (0: never).
        n_samples: chunks sampled per window; the ``min_`` values keep the nearest.
        n_windows: validation windows measured.
    """

    def __init__(self, every_n_validations: NonNegativeInt = 25, n_samples: PositiveInt = 4,
                 n_windows: PositiveInt = 8) -> None:
        self.every_n_validations, self.n_samples, self.n_windows = every_n_validations, n_samples, n_windows
        self.validations = 0  # of this fit, resumes included (state_dict)
        self._measured: dict[str, float] | None = None

    def state_dict(self) -> dict[str, Any]:
        return {"validations": self.validations}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.validations = state_dict.get("validations", 0)

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        datamodule = getattr(trainer, "datamodule", None)
        if self.every_n_validations > 0 and datamodule is not None and not getattr(datamodule, "valid_demos", True):
            rank_zero_info(f"sampled-action error: off, {getattr(datamodule, 'path', 'the dataset')} has no "
                           "validation demos")

    def samples(self, pl_module: Any) -> int:
        """Chunks sampled per window: one for a policy whose chunk draws no noise."""
        return self.n_samples if getattr(pl_module, "samples_noise", True) else 1

    def _due(self, trainer: L.Trainer) -> bool:
        if self.every_n_validations <= 0 or trainer.sanity_checking:
            return False
        if trainer.state.fn != "fit":
            return True
        return self.validations % self.every_n_validations == 0

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking and trainer.state.fn == "fit":
            self.validations += 1
        self._measured = None

    def on_validation_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any,
                                  batch_idx: int, dataloader_idx: int = 0) -> None:
        # Inside the validation epoch, where the EMA callback has swapped the averaged weights in.
        if batch_idx == 0 and dataloader_idx == 0 and self._due(trainer):
            self._measure(trainer, pl_module, trainer.val_dataloaders, "val")

    def on_test_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any,
                            batch_idx: int, dataloader_idx: int = 0) -> None:
        if batch_idx == 0 and dataloader_idx == 0 and self.every_n_validations > 0:
            self._measure(trainer, pl_module, trainer.test_dataloaders, "test")

    def _measure(self, trainer: L.Trainer, pl_module: Any, loaders: Any, stage: str) -> None:
        dataset = (loaders[0] if isinstance(loaders, (list, tuple)) else loaders).dataset
        n_samples = self.samples(pl_module)
        indices = window_indices(self.n_windows, len(dataset))[trainer.global_rank :: trainer.world_size]
        names = quantity_names(_groups(pl_module), n_samples)
        errors = MeanErrors(len(names)).to(pl_module.device)
        errors.update(sampled_errors(pl_module, dataset, indices, n_samples))
        values = errors.compute().tolist()  # synced: the same on every process
        self._measured = {f"{stage}_action/{n}": v for n, v in zip(names, values, strict=True)}
        pl_module.log_dict(self._measured, on_step=False, on_epoch=True, batch_size=1)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._measured is None or trainer.state.fn != "fit" or trainer.sanity_checking:
            return
        log_dir = trainer.log_dir  # on every process: a collective broadcast under DDP
        error = None
        if trainer.is_global_zero and log_dir:
            loss = trainer.callback_metrics.get("val/loss")
            record = {"step": trainer.global_step, "epoch": trainer.current_epoch,
                      "val_loss": None if loss is None else float(loss), **self._measured}
            try:
                with open(Path(log_dir) / VAL_ACTION, "a") as f:
                    f.write(json.dumps(record) + "\n")
            except OSError as e:
                error = UditError(f"{log_dir}: the sampled-action error at step {trainer.global_step} cannot be "
                                  f"recorded ({e.strerror or e}); training stopped")
        stop_together(trainer, error, "recording the sampled-action error")
