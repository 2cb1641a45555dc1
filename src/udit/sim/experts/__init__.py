"""Scripted experts that produce demonstrations with robosuite's delta OSC_POSE controller.

Every expert is an Expert: reset(env, seed) at the start of an episode, act(obs) for each step.
"""

from __future__ import annotations

from udit.sim.experts.base import Expert
from udit.sim.experts.door import DoorExpert
from udit.sim.experts.lift import LiftExpert
from udit.sim.experts.pick_place import NutAssemblySquareExpert, PickPlaceCanExpert, StackExpert

__all__ = ["DoorExpert", "Expert", "LiftExpert", "NutAssemblySquareExpert", "PickPlaceCanExpert", "StackExpert"]
