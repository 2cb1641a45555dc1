"""Scripted experts that produce demonstrations with robosuite's delta OSC_POSE controller."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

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


def _wrap(angle: float) -> float:
    """angle in [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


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


def _down_closing_along(heading: float) -> Rotation:
    """Downward gripper whose fingers close along the world-xy heading (radians), folded to
    the equivalent heading nearest the home one, since the two fingers are interchangeable."""
    home = _yaw(_DOWN)
    turn = float((heading - home + np.pi / 2) % np.pi - np.pi / 2)
    return Rotation.from_euler("z", turn) * _DOWN


class _PrivilegedExpert(ABC):
    """Base for experts that read object poses from the bound env and servo the gripper.

    Subclasses implement _plan(eef_pos, eef_rotation) -> (target position, target rotation,
    gripper command) as a phase machine; act() turns that into a clipped delta action.
    """

    pos_gain = 2.0  # proportional gains, in controller units per metre / radian error
    rot_gain = 1.5
    close_steps = 8  # steps the gripper needs to squeeze an object
    open_steps = 6  # steps the gripper needs to let go
    first_phase = "hover"

    def __init__(self) -> None:
        """Start unbound; collect calls bind(env) after every reset."""
        self.env: Any = None
        self.reset()

    def bind(self, env: Any) -> None:
        """Give the expert the environment whose internals it reads."""
        self.env = env

    def reset(self) -> None:
        """Forget the previous episode."""
        self.phase = self.first_phase
        self._phase_steps = 0
        self._memo: dict[str, Any] = {}

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Next 7-D action (dx, dy, dz, drot axis-angle, gripper) in [-1, 1]."""
        if self.env is None:
            raise RuntimeError(f"{type(self).__name__} needs bind(env) before act()")
        eef_pos = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        # The site frame is the one eef_pos refers to and the controller rotates.
        rotation = Rotation.from_quat(np.asarray(obs["robot0_eef_quat_site"], dtype=np.float64))
        target, target_rotation, gripper = self._plan(eef_pos, rotation)
        self._phase_steps += 1
        action = np.zeros(7)
        action[:3] = self.pos_gain * (target - eef_pos) / POS_SCALE
        action[3:6] = self.rot_gain * (target_rotation * rotation.inv()).as_rotvec() / ROT_SCALE
        action[6] = gripper
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    @abstractmethod
    def _plan(self, eef_pos: np.ndarray, rotation: Rotation) -> tuple[np.ndarray, Rotation, float]:
        """Advance the phase machine; return position/rotation targets and gripper command."""

    def _goto(self, phase: str) -> None:
        """Enter phase, restarting its step counter."""
        self.phase = phase
        self._phase_steps = 0

    def _body_pos(self, body_id: int) -> np.ndarray:
        """World position of a body (a copy, so later steps do not change it)."""
        return np.array(self.env.sim.data.body_xpos[body_id], dtype=np.float64)

    def _body_rotation(self, body_id: int) -> Rotation:
        """World orientation of a body."""
        return Rotation.from_matrix(np.array(self.env.sim.data.body_xmat[body_id]).reshape(3, 3))


def _near(a: np.ndarray, b: np.ndarray, tolerance: float) -> bool:
    """Whether two points are within tolerance (metres) of each other."""
    return bool(np.linalg.norm(np.asarray(a) - np.asarray(b)) < tolerance)


def _angle_error(target: Rotation, rotation: Rotation) -> float:
    """Angle (radians) between two orientations."""
    return float(np.linalg.norm((target * rotation.inv()).as_rotvec()))


class _PickAndPlace(_PrivilegedExpert):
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

    def _plan(self, eef_pos: np.ndarray, rotation: Rotation) -> tuple[np.ndarray, Rotation, float]:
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
        grasp = self._grasp_point()
        if self.phase == "hover":
            hover = grasp + np.array([0.0, 0.0, self.hover_height])
            aligned = _angle_error(grasp_rotation, rotation) < self.rotation_tolerance
            if not (_near(hover[:2], eef_pos[:2], self.hover_tolerance) and aligned):
                return hover, grasp_rotation, GRIPPER_OPEN
            self._goto("descend")
        if self.phase == "descend":
            settled = self._memo["speed"] < self.settle_speed
            if not (_near(grasp, eef_pos, self.grasp_tolerance) and settled):
                return grasp, grasp_rotation, GRIPPER_OPEN
            self._goto("close")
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

    def bind(self, env: Any) -> None:
        """Remember the can's body and its target bin."""
        super().bind(env)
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

    def bind(self, env: Any) -> None:
        """Remember both cubes' bodies and half-sizes."""
        super().bind(env)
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

    def bind(self, env: Any) -> None:
        """Remember the square nut's body, its handle site and the square peg."""
        super().bind(env)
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


class DoorExpert(_PrivilegedExpert):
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

    def bind(self, env: Any) -> None:
        """Remember the lever's and the door's joints and the lever's body."""
        super().bind(env)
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

    def _plan(self, eef_pos: np.ndarray, rotation: Rotation) -> tuple[np.ndarray, Rotation, float]:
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


EXPERTS: dict[str, type[Any]] = {
    "Lift": LiftExpert,
    "PickPlaceCan": PickPlaceCanExpert,
    "NutAssemblySquare": NutAssemblySquareExpert,
    "Stack": StackExpert,
    "Door": DoorExpert,
}
