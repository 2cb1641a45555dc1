"""DiT policy: a ScaleDP-style AdaLN-Zero transformer over the action tokens, a baseline of the paper.

One stage of U-DiT's blocks at a single width and resolution: the same registered block, mask and
condition embedder, with no down- or up-sampling. The head is U-DiT's too (LayerNorm and a
zero-initialised linear), so the two backbones differ only in the U shape.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from udit.nn.udit import Stage, initialize_dit
from udit.registry import register


@register("backbone", "dit")
class DiT(nn.Module):
    """Noise network ``forward(sample[B,T,Da], timestep[B], cond[B,To,Dc]) -> [B,T,Da]``.

    ``sum(depth)`` blocks of width ``width``; attention heads of ``head_dim``.
    """

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        cond_dim: int,
        n_obs_steps: int,
        width: int = 256,
        depth: list[int] = (6,),
        head_dim: int = 32,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        block: str = "adaln",
        mask: str = "bidirectional",
    ) -> None:
        super().__init__()
        self.input = nn.Linear(action_dim, width)
        self.position = nn.Parameter(torch.zeros(1, horizon, width))
        self.stage = Stage(width, sum(depth), head_dim, block, mask, cond_dim, n_obs_steps, mlp_ratio, dropout)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, action_dim)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        initialize_dit(self, [self.stage])

    def conditions(self, timestep: Tensor, cond: Tensor) -> list[Tensor]:
        """Every block's conditioning (see ``UDiT.conditions``)."""
        return self.stage.conditions(timestep, cond)

    def forward(self, sample: Tensor, timestep: Tensor, cond: Tensor, conditions: list[Tensor] | None = None) -> Tensor:
        """``conditions``: ``self.conditions(timestep, cond)`` when it was computed beforehand."""
        conditions = self.conditions(timestep, cond) if conditions is None else conditions
        x = self.stage(self.input(sample) + self.position, conditions)
        return self.head(self.norm(x))
