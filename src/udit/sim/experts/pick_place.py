"""Scripted pick-and-place experts (PickPlaceCan, Stack, NutAssemblySquare) that read object poses
from the simulator."""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from udit.sim.experts.base import (
    _DOWN,
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    Expert,
    _angle_error,
    _down_closing_along,
    _near,
    _wrap,
    _yaw,
)


class _PickAndPlace(Expert):
    """Hover over a grasp point, descend, grip, lift, carry a held point over its goal,
    lower it there, let go and back off upwards.

    Subclasses name the points; positions are world coordinates read from the env.
    """

    hover_height = 0.06  # above the grasp point, metres
    carry_height = 1.02  # world z of the held point while carrying
    retreat_height = 0.10  # how far to back off upwards after letting go
    hover_tolerance = 0.01  # xy error before descending
    grasp_tolerance = 0.008  # error before closing
    carry_tolerance = 0.008  # xy error of the held point over the goal before lowering
    place_tolerance = 0.008  # error of the held point at the goal before letting go
    rotation_tolerance = 0.05  # radians
    settle_speed = 0.002  # metres per step; closing while still moving grips off-centre
    drop_distance = 0.03  # the held point this much off its place in the grip means a drop

    @abstractmethod
    def _grasp_point(self) -> np.ndarray:
        """Where the grip site closes on the object."""

    def _grasp_rotation(self) -> Rotation:
        """Gripper orientation for the grasp."""
        return _DOWN

    @abstractmethod
    def _held_point(self) -> np.ndarray:
        """The point of the held object that must reach the goal."""

    @abstractmethod
    def _goal_point(self) -> np.ndarray:
        """Where the held point is let go."""

    def _carry_rotation(self, grasp_rotation: Rotation) -> Rotation:
        """Gripper orientation while carrying and placing (by default the grasp one)."""
        return grasp_rotation

    def _plan(
        self, obs: dict[str, np.ndarray], eef_pos: np.ndarray, rotation: Rotation
    ) -> tuple[np.ndarray, Rotation, float]:
        """Advance the pick-and-place phase machine."""
        memo = self._memo
        speed = float(np.linalg.norm(eef_pos - memo.get("last_eef", eef_pos)))
        memo["last_eef"], memo["speed"] = eef_pos.copy(), speed
        if self.phase in ("carry", "lower") and self._dropped(eef_pos, rotation):
            # Start over from the object's new pose.
            self._goto("hover")
            for key in ("grasp_rotation", "carry_rotation"):
                memo.pop(key, None)
        if "grasp_rotation" not in memo:
            memo["grasp_rotation"] = self._grasp_rotation()
        grasp_rotation: Rotation = memo["grasp_rotation"]
        if self.phase in ("hover", "descend", "close", "lift"):
            return self._plan_pick(eef_pos, rotation, grasp_rotation)
        if "carry_rotation" not in memo:
            memo["carry_rotation"] = self._carry_rotation(grasp_rotation)
        return self._plan_place(eef_pos, rotation, memo["carry_rotation"])

    def _plan_pick(
        self, eef_pos: np.ndarray, rotation: Rotation, grasp_rotation: Rotation
    ) -> tuple[np.ndarray, Rotation, float]:
        """Hover, descend, close and lift phases."""
        settled = self._memo["speed"] < self.settle_speed
        approach = self._hover_then_descend(self._grasp_point(), grasp_rotation, eef_pos, rotation, settled)
        if approach is not None:
            return approach
        if self.phase == "close" and self._phase_steps == 0:  # the step that reached the grasp point
            self._memo["grip_pos"] = eef_pos.copy()
        if self.phase == "close":
            if self._phase_steps < self.close_steps:
                return self._memo["grip_pos"], grasp_rotation, GRIPPER_CLOSED
            self._goto("lift")
        # Straight up until the held point is at carrying height.
        held = self._held_point()
        # In the gripper's frame, which the held object turns with.
        self._memo["hold_offset"] = rotation.inv().apply(held - eef_pos)
        if held[2] < self.carry_height - 0.02:
            lift = self._memo["grip_pos"].copy()
            lift[2] = eef_pos[2] + (self.carry_height - held[2])
            return lift, grasp_rotation, GRIPPER_CLOSED
        self._goto("carry")
        return eef_pos, grasp_rotation, GRIPPER_CLOSED

    def _dropped(self, eef_pos: np.ndarray, rotation: Rotation) -> bool:
        """Whether the held point has left the place in the grip it had when lifted."""
        offset = rotation.inv().apply(self._held_point() - eef_pos)
        return not _near(offset, self._memo["hold_offset"], self.drop_distance)

    def _plan_place(
        self, eef_pos: np.ndarray, rotation: Rotation, carry_rotation: Rotation
    ) -> tuple[np.ndarray, Rotation, float]:
        """Carry, lower, release and retreat phases."""
        held, goal = self._held_point(), self._goal_point()
        if self.phase == "carry":
            # Steer by the held point's own error, so an off-centre grasp does not matter.
            target = eef_pos + np.append(goal[:2] - held[:2], self.carry_height - held[2])
            aligned = _angle_error(carry_rotation, rotation) < self.rotation_tolerance
            if not (_near(goal[:2], held[:2], self.carry_tolerance) and aligned):
                return target, carry_rotation, GRIPPER_CLOSED
            self._goto("lower")
        if self.phase == "lower":
            if not _near(goal, held, self.place_tolerance):
                error = goal - held
                # The arm overshoots a little when it stops; wait for it before going down.
                if not _near(goal[:2], held[:2], 2 * self.carry_tolerance):
                    error[2] = 0.0
                return eef_pos + error, carry_rotation, GRIPPER_CLOSED
            self._goto("release")
            self._memo["release_pos"] = eef_pos.copy()
        release_pos = self._memo["release_pos"]
        if self.phase == "release":
            if self._phase_steps < self.open_steps:
                return release_pos, carry_rotation, GRIPPER_OPEN
            self._goto("retreat")
        return release_pos + np.array([0.0, 0.0, self.retreat_height]), carry_rotation, GRIPPER_OPEN


class PickPlaceCanExpert(_PickAndPlace):
    """PickPlaceCan: grasp the can round its middle, carry it over its bin, drop it in."""

    carry_height = 0.97  # can centre; clears the bin walls
    release_drop = 0.06  # can centre above its resting height when let go
    grasp_above_centre = 0.02  # lower, the fingertips would touch the bin's floor
    bin_margin = 0.05  # metres between the drop point and the quarter's sides

    def _bind(self, env: Any) -> None:
        """Remember the can's body and its target bin."""
        self._can_id = env.obj_body_id[env.obj_to_use]
        self._rest_z = float(self._body_pos(self._can_id)[2])
        self._bin_xy = self._nearest_bin_point(env)

    def _nearest_bin_point(self, env: Any) -> np.ndarray:
        """The point of the can's bin quarter nearest the robot, bin_margin in from its sides:
        the quarter's centre is at the edge of the arm's reach at carrying height."""
        centre = np.array(env.target_bin_placements[env.object_id][:2], dtype=np.float64)
        # A quarter is half the bin's size across (PickPlace.not_in_bin).
        half = np.array(env.bin_size[:2], dtype=np.float64) / 4 - self.bin_margin
        base = np.array(env.robots[0].base_pos[:2], dtype=np.float64)
        return np.clip(base, centre - half, centre + half)

    def _grasp_rotation(self) -> Rotation:
        """Fingers closing parallel to the bin wall nearest the can, so neither meets it."""
        can = self._body_pos(self._can_id)[:2]
        bin_centre = np.array(self.env.bin1_pos[:2], dtype=np.float64)
        # How far out towards the x and the y walls the can stands, as fractions.
        reach = np.abs(can - bin_centre) / (np.array(self.env.bin_size[:2], dtype=np.float64) / 2)
        return _down_closing_along(0.0 if reach[1] > reach[0] else np.pi / 2)

    def _carry_rotation(self, grasp_rotation: Rotation) -> Rotation:
        """Back to the home yaw: the can is round, and the arm holds that best at full reach."""
        return _DOWN

    def _grasp_point(self) -> np.ndarray:
        """On the can's axis, a little above its centre."""
        return self._body_pos(self._can_id) + np.array([0.0, 0.0, self.grasp_above_centre])

    def _held_point(self) -> np.ndarray:
        """The can's centre."""
        return self._body_pos(self._can_id)

    def _goal_point(self) -> np.ndarray:
        """A little above where the can stands in its bin's quarter."""
        return np.append(self._bin_xy, self._rest_z + self.release_drop)


class StackExpert(_PickAndPlace):
    """Stack: grasp cube A squared up with its faces, set it down on cube B, let go."""

    carry_height = 0.95  # cube A's centre; clears cube B's top (0.85) with margin
    set_down_gap = 0.004  # cube A's bottom above cube B's top when let go

    def _bind(self, env: Any) -> None:
        """Remember both cubes' bodies and half-sizes."""
        self._a_id, self._b_id = env.cubeA_body_id, env.cubeB_body_id
        self._a_half = float(env.cubeA.size[2])
        self._b_half = float(env.cubeB.size[2])

    def _grasp_point(self) -> np.ndarray:
        """Cube A's centre."""
        return self._body_pos(self._a_id)

    def _grasp_rotation(self) -> Rotation:
        """Fingers across two opposite faces of cube A (the pair nearest the home yaw)."""
        return _down_closing_along(_yaw(self._body_rotation(self._a_id)))

    def _held_point(self) -> np.ndarray:
        """Cube A's centre."""
        return self._body_pos(self._a_id)

    def _goal_point(self) -> np.ndarray:
        """Cube A's centre when it sits just above cube B."""
        top = self._body_pos(self._b_id)
        top[2] += self._b_half + self._a_half + self.set_down_gap
        return top


class NutAssemblySquareExpert(_PickAndPlace):
    """NutAssemblySquare: grasp the square nut's handle, turn the nut square with the peg,
    carry it over the peg and drop it on."""

    carry_height = 1.06  # nut centre; clears the peg (top at 0.95) even if the nut droops
    release_height = 0.975  # nut centre when let go: its bottom just above the peg's top
    hover_height = 0.05
    carry_tolerance = 0.003  # the hole leaves about 6 mm either side of the peg
    # Grasping the handle's centre, the open fingers' edges can catch the nut's ring and
    # tilt it; the handle reaches 2.5 cm out from its centre.
    grasp_outwards = 0.012
    hover_tolerance = 0.006
    place_tolerance = 0.004

    def _bind(self, env: Any) -> None:
        """Remember the square nut's body, its handle site and the square peg."""
        nut = env.nuts[env.nut_to_id["square"]]
        self._nut_id = env.obj_body_id[nut.name]
        self._handle_id = env.sim.model.site_name2id(nut.important_sites["handle"])
        self._peg_id = env.peg1_body_id

    def _nut_yaw(self) -> float:
        """Heading of the nut's x axis, which points from its centre to the handle."""
        return _yaw(self._body_rotation(self._nut_id))

    def _grasp_point(self) -> np.ndarray:
        """On the handle, a little outwards of its centre."""
        handle = np.array(self.env.sim.data.site_xpos[self._handle_id], dtype=np.float64)
        outwards = self._body_rotation(self._nut_id).apply([self.grasp_outwards, 0.0, 0.0])
        return handle + outwards

    def _grasp_rotation(self) -> Rotation:
        """Fingers across the handle's narrow side (the nut's y axis)."""
        return _down_closing_along(self._nut_yaw() + np.pi / 2)

    def _held_point(self) -> np.ndarray:
        """The nut's centre (the hole's axis)."""
        return self._body_pos(self._nut_id)

    def _goal_point(self) -> np.ndarray:
        """Straight above the peg, low enough for the nut to drop onto it."""
        return np.append(self._body_pos(self._peg_id)[:2], self.release_height)

    def _carry_rotation(self, grasp_rotation: Rotation) -> Rotation:
        """Turn the gripper so that the nut's sides line up with the square peg's.

        Of the four aligned nut headings, the one with the handle pointing away from the
        robot is out of the arm's reach over the peg; of the other three, take the one
        that leaves the wrist nearest its home heading.
        """
        peg_yaw = _yaw(self._body_rotation(self._peg_id))
        grip_heading = _yaw(grasp_rotation) - _yaw(_DOWN)
        turns = [_wrap(peg_yaw + quarter * np.pi / 2 - self._nut_yaw()) for quarter in (1, 2, 3)]
        turn = min(turns, key=lambda t: abs(_wrap(grip_heading + t)))
        return Rotation.from_euler("z", turn) * grasp_rotation
