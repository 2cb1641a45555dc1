"""Self-attention masks over the action tokens (True: the query may attend to the key)."""

from __future__ import annotations

import torch
from torch import Tensor

from udit.registry import register


@register("mask", "bidirectional")
def bidirectional(length: int, device: torch.device | None = None) -> Tensor | None:
    """Every action step sees every other (the paper's default); None lets SDPA take its fast path."""
    return None


@register("mask", "causal")
def causal(length: int, device: torch.device | None = None) -> Tensor:
    """Each step sees itself and earlier steps only (Diffusion Policy's transformer; an ablation here)."""
    return torch.ones(length, length, dtype=torch.bool, device=device).tril()
