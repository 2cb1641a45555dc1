"""DP-U: Diffusion Policy's 1-D conditional U-Net (Chi et al.), a baseline of the paper.

Convolutions run over time with the action dimensions as channels. Every residual block is FiLM
conditioned on one global vector, the sinusoidal step embedding concatenated with the flattened
observation features: the vector predicts a per-channel scale and bias. Levels double the width and
halve the length with a stride-2 conv; the way up uses transposed convs and the matching skip.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from udit.nn.embeddings import sinusoidal
from udit.registry import register


class ConvNormMish(nn.Sequential):
    """Conv1d (same padding) -> GroupNorm -> Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int) -> None:
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class FiLMResidualBlock(nn.Module):
    """Two conv layers; between them the condition scales and shifts every channel."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int,
                 predict_scale: bool = True) -> None:
        super().__init__()
        self.predict_scale = predict_scale
        self.conv1 = ConvNormMish(in_channels, out_channels, kernel_size, n_groups)
        self.conv2 = ConvNormMish(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, out_channels * (2 if predict_scale else 1)))
        self.skip = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        h = self.conv1(x)
        film = self.film(cond).unsqueeze(-1)
        if self.predict_scale:
            scale, bias = film.chunk(2, dim=1)
            h = scale * h + bias
        else:
            h = h + film
        return self.conv2(h) + self.skip(x)


class StepEncoder(nn.Module):
    """Diffusion Policy's step encoder: sinusoidal(d) -> Linear(d, 4d) -> Mish -> Linear(4d, d)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

    def forward(self, timestep: Tensor) -> Tensor:
        return self.mlp(sinusoidal(timestep, self.dim))


@register("backbone", "unet")
class ConditionalUNet1D(nn.Module):
    """Noise network ``forward(sample[B,T,Da], timestep[B], cond[B,To,Dc]) -> [B,T,Da]``.

    Level i has ``width * 2**i`` channels and ``depth[i]`` residual blocks on the way down and on the
    way up (Diffusion Policy: widths 256/512/1024 low-dim or 512/1024/2048 image, 2 blocks each).

    Args:
        step_dim: step-embedding size (Diffusion Policy: 256 low-dim, 128 image); default ``width``.
        kernel_size, n_groups: conv kernel and GroupNorm groups (Diffusion Policy: 5 and 8).
    """

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        cond_dim: int,
        n_obs_steps: int,
        width: int = 256,
        depth: list[int] = (2, 2, 2),
        step_dim: int | None = None,
        kernel_size: int = 5,
        n_groups: int = 8,
        predict_scale: bool = True,
    ) -> None:
        super().__init__()
        depth = list(depth)
        dims = [width * 2**i for i in range(len(depth))]
        if horizon % 2 ** (len(dims) - 1):
            raise ValueError(f"horizon {horizon} must be divisible by {2 ** (len(dims) - 1)} for {len(dims)} levels")
        step_dim = step_dim or width
        global_dim = step_dim + cond_dim * n_obs_steps
        block = dict(cond_dim=global_dim, kernel_size=kernel_size, n_groups=n_groups, predict_scale=predict_scale)

        def blocks(c_in: int, c_out: int, n: int) -> list[nn.Module]:
            return [FiLMResidualBlock(c_in if i == 0 else c_out, c_out, **block) for i in range(n)]

        self.step_encoder = StepEncoder(step_dim)
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip([action_dim, *dims[:-1]], dims)):
            last = i == len(dims) - 1
            sample = nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([nn.ModuleList(blocks(c_in, c_out, depth[i])), sample]))
        self.mid = nn.ModuleList([FiLMResidualBlock(dims[-1], dims[-1], **block) for _ in range(2)])
        self.up = nn.ModuleList()
        for level, (c_out, c_in) in enumerate(zip(dims[-2::-1], dims[:0:-1])):
            n = depth[len(dims) - 2 - level]
            self.up.append(nn.ModuleList([
                nn.ModuleList(blocks(2 * c_in, c_out, n)), nn.ConvTranspose1d(c_out, c_out, 4, stride=2, padding=1),
            ]))
        self.head = nn.Sequential(
            ConvNormMish(dims[0], dims[0], kernel_size, n_groups), nn.Conv1d(dims[0], action_dim, 1)
        )

    def forward(self, sample: Tensor, timestep: Tensor, cond: Tensor) -> Tensor:
        g = torch.cat([self.step_encoder(timestep), cond.flatten(1)], dim=-1)
        x = sample.transpose(1, 2)  # [B, Da, T]: time is the conv axis
        skips = []
        for blocks, downsample in self.down:
            for block in blocks:
                x = block(x, g)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, g)
        # As in Diffusion Policy, the up path has one level fewer than the down path: it takes the
        # deepest and middle skips, and the finest level's skip goes unused.
        for blocks, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            for block in blocks:
                x = block(x, g)
            x = upsample(x)
        return self.head(x).transpose(1, 2)
