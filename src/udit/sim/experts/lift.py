"""Scripted expert for Lift, planning from the cube pose in the observations."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from udit.sim.experts.base import (
    _DOWN,
    GRIPPER_CLOSED,
    Expert,
    _quarter_turn_residual,
    _yaw,
)


class LiftExpert(Expert):
    """Phase machine for Lift: hover above the cube, descend, close the gripper, lift."""

    hover_height = 0.04  # above the cube centre, metres
    grasp_depth = 0.0  # grip site relative to the cube centre when closing
    lift_height = 0.10  # how far to raise the cube
    close_steps = 6  # steps the gripper needs to squeeze the cube
    hover_tolerance = 0.012  # metres, xy error before descending
    rotation_tolerance = 0.08  # radians
    grasp_tolerance = 0.006  # metres, before closing

    def __init__(self, align_yaw: bool = False) -> None:
        """align_yaw turns the gripper to square up with the cube before descending."""
        # Off by default: over 200 seeds both settings succeed every time, and without it
        # the rotation part of the actions only holds the gripper vertical.
        self.align_yaw = align_yaw
        super().__init__()

    def _grasp_rotation(self, cube_quat_xyzw: np.ndarray) -> Rotation:
        """Downward gripper orientation, turned to the cube's nearest face if aligning."""
        if not self.align_yaw:
            return _DOWN
        turn = _quarter_turn_residual(_yaw(Rotation.from_quat(cube_quat_xyzw)) - _yaw(_DOWN))
        return Rotation.from_euler("z", turn) * _DOWN

    def _plan(
        self, obs: dict[str, np.ndarray], eef_pos: np.ndarray, rotation: Rotation
    ) -> tuple[np.ndarray, Rotation, float]:
        """Advance the hover / descend / close / lift phase machine."""
        memo = self._memo
        cube_pos = np.asarray(obs["object"][:3], dtype=np.float64)
        if "grasp_rotation" not in memo:
            memo["grasp_rotation"] = self._grasp_rotation(np.asarray(obs["object"][3:7]))
        grasp_rotation: Rotation = memo["grasp_rotation"]
        grasp = cube_pos + np.array([0.0, 0.0, self.grasp_depth])
        approach = self._hover_then_descend(grasp, grasp_rotation, eef_pos, rotation)
        if approach is not None:
            return approach
        if self.phase == "close":
            # The step that reaches the grasp already closes: close_steps steps in all.
            if self._phase_steps < self.close_steps:
                return grasp, grasp_rotation, GRIPPER_CLOSED
            self._goto("lift")
            memo["lift_z"] = float(eef_pos[2]) + self.lift_height
        # Lift straight up from where the grasp ended, keeping the cube squeezed.
        return np.array([eef_pos[0], eef_pos[1], memo["lift_z"]]), grasp_rotation, GRIPPER_CLOSED
