"""Exponential moving average of the weights, through Lightning's weight-averaging callback."""

from __future__ import annotations

import torch
from jsonargparse.typing import ClosedUnitInterval, NonNegativeInt, PositiveFloat
from lightning.pytorch.callbacks import WeightAveraging


def ema_decay(step: int, power: float = 0.75, max_decay: float = 0.9999) -> float:
    """Diffusion Policy's warm-up: ``1 - (1 + step) ** -power``, so early averages follow the weights."""
    return min(max_decay, 1.0 - (1.0 + step) ** -power)


class EMA(WeightAveraging):
    """EMA weights with a warm-up decay; validation, rollouts and checkpoints use the averaged weights.

    Buffers (the fitted normaliser) are copied rather than averaged, so the averaged policy always
    normalises exactly like the one being trained.
    """

    def __init__(self, power: PositiveFloat = 0.75, max_decay: ClosedUnitInterval = 0.9999,
                 update_after_step: NonNegativeInt = 0) -> None:
        self.power, self.max_decay, self.update_after_step = power, max_decay, update_after_step
        super().__init__(use_buffers=False, multi_avg_fn=self._update)

    def _update(self, averaged: list[torch.Tensor], current: list[torch.Tensor], n_averaged: torch.Tensor) -> None:
        decay = ema_decay(int(n_averaged), self.power, self.max_decay)
        # torch's fused multi-tensor lerp (private by name; what torch.optim's foreach paths use): one
        # kernel for all parameters instead of one per tensor, the only place udit calls it.
        torch._foreach_lerp_(averaged, current, 1.0 - decay)

    def should_update(self, step_idx: int | None = None, epoch_idx: int | None = None) -> bool:
        return step_idx is not None and step_idx >= self.update_after_step

    def averaged_module(self) -> torch.nn.Module | None:
        """The averaged copy of the LightningModule while fitting, else None.

        WeightAveraging keeps that copy in the private ``_average_model`` (a torch AveragedModel) and
        has no public accessor; this is the one place udit reads it.
        """
        averaged = getattr(self, "_average_model", None)
        return averaged.module if averaged is not None else None
