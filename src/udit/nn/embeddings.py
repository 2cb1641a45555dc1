"""Diffusion-step embeddings."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def sinusoidal(timestep: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal features of a batch of (possibly fractional) diffusion steps: [B] -> [B, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=timestep.device) / half)
    args = timestep.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimestepEmbedder(nn.Module):
    """DiT's step embedder: 256 sinusoidal features -> Linear -> SiLU -> Linear."""

    def __init__(self, width: int, frequency_dim: int = 256) -> None:
        super().__init__()
        self.frequency_dim = frequency_dim
        self.mlp = nn.Sequential(nn.Linear(frequency_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, timestep: Tensor) -> Tensor:
        return self.mlp(sinusoidal(timestep, self.frequency_dim))


class ConditionEmbedder(nn.Module):
    """Diffusion step + observation features -> one vector (AdaLN, FiLM) or tokens (cross-attention).

    Each U-DiT stage owns one, since the stage widths differ.
    """

    def __init__(self, width: int, cond_dim: int, n_obs_steps: int, tokens: bool) -> None:
        super().__init__()
        self.tokens = tokens
        self.time = TimestepEmbedder(width)
        if tokens:
            self.obs = nn.Linear(cond_dim, width)
            self.position = nn.Parameter(torch.zeros(1, 1 + n_obs_steps, width))
        else:
            self.obs = nn.Linear(cond_dim * n_obs_steps, width)

    def forward(self, timestep: Tensor, cond: Tensor) -> Tensor:
        t = self.time(timestep)
        if self.tokens:
            return torch.cat([t.unsqueeze(1), self.obs(cond)], dim=1) + self.position
        return t + self.obs(cond.flatten(1))
