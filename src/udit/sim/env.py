"""robosuite environments from robomimic-style env_args: building, seeding, observing, rendering."""

from __future__ import annotations

import copy
import json
import logging
import os
from collections.abc import Sequence
from types import ModuleType
from typing import Any

import numpy as np

from udit.data.robomimic import check_env_args
from udit.errors import UditError
from udit.sim.fast import apply as apply_fast_steps
from udit.sim.perturb import parse, perturbed_class
from udit.sim.tasks import get_task

# Headless offscreen rendering; must be set before mujoco is first imported (robosuite
# imports it), and setdefault leaves a user's own choice (osmesa, glx) alone.
os.environ.setdefault("MUJOCO_GL", "egl")

DEFAULT_IMAGE_SIZE = 84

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


def _camera_kwargs(cameras: Sequence[str] | None, image_size: int) -> dict[str, Any]:
    """env_kwargs that switch rendered camera observations on (or off when cameras is empty)."""
    if not cameras:
        return {"has_offscreen_renderer": False, "use_camera_obs": False}
    if image_size < 1:
        raise UditError(f"image_size must be positive, got {image_size}")
    return {
        "has_offscreen_renderer": True,
        "use_camera_obs": True,
        "camera_names": list(cameras),
        "camera_heights": image_size,
        "camera_widths": image_size,
    }


def default_env_args(
    task: str = "Lift",
    cameras: Sequence[str] | None = None,
    image_size: int = DEFAULT_IMAGE_SIZE,
) -> dict[str, Any]:
    """robomimic-style env_args (JSON-serialisable) for a Panda task with delta OSC_POSE.

    cameras (e.g. ["agentview", "robot0_eye_in_hand"]) adds image_size x image_size RGB observations.
    """
    budget = get_task(task).max_steps
    robosuite = _robosuite()
    from robosuite.controllers import load_composite_controller_config

    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    env_kwargs = {
        "robots": "Panda",
        # A JSON round trip gives plain dicts/lists, so the dict equals what a file stores.
        "controller_configs": json.loads(json.dumps(controller)),
        "has_renderer": False,
        **_camera_kwargs(cameras, image_size),
        "use_object_obs": True,
        "reward_shaping": False,
        "control_freq": 20,
        # Episode loops stop at the task's step budget themselves; robosuite's own horizon is set
        # to the same number for readers of the file, and ignored (stepping past it would raise).
        "horizon": budget,
        "ignore_done": True,
        "hard_reset": False,
        # Some sizes (Lift's cube) are drawn from env.rng once, when the model is built; a
        # fixed construction seed makes every instance build the same model. Episodes are
        # seeded separately by reset().
        "seed": 0,
    }
    return {
        "env_name": task,
        "type": 1,
        "env_version": robosuite.__version__,
        "env_kwargs": env_kwargs,
    }


def make_env(env_args: dict[str, Any], fast: bool = True) -> Any:
    """Build the robosuite environment described by robomimic-style env_args, headless (:func:`headless`).

    ``fast`` gives it udit's cheaper controller substeps where robosuite's classes allow
    (:mod:`udit.sim.fast`: the same floats, bit for bit); False keeps robosuite's own, for comparing.
    """
    env = _build(env_args)
    if fast:
        apply_fast_steps(env)
    return env


def _build(env_args: dict[str, Any]) -> Any:
    robosuite = _robosuite()
    env_args = headless(check_env_args(env_args, "env_args"))
    global RENDERER_CREATED
    RENDERER_CREATED |= renders(env_args)
    kwargs = upgrade_env_args(env_args)["env_kwargs"]
    if not env_args.get("perturb"):
        return _gated(robosuite.make(env_args["env_name"], **kwargs))
    from robosuite.environments.base import REGISTERED_ENVS

    conditions = parse(env_args["perturb"])
    if env_args["env_name"] not in REGISTERED_ENVS:
        raise UditError(f"env_name {env_args['env_name']!r} is not a robosuite environment")
    return _gated(perturbed_class(REGISTERED_ENVS[env_args["env_name"]])(udit_perturbations=conditions, **kwargs))


# env_kwargs that open a window or choose a device. env_args come from files (a dataset, a checkpoint,
# an export's config.json, a server's info for udit eval --server), which record the display and GPU
# of the machine that wrote them: a viewer there is "could not initialize GLFW" on a headless one
# after the work has started, and a GPU id is another user's device on a shared one. None changes
# the scene or what a camera observes, so each is forced to robosuite's headless value rather than
# refused (which would make a dataset recorded with a viewer unusable); the EGL device is then
# robosuite's pick from MUJOCO_EGL_DEVICE_ID and CUDA_VISIBLE_DEVICES. Offscreen rendering
# (has_offscreen_renderer, the camera observations) is udit's own decision, made from the cameras
# a policy observes and the videos asked for.
HEADLESS = {"has_renderer": False, "render_camera": None, "render_gpu_device_id": -1}
VIEWER_ONLY = ("renderer", "renderer_config")  # which on-screen viewer, and its camera: robosuite's defaults


def headless(env_args: dict[str, Any]) -> dict[str, Any]:
    """``env_args`` that open no window and choose no device (see :data:`HEADLESS`)."""
    kwargs = {k: v for k, v in env_args["env_kwargs"].items() if k not in VIEWER_ONLY}
    return {**env_args, "env_kwargs": {**kwargs, **HEADLESS}}


def _gated(env: Any) -> Any:
    """``env`` with a switch on its camera images (:func:`set_cameras`). robosuite renders every
    camera at every control step, and a policy that executes 8 actions of a chunk from the last 2
    observations sees 2 of 8 of them, where rendering on a CPU is most of a step's time. Off, each
    RGB camera sensor returns its last image instead of rendering; the observable around it keeps
    its own sampling clock, so the images on the steps that render are the ones they always were."""
    from robosuite.utils.observables import sensor

    env.udit_cameras_on = True
    for name in sorted(env.observation_names):
        if not name.endswith("_image"):
            continue
        render_image = env._observables[name]._sensor  # robosuite's own, installed at construction
        last: list[Any] = []

        @sensor(modality=render_image.__modality__)
        def camera(obs_cache: dict, render_image: Any = render_image, last: list = last) -> Any:
            if env.udit_cameras_on or not last:
                last[:] = [render_image(obs_cache)]
            return last[0]

        env.modify_observable(name, "sensor", camera)
    return env


def set_cameras(env: Any, on: bool) -> None:
    """Render the camera images at the next steps (True, the default), or repeat the last ones (the
    steps whose observations no prediction will see: ``Policy.uses_next_observation``)."""
    env.udit_cameras_on = on


def check_env(env_args: Any, where: str) -> tuple[str, ...]:
    """Build the environment once, without cameras, so an unknown env_name, robot or controller is a
    one-line error before training rather than a crash at its first rollout; returns its camera names."""
    quiet = copy.deepcopy(check_env_args(env_args, where))
    quiet["env_kwargs"].update(has_offscreen_renderer=False, use_camera_obs=False)  # make_env: no window either
    env = build_env(quiet, where)
    cameras = tuple(env.sim.model.camera_names)
    env.close()
    return cameras


def build_env(env_args: dict[str, Any], where: str) -> Any:
    """:func:`make_env`, with whatever robosuite raises for a bad name or config turned into one line
    naming ``where`` the env_args came from."""
    try:
        return make_env(env_args)
    except UditError:
        raise
    except Exception as e:  # robosuite raises whatever its parts raise for a bad name or config
        message = " ".join(str(e).split())
        message = message if len(message) <= 160 else message[:160] + "..."
        raise UditError(f"{where} does not build a robosuite environment ({type(e).__name__}: {message})") from None


def renders(env_args: dict[str, Any]) -> bool:
    """Whether the env opens a GL context (cameras or video); robosuite's offscreen renderer is on by default."""
    kwargs = env_args["env_kwargs"]
    return bool(kwargs.get("has_offscreen_renderer", True) or kwargs.get("has_renderer"))


# Whether this process has built an env that renders (and so may hold a GL context, which a forked
# child must not inherit); udit.sim.rollouts reads it to choose how to start its workers.
RENDERER_CREATED = False


# robosuite 1.4 part-controller keys that robosuite 1.5 renamed.
_RENAMED_CONTROLLER_KEYS = {"damping": "damping_ratio", "damping_limits": "damping_ratio_limits"}


def upgrade_env_args(env_args: dict[str, Any]) -> dict[str, Any]:
    """robosuite 1.4 env_args (published robomimic files) in robosuite 1.5's composite controller form.

    1.4 stores the arm's controller flat (``{"type": "OSC_POSE", "control_delta": true, ...}``);
    1.5 wants a composite config with the arm under ``body_parts.right`` and silently ignores
    ``control_delta``, so absolute-action datasets would be replayed as deltas without this.
    """
    kwargs = dict(env_args["env_kwargs"])
    old = kwargs.get("controller_configs")
    if not isinstance(old, dict) or "body_parts" in old or "type" not in old:
        return env_args
    part = {_RENAMED_CONTROLLER_KEYS.get(k, k): v for k, v in old.items() if k != "control_delta"}
    part["input_type"] = "delta" if old.get("control_delta", True) else "absolute"
    part.setdefault("gripper", {"type": "GRIP"})
    robots = kwargs.get("robots", "Panda")
    robot = robots[0] if isinstance(robots, list) else robots
    from robosuite.controllers import load_composite_controller_config

    _robosuite()
    composite = load_composite_controller_config(controller="BASIC", robot=robot)
    composite["body_parts"] = {**composite.get("body_parts", {}), "right": part}
    kwargs["controller_configs"] = composite
    return {**env_args, "env_kwargs": kwargs}


def _seed_sampler(sampler: Any, rng: np.random.Generator) -> None:
    """Point a placement sampler (and any sub-samplers) at rng."""
    sampler.rng = rng
    # Composite samplers (PickPlace, NutAssembly) keep their parts in a dict, each with its
    # own rng reference taken when the model was built.
    for sub in getattr(sampler, "samplers", {}).values():
        _seed_sampler(sub, rng)


def reset(env: Any, seed: int) -> dict[str, np.ndarray]:
    """Reset env to the initial state determined by seed and return its observation."""
    rng = np.random.default_rng(seed)
    # Robot joint noise draws from env.rng; the object sampler holds its own reference.
    env.rng = rng
    if hasattr(env, "udit_perturbations"):
        env.udit_seed = seed  # a robustness condition draws its scene from the seed (udit.sim.perturb)
    if getattr(env, "placement_initializer", None) is not None:
        _seed_sampler(env.placement_initializer, rng)
    return observation(env.reset())


def with_renderer(env_args: dict[str, Any]) -> dict[str, Any]:
    """env_args with an offscreen renderer, for videos of envs that observe no cameras."""
    return {**env_args, "env_kwargs": {**env_args["env_kwargs"], "has_offscreen_renderer": True}}


def render(env: Any, camera: str, size: int) -> np.ndarray:
    """An upright uint8 [size, size, 3] frame from ``camera`` (needs an offscreen renderer)."""
    frame = env.sim.render(camera_name=camera, width=size, height=size)
    return np.ascontiguousarray(frame[::-1] if _images_upside_down() else frame)


def _images_upside_down() -> bool:
    """Whether robosuite renders with the OpenGL convention (row 0 at the bottom)."""
    _robosuite()  # imported through the helper so its log lines stay quiet
    from robosuite import macros

    return macros.IMAGE_CONVENTION == "opengl"


def observation(raw: dict[str, Any]) -> dict[str, np.ndarray]:
    """robosuite observation -> robomimic key names, with images turned upright.

    "object-state" becomes "object"; every "<camera>_image" is flipped vertically here, so
    that demonstrations and policy rollouts see the same pictures.
    """
    obs: dict[str, np.ndarray] = {}
    flip: bool | None = None
    for key, value in raw.items():
        name = "object" if key == "object-state" else key
        if key.endswith("_image"):
            if flip is None:
                flip = _images_upside_down()
            image = np.asarray(value, dtype=np.uint8)
            # ascontiguousarray copies, so the stored frame owns its pixels.
            obs[name] = np.ascontiguousarray(image[::-1] if flip else image)
        else:
            # Copy, so later steps cannot alter arrays a caller has stored.
            obs[name] = np.array(value).reshape(-1)
    return obs


def absolute_action(env: Any, action: np.ndarray) -> np.ndarray:
    """The absolute form of the delta ``action`` the env has just been stepped with.

    The arm's OSC controller turned the delta into a goal pose in the robot base frame; that goal
    (position, rotation vector) with the same gripper command replays the step under
    ``input_type="absolute"``.
    """
    from scipy.spatial.transform import Rotation

    arm = env.robots[0].composite_controller.part_controllers["right"]
    rotvec = Rotation.from_matrix(arm.goal_ori).as_rotvec()
    return np.concatenate([arm.goal_pos, rotvec, action[6:]]).astype(np.float32)


def with_input_type(env_args: dict[str, Any], space: str) -> dict[str, Any]:
    """env_args whose arm controller takes ``space``'s actions (robosuite 1.5's ``input_type``)."""
    env_args = copy.deepcopy(upgrade_env_args(env_args))
    parts = env_args["env_kwargs"].get("controller_configs", {}).get("body_parts", {})
    for part in parts.values():
        if str(part.get("type", "")).startswith("OSC"):
            part["input_type"] = "delta" if space == "delta" else "absolute"
    return env_args
