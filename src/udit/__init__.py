"""udit: diffusion policies for robot manipulation, built around the U-DiT Policy."""

from udit.policy import DiffusionPolicy

__all__ = ["DiffusionPolicy"]
__version__ = "0.1.0"
