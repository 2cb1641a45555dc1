"""Per-key min/max normalisation to [-1, 1], stored as buffers so checkpoints carry it."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from udit.errors import UditError


def is_rotation(key: str) -> bool:
    """Whether ``key`` is an observed unit quaternion, which is left as it is (already in [-1, 1], and
    rescaling would distort the rotation). The 6-D rotation inside ``absolute_6d`` actions is not
    exempt: it is min/max-scaled like every other action dimension."""
    return "quat" in key


class _Range(nn.Module):
    """``y = x * scale + offset`` for one key, and the training data's ``low`` and ``high`` (env units)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))
        self.register_buffer("low", -torch.ones(dim))
        self.register_buffer("high", torch.ones(dim))

    def _load_from_state_dict(self, state_dict: dict[str, Tensor], prefix: str, *args: Any) -> None:
        # Checkpoints and exported folders older than low/high still load: their range is what the
        # normaliser maps to [-1, 1], exactly the data's for every dimension that varied in training
        # (one constant in training gets the constant +- 1, the widest range it can have been).
        scale, offset = state_dict.get(f"{prefix}scale"), state_dict.get(f"{prefix}offset")
        if scale is not None and offset is not None and f"{prefix}low" not in state_dict:
            state_dict[f"{prefix}low"] = (-1.0 - offset) / scale
            state_dict[f"{prefix}high"] = (1.0 - offset) / scale
        super()._load_from_state_dict(state_dict, prefix, *args)


class Normalizer(nn.Module):
    """Maps every key to [-1, 1] from training-set min/max; constant dimensions map to 0."""

    def __init__(self, dims: dict[str, int]) -> None:
        super().__init__()
        self.ranges = nn.ModuleDict({key: _Range(dim) for key, dim in dims.items()})
        self.register_buffer("fitted", torch.tensor(False))

    def fit(self, stats: dict[str, dict[str, Tensor]], eps: float = 1e-4) -> None:
        """Set scale and offset from ``stats[key] = {"min": ..., "max": ...}``."""
        for key, r in self.ranges.items():
            if key not in stats:
                raise UditError(f"normaliser: no statistics for key {key!r}")
            lo = torch.as_tensor(stats[key]["min"], dtype=torch.float32).flatten()
            hi = torch.as_tensor(stats[key]["max"], dtype=torch.float32).flatten()
            if is_rotation(key):
                scale, offset = torch.ones_like(lo), torch.zeros_like(lo)
            else:
                span = hi - lo
                constant = span < eps
                scale = torch.where(constant, torch.ones_like(span), 2.0 / span.clamp_min(eps))
                offset = torch.where(constant, -lo, -1.0 - lo * scale)
            r.scale.copy_(scale)
            r.offset.copy_(offset)
            r.low.copy_(lo)
            r.high.copy_(hi)
        self.fitted.fill_(True)

    def normalize(self, key: str, x: Tensor) -> Tensor:
        r = self.ranges[key]
        return x * r.scale + r.offset

    def unnormalize(self, key: str, y: Tensor) -> Tensor:
        r = self.ranges[key]
        return (y - r.offset) / r.scale

    def bounds(self, key: str) -> tuple[Tensor, Tensor]:
        """The smallest and largest value of each dimension of ``key`` in the training data (env units)."""
        r = self.ranges[key]
        return r.low, r.high
