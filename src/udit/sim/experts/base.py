"""Constants, geometric helpers and the base class the scripted experts share."""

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


def _down_closing_along(heading: float) -> Rotation:
    """Downward gripper whose fingers close along the world-xy heading (radians), folded to
    the equivalent heading nearest the home one, since the two fingers are interchangeable."""
    home = _yaw(_DOWN)
    turn = float((heading - home + np.pi / 2) % np.pi - np.pi / 2)
    return Rotation.from_euler("z", turn) * _DOWN


def _near(a: np.ndarray, b: np.ndarray, tolerance: float) -> bool:
    """Whether two points are within tolerance (metres) of each other."""
    return bool(np.linalg.norm(np.asarray(a) - np.asarray(b)) < tolerance)


def _angle_error(target: Rotation, rotation: Rotation) -> float:
    """Angle (radians) between two orientations."""
    return float(np.linalg.norm((target * rotation.inv()).as_rotvec()))


class Expert(ABC):
    """A scripted expert: a phase machine that servos the gripper to the targets it plans.

    The agent contract, shared with learned policies, is reset(env, seed) at the start of
    every episode and act(obs) for each step. Subclasses implement
    _plan(obs, eef_pos, eef_rotation) -> (target position, target rotation, gripper command);
    act() turns that into a clipped delta action.
    """

    pos_gain = 2.0  # proportional gains, in controller units per metre / radian error
    rot_gain = 1.5
    close_steps = 8  # steps the gripper needs to squeeze an object
    open_steps = 6  # steps the gripper needs to let go
    first_phase = "hover"

    def __init__(self) -> None:
        """Start without an episode; reset(env, seed) begins one."""
        self.env: Any = None
        self._goto(self.first_phase)
        self._memo: dict[str, Any] = {}

    def reset(self, env: Any, seed: int) -> None:
        """Start an episode in env, which the caller has already reset to seed's initial state.

        Privileged experts read the simulator state from env; the scripted ones are
        deterministic, so they do not use seed.
        """
        self.env = env
        self._goto(self.first_phase)
        self._memo = {}
        self._bind(env)

    # A hook, not abstract: experts that plan from the observations alone need nothing from env.
    def _bind(self, env: Any) -> None:  # noqa: B027
        """Remember what the phase machine needs from this episode's env (body ids, ...)."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Next 7-D action (dx, dy, dz, drot axis-angle, gripper) in [-1, 1]."""
        if self.env is None:
            raise RuntimeError(f"{type(self).__name__} needs reset(env, seed) before act()")
        eef_pos = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        # The site quaternion matches eef_pos and the frame the controller rotates;
        # robot0_eef_quat is the hand body's frame, a different one.
        rotation = Rotation.from_quat(np.asarray(obs["robot0_eef_quat_site"], dtype=np.float64))
        target, target_rotation, gripper = self._plan(obs, eef_pos, rotation)
        self._phase_steps += 1
        action = np.zeros(7)
        action[:3] = self.pos_gain * (target - eef_pos) / POS_SCALE
        action[3:6] = self.rot_gain * (target_rotation * rotation.inv()).as_rotvec() / ROT_SCALE
        action[6] = gripper
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    @abstractmethod
    def _plan(
        self, obs: dict[str, np.ndarray], eef_pos: np.ndarray, rotation: Rotation
    ) -> tuple[np.ndarray, Rotation, float]:
        """Advance the phase machine; return position/rotation targets and gripper command."""

    def _hover_then_descend(
        self, grasp: np.ndarray, grasp_rotation: Rotation, eef_pos: np.ndarray, rotation: Rotation,
        settled: bool = True,
    ) -> tuple[np.ndarray, Rotation, float] | None:
        """The hover and descend phases: above the grasp point until aligned, then onto it until
        there and ``settled``. None once the phase machine has moved on to "close".

        Uses the class's hover_height, hover_tolerance, rotation_tolerance and grasp_tolerance.
        """
        if self.phase == "hover":
            hover = grasp + np.array([0.0, 0.0, self.hover_height])
            aligned = _angle_error(grasp_rotation, rotation) < self.rotation_tolerance
            if not (_near(hover[:2], eef_pos[:2], self.hover_tolerance) and aligned):
                return hover, grasp_rotation, GRIPPER_OPEN
            self._goto("descend")
        if self.phase == "descend":
            if not (_near(grasp, eef_pos, self.grasp_tolerance) and settled):
                return grasp, grasp_rotation, GRIPPER_OPEN
            self._goto("close")
        return None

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
