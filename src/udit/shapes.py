"""Observation shapes as robomimic stores them: what is a camera image, and how wide low-dim keys are."""

from __future__ import annotations

import math


def is_image(shape: list[int] | tuple[int, ...]) -> bool:
    """Camera observations are stored as [H, W, 3] per step (robomimic's layout)."""
    return len(shape) == 3 and shape[-1] == 3


def lowdim_dims(obs_shapes: dict[str, list[int]]) -> dict[str, int]:
    """Flattened width of every low-dim key; camera keys are left out (their encoder scales them)."""
    return {k: math.prod(s) for k, s in obs_shapes.items() if not is_image(s)}
