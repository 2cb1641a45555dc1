"""Shared fixtures: a small real Lift dataset made by udit's scripted expert, and quiet wandb."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def lift_hdf5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six scripted Lift demonstrations in the robomimic layout (5 train, 1 valid)."""
    from udit.sim.collect import collect

    out = tmp_path_factory.mktemp("data") / "lift6.hdf5"
    collect("Lift", 6, out, seed=0, progress=False)
    return out


@pytest.fixture(scope="session")
def camera_hdf5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two scripted Lift demonstrations with 84 x 84 front and wrist camera images."""
    from udit.sim.collect import collect

    out = tmp_path_factory.mktemp("data") / "lift2_cams.hdf5"
    collect("Lift", 2, out, seed=0, progress=False, cameras=["agentview", "robot0_eye_in_hand"], image_size=84)
    return out
