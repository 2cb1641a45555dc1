"""Scripted experts that produce demonstrations with robosuite's delta OSC_POSE controller."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Scale of the BASIC Panda controller: an action of 1 asks for this much per step.
POS_SCALE = 0.05  # metres
ROT_SCALE = 0.5  # radians
GRIPPER_OPEN = -1.0
GRIPPER_CLOSED = 1.0

# Gripper pointing straight down, fingers' frame x along world +y (the Panda's home yaw).
_DOWN = Rotation.from_matrix([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _yaw(rotation: Rotation) -> float:
    """Heading of the frame's x axis in the world xy plane."""
    matrix = rotation.as_matrix()
    return float(np.arctan2(matrix[1, 0], matrix[0, 0]))


def _quarter_turn_residual(angle: float) -> float:
    """angle modulo pi/2, in [-pi/4, pi/4): a cube looks the same after a quarter turn."""
    return float((angle + np.pi / 4) % (np.pi / 2) - np.pi / 4)


class LiftExpert:
    """Phase machine for Lift: hover above the cube, descend, close the gripper, lift."""

    hover_height = 0.04  # above the cube centre, metres
    grasp_depth = 0.0  # grip site relative to the cube centre when closing
    lift_height = 0.10  # how far to raise the cube
    close_steps = 6  # steps the gripper needs to squeeze the cube
    pos_gain = 2.0  # proportional gains, in controller units per metre / radian error
    rot_gain = 1.5
    hover_tolerance = 0.012  # metres, xy error before descending
    yaw_tolerance = 0.08  # radians
    grasp_tolerance = 0.006  # metres, before closing

    def __init__(self, align_yaw: bool = False) -> None:
        """align_yaw turns the gripper to square up with the cube before descending."""
        # Off by default: over 200 seeds both settings succeed every time, and without it
        # the rotation part of the actions only holds the gripper vertical.
        self.align_yaw = align_yaw
        self.reset()

    def reset(self) -> None:
        """Forget the previous episode."""
        self.phase = "hover"
        self._closing = 0
        self._target_rotation: Rotation | None = None
        self._lift_z: float | None = None

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Next 7-D action (dx, dy, dz, drot axis-angle, gripper) in [-1, 1]."""
        eef_pos = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        cube_pos = np.asarray(obs["object"][:3], dtype=np.float64)
        if self._target_rotation is None:
            self._target_rotation = self._grasp_rotation(np.asarray(obs["object"][3:7]))
        # The site quaternion matches eef_pos and the frame the controller rotates;
        # robot0_eef_quat is the hand body's frame, a different one.
        rotation = Rotation.from_quat(np.asarray(obs["robot0_eef_quat_site"], dtype=np.float64))
        rot_error = (self._target_rotation * rotation.inv()).as_rotvec()

        target, gripper = self._phase_target(eef_pos, cube_pos, rot_error)
        action = np.zeros(7)
        action[:3] = self.pos_gain * (target - eef_pos) / POS_SCALE
        action[3:6] = self.rot_gain * rot_error / ROT_SCALE
        action[6] = gripper
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _grasp_rotation(self, cube_quat_xyzw: np.ndarray) -> Rotation:
        """Downward gripper orientation, turned to the cube's nearest face if aligning."""
        if not self.align_yaw:
            return _DOWN
        turn = _quarter_turn_residual(_yaw(Rotation.from_quat(cube_quat_xyzw)) - _yaw(_DOWN))
        return Rotation.from_euler("z", turn) * _DOWN

    def _phase_target(
        self, eef_pos: np.ndarray, cube_pos: np.ndarray, rot_error: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Advance the phase machine; return the position target and gripper command."""
        hover = cube_pos + np.array([0.0, 0.0, self.hover_height])
        grasp = cube_pos + np.array([0.0, 0.0, self.grasp_depth])
        if self.phase == "hover":
            aligned = np.linalg.norm(rot_error) < self.yaw_tolerance
            if np.linalg.norm((hover - eef_pos)[:2]) < self.hover_tolerance and aligned:
                self.phase = "descend"
            else:
                return hover, GRIPPER_OPEN
        if self.phase == "descend":
            if np.linalg.norm(grasp - eef_pos) < self.grasp_tolerance:
                self.phase = "close"
            else:
                return grasp, GRIPPER_OPEN
        if self.phase == "close":
            self._closing += 1
            if self._closing <= self.close_steps:
                return grasp, GRIPPER_CLOSED
            self.phase = "lift"
            self._lift_z = float(eef_pos[2]) + self.lift_height
        # Lift straight up from where the grasp ended, keeping the cube squeezed.
        assert self._lift_z is not None
        return np.array([eef_pos[0], eef_pos[1], self._lift_z]), GRIPPER_CLOSED


EXPERTS: dict[str, type[LiftExpert]] = {"Lift": LiftExpert}
