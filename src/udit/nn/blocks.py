"""Transformer blocks over action tokens, one per way of injecting the condition.

A stage's condition is a vector ``[B, W]`` for blocks with ``cond_tokens = False`` (AdaLN, FiLM)
and a token sequence ``[B, M, W]`` for cross-attention, so a backbone builds only the condition its
block consumes (no unused parameters under DDP). ``block.conditioning(cond)`` is everything the
block derives from it alone (AdaLN's shifts, scales and gates), and ``block(x[B, T, W],
conditioning, mask)`` the rest: none of the former depends on the chunk, so a sampler computes it
for all of its steps in one batch instead of once per step.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from udit.registry import register


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """DiT's modulation, ``x * (1 + scale) + shift``, broadcast over the token axis."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class Attention(nn.Module):
    """Multi-head attention; self-attention when ``context`` is None."""

    def __init__(self, width: int, heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by {heads} heads")
        self.heads, self.dropout = heads, dropout
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: Tensor, mask: Tensor | None = None, context: Tensor | None = None) -> Tensor:
        B, T, W = x.shape
        context = x if context is None else context
        q = self.q(x).view(B, T, self.heads, -1).transpose(1, 2)
        k, v = self.kv(context).view(B, context.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)
        p = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)
        return self.proj(y.transpose(1, 2).reshape(B, T, W))


class Mlp(nn.Module):
    """Two-layer GELU MLP."""

    def __init__(self, width: int, ratio: float = 4.0, dropout: float = 0.0) -> None:
        super().__init__()
        hidden = int(width * ratio)
        self.net = nn.Sequential(
            nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(hidden, width)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class ModulatedBlock(nn.Module):
    """Attention and MLP sublayers whose condition vector predicts ``n_modulations`` per-channel
    modulations; a subclass says where they apply. ``zero_init`` zeroes the modulation, so the
    block starts as the identity (its gates, or its FiLM scale and shift, are zero)."""

    cond_tokens = False
    n_modulations: int
    affine_norm: bool  # adaLN's norms have no parameters of their own: the modulation scales and shifts

    def __init__(self, width: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0) -> None:
        super().__init__()
        eps = 1e-5 if self.affine_norm else 1e-6
        self.norm1, self.norm2 = (nn.LayerNorm(width, elementwise_affine=self.affine_norm, eps=eps) for _ in range(2))
        self.attn = Attention(width, heads, dropout)
        self.mlp = Mlp(width, mlp_ratio, dropout)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, self.n_modulations * width))

    def zero_init(self) -> None:
        nn.init.zeros_(self.modulation[-1].weight)
        nn.init.zeros_(self.modulation[-1].bias)

    def conditioning(self, cond: Tensor) -> Tensor:
        """The condition vector [B, W] -> its modulations [B, n_modulations * W]."""
        return self.modulation(cond)


@register("block", "adaln")
class AdaLNBlock(ModulatedBlock):
    """DiT block with adaLN-Zero: the condition sets shift, scale and gate of both sublayers."""

    n_modulations, affine_norm = 6, False

    def forward(self, x: Tensor, modulation: Tensor, mask: Tensor | None = None) -> Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = modulation.chunk(6, dim=-1)
        x = x + gate1.unsqueeze(1) * self.attn(modulate(self.norm1(x), shift1, scale1), mask)
        return x + gate2.unsqueeze(1) * self.mlp(modulate(self.norm2(x), shift2, scale2))


@register("block", "cross_attn")
class CrossAttentionBlock(nn.Module):
    """Pre-norm transformer decoder block: self-attention, cross-attention to condition tokens, MLP."""

    cond_tokens = True

    def __init__(self, width: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm1, self.norm2, self.norm3 = (nn.LayerNorm(width) for _ in range(3))
        self.attn, self.cross = Attention(width, heads, dropout), Attention(width, heads, dropout)
        self.mlp = Mlp(width, mlp_ratio, dropout)

    def zero_init(self) -> None:
        """Nothing to zero: cross-attention has no gates (the head is still zero-initialised)."""

    def conditioning(self, cond: Tensor) -> Tensor:
        """The condition tokens are attended to as they are."""
        return cond

    def forward(self, x: Tensor, cond: Tensor, mask: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.norm1(x), mask)
        x = x + self.cross(self.norm2(x), context=cond)
        return x + self.mlp(self.norm3(x))


@register("block", "film")
class FiLMBlock(ModulatedBlock):
    """Pre-norm transformer block whose sublayer outputs are scaled and shifted by the condition."""

    n_modulations, affine_norm = 4, True

    def forward(self, x: Tensor, modulation: Tensor, mask: Tensor | None = None) -> Tensor:
        scale1, shift1, scale2, shift2 = modulation.chunk(4, dim=-1)
        x = x + modulate(self.attn(self.norm1(x), mask), shift1, scale1)
        return x + modulate(self.mlp(self.norm2(x)), shift2, scale2)
