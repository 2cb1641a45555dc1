"""robosuite environment factory shared by the demo collector and the policy rollouts."""

from __future__ import annotations

import json
import logging
from types import ModuleType
from typing import Any

import numpy as np

from udit.errors import UditError

SUPPORTED_TASKS = ("Lift",)

# robosuite logs through this logger name (robosuite/utils/log_utils.py), not "robosuite".
_ROBOSUITE_LOGGER = "robosuite_logs"


def _keep_errors(record: logging.LogRecord) -> bool:
    """Logging filter that lets only ERROR and worse through."""
    return record.levelno >= logging.ERROR


def _robosuite() -> ModuleType:
    """Import robosuite with its import-time warning/info lines silenced."""
    logger = logging.getLogger(_ROBOSUITE_LOGGER)
    # robosuite calls setLevel(INFO) on this logger while it is imported, so a level set
    # beforehand would be undone; a filter survives that.
    if _keep_errors not in logger.filters:
        logger.addFilter(_keep_errors)
    import robosuite

    logger.setLevel(logging.ERROR)
    return robosuite


def _check_task(task: str) -> None:
    """Raise UditError for a task udit has no expert and settings for."""
    if task not in SUPPORTED_TASKS:
        raise UditError(f"unknown task {task!r}; supported tasks: {', '.join(SUPPORTED_TASKS)}")


def default_env_args(task: str = "Lift", horizon: int = 400) -> dict[str, Any]:
    """robomimic-style env_args (JSON-serialisable) for a low-dim Panda task with delta OSC_POSE."""
    _check_task(task)
    robosuite = _robosuite()
    from robosuite.controllers import load_composite_controller_config

    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    env_kwargs = {
        "robots": "Panda",
        # A JSON round trip gives plain dicts/lists, so the dict equals what a file stores.
        "controller_configs": json.loads(json.dumps(controller)),
        "has_renderer": False,
        "has_offscreen_renderer": False,
        "use_camera_obs": False,
        "use_object_obs": True,
        "reward_shaping": False,
        "control_freq": 20,
        "horizon": horizon,
        "ignore_done": True,
        "hard_reset": False,
        # The cube's size is drawn from env.rng once, when the model is built; a fixed
        # construction seed makes every instance build the same model. Episodes are
        # seeded separately by reset().
        "seed": 0,
    }
    return {
        "env_name": task,
        "type": 1,
        "env_version": robosuite.__version__,
        "env_kwargs": env_kwargs,
    }


def make_env(env_args: dict[str, Any]) -> Any:
    """Build the robosuite environment described by robomimic-style env_args."""
    missing = [key for key in ("env_name", "env_kwargs") if key not in env_args]
    if missing:
        raise UditError(f"env_args lacks {', '.join(missing)}; got keys {sorted(env_args)}")
    robosuite = _robosuite()
    return robosuite.make(env_args["env_name"], **env_args["env_kwargs"])


def _seed_sampler(sampler: Any, rng: np.random.Generator) -> None:
    """Point a placement sampler (and any sub-samplers) at rng."""
    sampler.rng = rng
    # Composite samplers keep their parts in a dict, each with its own rng reference.
    for sub in getattr(sampler, "samplers", {}).values():
        _seed_sampler(sub, rng)


def reset(env: Any, seed: int) -> dict[str, np.ndarray]:
    """Reset env to the initial state determined by seed and return its observation."""
    rng = np.random.default_rng(seed)
    # Robot joint noise draws from env.rng; the object sampler holds its own reference.
    env.rng = rng
    if getattr(env, "placement_initializer", None) is not None:
        _seed_sampler(env.placement_initializer, rng)
    return observation(env.reset())


def observation(raw: dict[str, Any]) -> dict[str, np.ndarray]:
    """robosuite observation -> robomimic key names ("object-state" becomes "object")."""
    obs: dict[str, np.ndarray] = {}
    for key, value in raw.items():
        name = "object" if key == "object-state" else key
        if key.endswith("_image"):
            obs[name] = value
        else:
            # Copy, so later steps cannot alter arrays a caller has stored.
            obs[name] = np.array(value).reshape(-1)
    return obs


def is_success(env: Any) -> bool:
    """Whether the task is solved in the env's current state."""
    return bool(env._check_success())
