"""Self-attention masks over the action tokens (True: the query may attend to the key)."""

from __future__ import annotations

import torch
from torch import Tensor

from udit import registry
from udit.registry import register


@register("mask", "bidirectional")
def bidirectional(length: int, device: torch.device | None = None) -> Tensor | None:
    """Every action step sees every other (the paper's default); None lets SDPA take its fast path."""
    return None


@register("mask", "causal")
def causal(length: int, device: torch.device | None = None) -> Tensor:
    """Each step sees itself and earlier steps only (Diffusion Policy's transformer; an ablation here)."""
    return torch.ones(length, length, dtype=torch.bool, device=device).tril()


# A mask marked causal asks a multi-resolution backbone to keep time order between resolutions too:
# masking attention alone would let U-DiT's stride-2 resampling mix a step with the one after it.
causal.causal = True  # type: ignore[attr-defined]


def is_causal(name: str) -> bool:
    """Whether the registered mask ``name`` orders time (no output step depends on a later input)."""
    return bool(getattr(registry.get("mask", name), "causal", False))
