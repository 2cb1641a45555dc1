"""udit: diffusion policies for robot manipulation, built around the U-DiT Policy.

``udit.DiffusionPolicy``, ``udit.ACTPolicy`` and ``udit.load_policy`` are imported on first use, so
that importing a ground module (``udit.registry``, ``udit.errors``) does not import Lightning.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"
_LAZY = {"Policy": "udit.policy", "DiffusionPolicy": "udit.policy", "ACTPolicy": "udit.policy",
         "load_policy": "udit.checkpoints"}
__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'udit' has no attribute {name!r}")
    return getattr(importlib.import_module(_LAZY[name]), name)
