"""Action spaces: how dataset actions become policy targets, and policy outputs become env actions.

``delta``        7-D: the OSC_POSE controller's delta input (position, axis-angle, gripper), file key ``actions``.
``absolute``     7-D: the controller's absolute goal in the robot base frame (position, rotation vector,
                 gripper), file key ``actions_abs``.
``absolute_6d``  10-D: the same goal with the rotation as the first two columns of its matrix, which is
                 continuous where rotation vectors are not (Zhou et al., "On the continuity of rotation
                 representations"); converted back to a rotation vector before it reaches the env.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from udit.errors import NonFiniteAction

ActionSpace = Literal["delta", "absolute", "absolute_6d"]
ACTION_SPACES: tuple[str, ...] = ("delta", "absolute", "absolute_6d")


def dataset_key(space: str) -> str:
    """The HDF5 key under ``data/demo_<i>`` that holds the actions of ``space``."""
    return "actions" if space == "delta" else "actions_abs"


def action_dim(space: str, stored_dim: int) -> int:
    """Width of the policy's actions for a file whose ``dataset_key`` actions are ``stored_dim`` wide."""
    return stored_dim + 3 if space == "absolute_6d" else stored_dim


def closest_rotvec(rotvec: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """For each rotation vector, whichever of r and r - 2*pi*r/|r| (the same rotation) is nearer reference.

    scipy returns angles in [0, pi], so a gripper pointing straight down (a half turn) jumps between
    (pi, 0, 0) and (-pi, 0, 0) from frame to frame; measured against one reference per dataset the
    targets are continuous, and robosuite accepts either form.
    """
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    other = rotvec - 2 * np.pi * rotvec / np.maximum(angle, 1e-12)
    nearer = np.linalg.norm(other - reference, axis=-1) < np.linalg.norm(rotvec - reference, axis=-1)
    return np.where(nearer[..., None], other, rotvec)


def rotvec_to_6d(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors [..., 3] -> first two matrix columns [..., 6]."""
    matrix = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix()
    return matrix[:, :, :2].transpose(0, 2, 1).reshape(*rotvec.shape[:-1], 6)


def rot6d_to_rotvec(rot6d: np.ndarray) -> np.ndarray:
    """First two matrix columns [..., 6] (any scale, not quite orthogonal) -> rotation vectors [..., 3]."""
    a, b = rot6d.reshape(-1, 2, 3).transpose(1, 0, 2)
    x = a / np.linalg.norm(a, axis=-1, keepdims=True)  # Gram-Schmidt: the nearest rotation to what was predicted
    y = b - (x * b).sum(-1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    matrix = np.stack([x, y, np.cross(x, y)], axis=-1)
    return Rotation.from_matrix(matrix).as_rotvec().reshape(*rot6d.shape[:-1], 3)


def from_dataset(actions: np.ndarray, space: str, reference: np.ndarray | None = None) -> np.ndarray:
    """Stored actions [N, 7] -> policy targets [N, action_dim] (float32); reference: see closest_rotvec."""
    actions = np.asarray(actions, dtype=np.float64)
    if space == "delta":
        return actions.astype(np.float32)
    pos, rotvec, rest = actions[:, :3], actions[:, 3:6], actions[:, 6:]
    if space == "absolute":
        rotvec = closest_rotvec(rotvec, rotvec[0] if reference is None else reference)
        return np.concatenate([pos, rotvec, rest], axis=1).astype(np.float32)
    return np.concatenate([pos, rotvec_to_6d(rotvec), rest], axis=1).astype(np.float32)


def to_env(actions: torch.Tensor, space: str) -> torch.Tensor:
    """Policy actions [..., action_dim] (env units) -> what the env's controller takes [..., 7].

    Every action a policy hands to an environment or a robot passes here (acting, ``udit eval``,
    rollouts, ``udit serve``), so this is where a non-finite one is stopped: nothing is sent."""
    if space == "absolute_6d":
        flat = actions.detach().cpu().double().numpy()
        rotvec = torch.from_numpy(rot6d_to_rotvec(flat[..., 3:9])).to(actions)
        actions = torch.cat([actions[..., :3], rotvec, actions[..., 9:]], dim=-1)
    if not bool(torch.isfinite(actions).all()):
        raise NonFiniteAction("the policy computed a non-finite action (NaN or inf): no action is sent")
    return actions
