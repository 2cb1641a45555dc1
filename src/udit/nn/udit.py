"""U-DiT: a U-shaped diffusion transformer over the action chunk (the paper's noise network).

Encoder stages halve the sequence and double the width (32 x w -> 16 x 2w -> 8 x 4w); decoder
stages upsample, concatenate the matching encoder stage's output and fuse it with a linear layer
before their DiT blocks. The decoder's widths come from the registered ``decoder`` symmetry.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from udit import registry
from udit.nn.embeddings import ConditionEmbedder
from udit.nn.masks import is_causal
from udit.registry import register


@register("decoder", "asymmetric")
class AsymmetricDecoder:
    """The paper's decoder: the last stage keeps the penultimate width instead of halving it."""

    def widths(self, encoder_widths: list[int]) -> list[int]:
        widths = encoder_widths[-2::-1]
        return widths[:-1] + [widths[-2]] if len(widths) > 1 else widths

    def __repr__(self) -> str:
        return "asymmetric"


@register("decoder", "symmetric")
class SymmetricDecoder:
    """The ablation: decoder stages mirror the encoder widths."""

    def widths(self, encoder_widths: list[int]) -> list[int]:
        return encoder_widths[-2::-1]

    def __repr__(self) -> str:
        return "symmetric"


class Downsample(nn.Conv1d):
    """Stride-2 merge of step pairs, ``[B, T, w] -> [B, T/2, 2w]``: steps (2j, 2j+1) become coarse step j.

    Causal: steps (2j-1, 2j) instead (one step of left padding), so coarse step j holds nothing later
    than fine step 2j, the first of the two fine steps it is upsampled back to. The last fine step
    then reaches the output through its skip connection only, which is all causality allows it.

    A kernel-2, stride-2 convolution is one linear map of each step pair; computed as that (a
    reshape and a matmul) it is 2-3x cheaper than torch's conv kernels at these sizes, with the
    same parameters, so checkpoints are unchanged (the weights are read in place, never copied).
    """

    def __init__(self, width: int, causal: bool) -> None:
        super().__init__(width, 2 * width, kernel_size=2, stride=2)
        self.causal = causal

    def forward(self, x: Tensor) -> Tensor:
        B, T, W = x.shape
        if self.causal:
            x = F.pad(x, (0, 0, 1, 0))[:, :T]
        # The weight [out, in, k] is read as [out, (in, k)] (a view); the pairs are laid out to match.
        pairs = x.reshape(B, T // 2, 2, W).transpose(2, 3).reshape(B, T // 2, 2 * W)
        return F.linear(pairs, self.weight.flatten(1), self.bias)


class Upsample(nn.ConvTranspose1d):
    """Stride-2 split of each step into two, ``[B, T, w_in] -> [B, 2T, w_out]`` (a transposed
    kernel-2 convolution, computed as one matmul for the same reason as ``Downsample``)."""

    def __init__(self, width_in: int, width_out: int) -> None:
        super().__init__(width_in, width_out, kernel_size=2, stride=2)

    def forward(self, x: Tensor) -> Tensor:
        B, T, _ = x.shape
        # The weight [in, out, k] is read as [in, (out, k)] (a view); each step's output is then
        # split into its two steps.
        y = (x @ self.weight.flatten(1)).view(B, T, self.out_channels, 2).transpose(2, 3)
        return y.reshape(B, 2 * T, self.out_channels) + self.bias


class Stage(nn.Module):
    """A stack of conditioning blocks at one temporal resolution, with its own step/condition embedder."""

    def __init__(
        self, width: int, depth: int, head_dim: int, block: str, mask: str, cond_dim: int, n_obs_steps: int,
        mlp_ratio: float, dropout: float,
    ) -> None:
        super().__init__()
        block_cls = registry.get("block", block)
        if width % head_dim:
            raise ValueError(f"stage width {width} is not a multiple of head_dim {head_dim}")
        heads = width // head_dim
        self.condition = ConditionEmbedder(width, cond_dim, n_obs_steps, tokens=block_cls.cond_tokens)
        self.blocks = nn.ModuleList(block_cls(width, heads, mlp_ratio, dropout) for _ in range(depth))
        self.mask = registry.get("mask", mask)

    def conditions(self, timestep: Tensor, cond: Tensor) -> list[Tensor]:
        """Step [B] and observation features [B, To, Dc] -> each block's conditioning, batch first."""
        c = self.condition(timestep, cond)
        return [block.conditioning(c) for block in self.blocks]

    def forward(self, x: Tensor, conditions: list[Tensor]) -> Tensor:
        mask = self.mask(x.shape[1], x.device)
        for block, c in zip(self.blocks, conditions, strict=True):
            x = block(x, c, mask)
        return x


def initialize_dit(model: nn.Module, stages: list[Stage]) -> None:
    """DiT's initialisation: Xavier linears, N(0, 0.02) positions and step embedders, zeroed gates and head.

    ``model`` has ``position`` and ``head`` (U-DiT and DiT do).
    """
    for module in model.modules():
        if isinstance(module, nn.Linear):
            nn.init.xavier_uniform_(module.weight)
            nn.init.zeros_(module.bias)
    nn.init.normal_(model.position, std=0.02)
    for stage in stages:
        for layer in stage.condition.time.mlp:
            if isinstance(layer, nn.Linear):
                nn.init.normal_(layer.weight, std=0.02)
        for block in stage.blocks:
            block.zero_init()
    nn.init.zeros_(model.head.weight)
    nn.init.zeros_(model.head.bias)


@register("backbone", "udit")
class UDiT(nn.Module):
    """Noise network ``forward(sample[B,T,Da], timestep[B], cond[B,To,Dc]) -> [B,T,Da]``."""

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        cond_dim: int,
        n_obs_steps: int,
        width: int = 64,
        depth: list[int] = (2, 2, 2),
        head_dim: int = 32,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        block: str = "adaln",
        mask: str = "bidirectional",
        decoder: str = "asymmetric",
    ) -> None:
        super().__init__()
        depth = list(depth)
        n = len(depth)
        if n < 2:
            raise ValueError(f"U-DiT needs at least two stages, got depth={depth}")
        if horizon % 2 ** (n - 1):
            raise ValueError(f"horizon {horizon} must be divisible by {2 ** (n - 1)} for {n} stages")
        self.encoder_widths = [width * 2**i for i in range(n)]
        self.decoder_widths = registry.build("decoder", decoder).widths(self.encoder_widths)
        stage = dict(head_dim=head_dim, block=block, mask=mask, cond_dim=cond_dim, n_obs_steps=n_obs_steps,
                     mlp_ratio=mlp_ratio, dropout=dropout)

        self.input = nn.Linear(action_dim, width)
        self.position = nn.Parameter(torch.zeros(1, horizon, width))
        self.encoder = nn.ModuleList(Stage(w, d, **stage) for w, d in zip(self.encoder_widths, depth))
        self.down = nn.ModuleList(Downsample(w, is_causal(mask)) for w in self.encoder_widths[:-1])
        self.up, self.fuse, self.decoder = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        previous = self.encoder_widths[-1]
        for level, w in zip(range(n - 2, -1, -1), self.decoder_widths):
            self.up.append(Upsample(previous, w))
            self.fuse.append(nn.Linear(w + self.encoder_widths[level], w))
            self.decoder.append(Stage(w, depth[level], **stage))
            previous = w
        self.norm = nn.LayerNorm(previous)
        self.head = nn.Linear(previous, action_dim)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        initialize_dit(self, [*self.encoder, *self.decoder])

    def conditions(self, timestep: Tensor, cond: Tensor) -> list[Tensor]:
        """Every block's conditioning, stage by stage: all the network takes from the step and the
        observations, and nothing from the chunk, so a sampler computes it for all its steps at once."""
        return [c for stage in (*self.encoder, *self.decoder) for c in stage.conditions(timestep, cond)]

    def forward(self, sample: Tensor, timestep: Tensor, cond: Tensor, conditions: list[Tensor] | None = None) -> Tensor:
        """``conditions``: ``self.conditions(timestep, cond)`` when it was computed beforehand."""
        given = iter(self.conditions(timestep, cond) if conditions is None else conditions)
        x = self.input(sample) + self.position  # [B, T, w]
        skips = []
        for i, stage in enumerate(self.encoder):
            x = stage(x, [next(given) for _ in stage.blocks])
            if i < len(self.down):
                skips.append(x)
                x = self.down[i](x)  # [B, T/2, 2w]
        for up, fuse, stage in zip(self.up, self.fuse, self.decoder):
            x = up(x)  # [B, 2T, w']
            x = fuse(torch.cat([x, skips.pop()], dim=-1))
            x = stage(x, [next(given) for _ in stage.blocks])
        return self.head(self.norm(x))  # [B, T, Da]
