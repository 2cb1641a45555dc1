"""Scripted expert for Door, reading the lever's and the door's joints from the simulator."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from udit.sim.experts.base import GRIPPER_CLOSED, GRIPPER_OPEN, Expert, _angle_error, _near


class DoorExpert(Expert):
    """Door: grasp the lever handle, turn it down round its pivot until the latch clears the
    frame, then pull the door open round its hinge, still holding the lever down."""

    first_phase = "orient"
    approach_distance = 0.08  # metres in front of the lever before moving in to grasp it
    grasp_radius = 0.10  # grasp point's distance from the lever's pivot, along the lever
    lever_offset = -0.10  # the lever's offset from its pivot along the pivot axis (door_lock.xml)
    approach_tolerance = 0.01
    orient_tolerance = 0.15  # radians of turn left before moving towards the lever
    grasp_tolerance = 0.008
    rotation_tolerance = 0.05
    # Measured: a pulled door stays shut up to a lever angle of about 1.0 rad and swings
    # freely from 1.2.
    latch_clear = 1.2
    lever_target = 1.35  # lever angle held while pulling (the joint stops at 1.57)
    door_target = 0.4  # hinge angle to pull to; success is above 0.3, the joint stops at 0.4
    lead = 0.2  # radians the commanded angles run ahead of the measured ones

    def _bind(self, env: Any) -> None:
        """Remember the lever's and the door's joints and the lever's body."""
        model = env.sim.model
        self._latch_id = env.object_body_ids["latch"]
        self._latch_joint = model.joint_name2id(env.door.joints[1])
        self._hinge_joint = model.joint_name2id(env.door.joints[0])
        self._latch_addr, self._hinge_addr = env.handle_qpos_addr, env.hinge_qpos_addr

    def _joint_frame(self, joint_id: int) -> tuple[np.ndarray, np.ndarray]:
        """World anchor point and unit axis of a hinge joint."""
        data = self.env.sim.data
        return np.array(data.xanchor[joint_id]), np.array(data.xaxis[joint_id])

    def _angle(self, qpos_addr: int) -> float:
        """Current angle of a hinge joint."""
        return float(self.env.sim.data.qpos[qpos_addr])

    def _grasp_pose(self) -> tuple[np.ndarray, Rotation]:
        """Grip point on the lever, and a gripper pointing at the door along the lever's pivot
        axis with its fingers closing from above and below.

        A downward gripper closing across the lever cannot reach it: the hand is wide along
        the fingers' axis and would hit the door panel first.
        """
        lever = self._body_rotation(self._latch_id)
        point = self._body_pos(self._latch_id) + lever.apply([self.grasp_radius, self.lever_offset, 0])
        pointing = lever.apply([0.0, 1.0, 0.0])  # from the lever towards the door
        # Fingers close vertically; the projection only matters if the door were tilted.
        closing = np.array([0.0, 0.0, -1.0])
        closing -= closing.dot(pointing) * pointing
        closing /= np.linalg.norm(closing)
        # Site frame: x is the fingers' closing axis, z points out of the gripper.
        matrix = np.column_stack([closing, np.cross(pointing, closing), pointing])
        return point, Rotation.from_matrix(matrix)

    def _approach_point(self, grasp: np.ndarray, grasp_rotation: Rotation) -> np.ndarray:
        """In front of the grasp point, backed off along the gripper's pointing axis."""
        return grasp - self.approach_distance * grasp_rotation.apply([0.0, 0.0, 1.0])

    def _turned_pose(self, lever_angle: float, door_angle: float) -> tuple[np.ndarray, Rotation]:
        """The grasp pose carried round the lever's pivot, then round the door's hinge."""
        memo = self._memo
        turn = Rotation.from_rotvec(memo["latch_axis"] * (lever_angle - memo["latch_angle"]))
        swing = Rotation.from_rotvec(memo["hinge_axis"] * door_angle)
        point = memo["latch_anchor"] + turn.apply(memo["grip_pos"] - memo["latch_anchor"])
        point = memo["hinge_anchor"] + swing.apply(point - memo["hinge_anchor"])
        return point, swing * turn * memo["grip_rotation"]

    def _plan(
        self, obs: dict[str, np.ndarray], eef_pos: np.ndarray, rotation: Rotation
    ) -> tuple[np.ndarray, Rotation, float]:
        """Advance the orient / approach / reach / close / turn / pull phase machine."""
        memo = self._memo
        if self.phase in ("orient", "approach", "reach"):
            grasp, grasp_rotation = self._grasp_pose()
            if self.phase == "orient":
                # Turning the gripper level while also moving it drives some initial poses
                # of the arm into its wrist joint limits; turning on the spot does not.
                memo.setdefault("start_pos", eef_pos.copy())
                if _angle_error(grasp_rotation, rotation) > self.orient_tolerance:
                    return memo["start_pos"], grasp_rotation, GRIPPER_OPEN
                self._goto("approach")
            if self.phase == "approach":
                approach = self._approach_point(grasp, grasp_rotation)
                aligned = _angle_error(grasp_rotation, rotation) < self.rotation_tolerance
                if not (_near(approach, eef_pos, self.approach_tolerance) and aligned):
                    return approach, grasp_rotation, GRIPPER_OPEN
                self._goto("reach")
            if not _near(grasp, eef_pos, self.grasp_tolerance):
                return grasp, grasp_rotation, GRIPPER_OPEN
            self._remember_grasp(grasp, grasp_rotation)
            self._goto("close")
        if self.phase == "close":
            if self._phase_steps < self.close_steps:
                return memo["grip_pos"], memo["grip_rotation"], GRIPPER_CLOSED
            self._goto("turn")
        lever = self._angle(self._latch_addr)
        if self.phase == "turn":
            if lever < self.latch_clear:
                target = min(lever + self.lead, self.lever_target)
                return (*self._turned_pose(target, 0.0), GRIPPER_CLOSED)
            self._goto("pull")
        door = min(self._angle(self._hinge_addr) + self.lead, self.door_target)
        return (*self._turned_pose(self.lever_target, door), GRIPPER_CLOSED)

    def _remember_grasp(self, grasp: np.ndarray, grasp_rotation: Rotation) -> None:
        """Store the grasp pose and the joint frames the later phases turn it round."""
        memo = self._memo
        memo["grip_pos"], memo["grip_rotation"] = grasp, grasp_rotation
        memo["latch_anchor"], memo["latch_axis"] = self._joint_frame(self._latch_joint)
        memo["hinge_anchor"], memo["hinge_axis"] = self._joint_frame(self._hinge_joint)
        memo["latch_angle"] = self._angle(self._latch_addr)
