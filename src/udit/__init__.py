"""udit: diffusion policies for robot manipulation, built around the U-DiT Policy."""

from udit.policy import ACTPolicy, DiffusionPolicy, Policy

__all__ = ["ACTPolicy", "DiffusionPolicy", "Policy"]
__version__ = "0.1.0"
