"""Action spaces: how dataset actions become policy targets, and policy outputs become env actions.

``delta``        the file's ``actions`` as stored, of any width. In robosuite data (a file with env_args
                 whose arm controller is OSC_POSE) they are its 7-D delta input (position, axis-angle,
                 gripper); in a robot's own data (no env_args) whatever the robot recorded, which udit
                 trains on and hands back unchanged without knowing what they command.
``absolute``     7-D: the controller's absolute goal in the robot base frame (position, rotation vector,
                 gripper), file key ``actions_abs``.
``absolute_6d``  10-D: the same goal with the rotation as the first two columns of its matrix, which is
                 continuous where rotation vectors are not (Zhou et al., "On the continuity of rotation
                 representations"); converted back to a rotation vector before it reaches the env.

:func:`semantics` says which of these a served policy's actions are, for a robot loop.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from udit.errors import NonFiniteAction, UditError

ActionSpace = Literal["delta", "absolute", "absolute_6d"]
ACTION_SPACES: tuple[str, ...] = ("delta", "absolute", "absolute_6d")


def dataset_key(space: str) -> str:
    """The HDF5 key under ``data/demo_<i>`` that holds the actions of ``space``."""
    return "actions" if space == "delta" else "actions_abs"


# The one width the absolute spaces read: one arm's position, rotation vector and gripper.
POSE_DIM = 7


def check_width(space: str, stored_dim: int, where: str) -> None:
    """The absolute spaces convert a pose's rotation, so their stored actions must be one 7-D pose;
    ``delta`` takes any width (``where``: the file and key, for the error)."""
    if space != "delta" and stored_dim != POSE_DIM:
        raise UditError(f"{where} is {stored_dim} wide: --data.action_space {space} reads {POSE_DIM}-D poses "
                        "(position, rotation vector, gripper); train on the file's actions as stored with "
                        "--data.action_space delta")


def action_dim(space: str, stored_dim: int) -> int:
    """Width of the policy's actions for a file whose ``dataset_key`` actions are ``stored_dim`` wide."""
    return stored_dim + 3 if space == "absolute_6d" else stored_dim


def env_action_dim(space: str, policy_dim: int) -> int:
    """Width of the actions :func:`to_env` hands out for a policy whose actions are ``policy_dim`` wide."""
    return policy_dim - 3 if space == "absolute_6d" else policy_dim


def arm_config(env_args: dict[str, Any] | None) -> dict[str, Any]:
    """The arm controller's config in robomimic-style ``env_args`` (robosuite 1.5's composite config,
    whose single arm is ``right``, or 1.4's flat one), or {}."""
    configs = ((env_args or {}).get("env_kwargs") or {}).get("controller_configs")
    if not isinstance(configs, dict):
        return {}
    parts = configs.get("body_parts")
    arm = parts.get("right") if isinstance(parts, dict) else configs
    return arm if isinstance(arm, dict) else {}


def semantics(space: str, policy_dim: int, env_args: dict[str, Any] | None) -> dict[str, Any]:
    """What each env action of a policy means, as ``udit serve``'s ``info`` reports it. ``known`` is
    True only when the data says so (robosuite env_args with one OSC_POSE arm, 7-D actions); otherwise
    the actions are the data's own, as stored, and described as such, never guessed."""
    width = env_action_dim(space, policy_dim)
    arm = arm_config(env_args)
    controller = arm.get("type") if isinstance(arm.get("type"), str) else None
    robots = ((env_args or {}).get("env_kwargs") or {}).get("robots")
    one_arm = isinstance(robots, str) or (isinstance(robots, list) and len(robots) == 1)
    if env_args and controller == "OSC_POSE" and one_arm and width == POSE_DIM:
        frame = arm.get("input_ref_frame", "base")
        if space == "delta":
            # robosuite maps input_min..input_max (-1..1) onto output_min..output_max per dimension.
            scale = f"scaled to [-1, 1], 1 being output_max {arm.get('output_max')}"
            position, rotation = (f"[0:3] position change, {scale}",
                                  f"[3:6] axis-angle rotation change in the {frame} frame, scaled alike")
        else:
            position = f"[0:3] goal position in the robot {frame} frame, m"
            rotation = f"[3:6] goal rotation vector (axis * angle, rad) in the robot {frame} frame"
        return {"known": True, "space": space, "kind": "delta" if space == "delta" else "absolute",
                "controller": controller, "position": position, "rotation": rotation,
                "gripper": "[6] -1 open, 1 closed"}
    if env_args:
        note = (f"robosuite {env_args.get('env_name')}, arm controller {controller}: udit describes one OSC_POSE "
                f"arm's {POSE_DIM}-D actions only; these {width} are the environment's controllers' input")
    else:
        note = (f"the dataset's {dataset_key(space)} as stored ({width} wide); the data carries no env_args, so "
                "udit does not know what they command: apply them as the robot recorded them")
    return {"known": False, "space": space, "kind": None, "controller": controller, "position": None,
            "rotation": None, "gripper": None, "note": note}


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
    """Stored actions [N, D] -> policy targets [N, action_dim] (float32; the absolute spaces take D = 7, see
    :func:`check_width`); reference: see closest_rotvec."""
    actions = np.asarray(actions, dtype=np.float64)
    if space == "delta":
        return actions.astype(np.float32)
    pos, rotvec, rest = actions[:, :3], actions[:, 3:6], actions[:, 6:]
    if space == "absolute":
        rotvec = closest_rotvec(rotvec, rotvec[0] if reference is None else reference)
        return np.concatenate([pos, rotvec, rest], axis=1).astype(np.float32)
    return np.concatenate([pos, rotvec_to_6d(rotvec), rest], axis=1).astype(np.float32)


def to_env(actions: torch.Tensor, space: str) -> torch.Tensor:
    """Policy actions [..., action_dim] (env units) -> what the env's controller (or the robot) takes
    [..., :func:`env_action_dim`]: ``absolute_6d``'s rotation becomes a rotation vector, the rest passes.

    Every action a policy hands to an environment or a robot passes here (acting, ``udit eval``,
    rollouts, ``udit serve``), so this is where a non-finite one is stopped: nothing is sent."""
    if space == "absolute_6d":
        flat = actions.detach().cpu().double().numpy()
        rotvec = torch.from_numpy(rot6d_to_rotvec(flat[..., 3:9])).to(actions)
        actions = torch.cat([actions[..., :3], rotvec, actions[..., 9:]], dim=-1)
    if not bool(torch.isfinite(actions).all()):
        raise NonFiniteAction("the policy computed a non-finite action (NaN or inf): no action is sent")
    return actions
