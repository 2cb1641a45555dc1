"""Observation encoders: a dict of normalised observations [B, To, ...] -> features [B, To, D].

The encoder contract: the constructor takes ``obs_shapes`` (key -> per-step shape) and, if the
encoder has a feature size, ``feature_dim``; the module exposes ``keys`` (the observation keys it
reads) and ``output_dim`` (D, so the noise network can be sized from it).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from udit.registry import register


def _flat_dim(obs_shapes: dict[str, list[int]]) -> int:
    return sum(math.prod(shape) for shape in obs_shapes.values())


def concat_obs(obs: dict[str, Tensor], keys: list[str]) -> Tensor:
    """Low-dim observation keys concatenated in a fixed order: [B, To, sum(dims)]."""
    return torch.cat([obs[k].flatten(2) for k in keys], dim=-1)


@register("obs_encoder", "identity")
class LowDimConcat(nn.Module):
    """Raw low-dim observations, concatenated (Diffusion Policy's low-dim conditioning)."""

    def __init__(self, obs_shapes: dict[str, list[int]]) -> None:
        super().__init__()
        self.keys = list(obs_shapes)
        self.output_dim = _flat_dim(obs_shapes)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return concat_obs(obs, self.keys)


@register("obs_encoder", "mlp")
class LowDimMLP(nn.Module):
    """Concatenated low-dim observations through a two-layer Mish MLP, per observation step."""

    def __init__(self, obs_shapes: dict[str, list[int]], feature_dim: int = 64, hidden_dim: int = 256) -> None:
        super().__init__()
        self.keys = list(obs_shapes)
        self.output_dim = feature_dim
        self.net = nn.Sequential(
            nn.Linear(_flat_dim(obs_shapes), hidden_dim), nn.Mish(), nn.Linear(hidden_dim, feature_dim)
        )

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return self.net(concat_obs(obs, self.keys))
