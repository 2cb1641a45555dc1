"""Small HDF5 files in the layout of robomimic's published datasets (v1.5: low_dim_v15.hdf5 and
image_v15.hdf5), for tests of what udit reads from them.

What robomimic writes (robomimic/scripts/dataset_states_to_obs.py, docs/datasets/overview.md):
data.attrs["env_args"] is the JSON of EnvRobosuite.serialize() (env_name, env_version, type 1 for
robosuite, env_kwargs) and data.attrs["total"] the number of samples; each data/demo_<i> holds
actions, states, rewards, dones, obs/<key>, next_obs/<key> and the attrs num_samples and model_file;
mask/<filter key> lists demo names as a byte-string array. Nothing udit adds (actions_abs, a seed
attribute) is written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

# robomimic's task names and the robosuite environments they are.
ENV_NAMES = {"lift": "Lift", "can": "PickPlaceCan", "square": "NutAssemblySquare"}
# Per-step widths as robosuite 1.5 reports them for a Panda (object: the task's object-state).
OBJECT_DIM = {"Lift": 10, "PickPlaceCan": 14, "NutAssemblySquare": 14}
# The flattened MuJoCo state: time, qpos, qvel.
STATE_DIM = {"Lift": 32, "PickPlaceCan": 71, "NutAssemblySquare": 45}
ROBOT_DIMS = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "robot0_joint_pos": 7,
              "robot0_joint_vel": 7}
CAMERAS = ("agentview", "robot0_eye_in_hand")


def env_args(env_name: str, cameras: tuple[str, ...] = (), size: int = 84) -> dict[str, Any]:
    """env_args as robomimic's dataset_states_to_obs.py serialises them under robosuite 1.5."""
    from udit.sim.env import default_env_args

    # robosuite 1.5's composite controller for a Panda, and its version, as udit's own files record them.
    udit_args = default_env_args(env_name)
    kwargs = {
        "has_renderer": False,
        "has_offscreen_renderer": bool(cameras),
        "ignore_done": True,
        "use_object_obs": True,
        "use_camera_obs": bool(cameras),
        "camera_depths": False,
        "control_freq": 20,
        "controller_configs": udit_args["env_kwargs"]["controller_configs"],
        "robots": ["Panda"],
        "reward_shaping": False,
    }
    if cameras:
        kwargs.update(camera_names=list(cameras), camera_heights=size, camera_widths=size)
    return {"env_name": env_name, "env_version": udit_args["env_version"], "type": 1, "env_kwargs": kwargs}


def synthetic_demo(env_name: str, length: int, cameras: tuple[str, ...], size: int,
                   rng: np.random.Generator) -> dict[str, Any]:
    """A demo of random numbers with the keys, shapes and dtypes of a published file (training reads no
    more; its states and model are not a real scene)."""
    dims = {"object": OBJECT_DIM[env_name], **ROBOT_DIMS}
    steps = {k: rng.normal(size=(length + 1, d)) for k, d in dims.items()}
    steps.update({f"{c}_image": rng.integers(0, 256, (length + 1, size, size, 3), dtype=np.uint8) for c in cameras})
    rewards = np.zeros(length)
    rewards[-1] = 1.0
    return {
        "actions": rng.uniform(-1, 1, (length, 7)),
        "states": rng.normal(size=(length, STATE_DIM[env_name])),
        "rewards": rewards,
        "obs": {k: v[:-1] for k, v in steps.items()},
        "next_obs": {k: v[1:] for k, v in steps.items()},
        "model_file": f'<mujoco model="{env_name.lower()}"></mujoco>',
    }


def lift_demos(seeds: list[int], cameras: tuple[str, ...] = (), size: int = 84) -> tuple[dict, list[dict]]:
    """Real Lift episodes: udit's scripted expert in the environment of robomimic-style env_args, with
    robosuite's observations, flattened states and MJCF model as robomimic records them."""
    from udit.sim.env import make_env
    from udit.sim.episode import run_episode
    from udit.sim.tasks import get_task

    args = env_args("Lift", cameras, size)
    env = make_env(args)
    demos = []
    try:
        for seed in seeds:
            episode = run_episode(get_task("Lift").expert(), env, "Lift", seed, 400, record=True)
            assert episode.success, f"the Lift expert failed on seed {seed}"
            d = episode.demo
            demos.append({"actions": d.actions, "states": d.states, "rewards": d.rewards, "obs": d.obs,
                          "next_obs": d.next_obs, "model_file": d.model_file})
    finally:
        env.close()
    return args, demos


def write_robomimic(path: Path, args: dict[str, Any] | None, demos: list[dict[str, Any]],
                    masks: dict[str, list[str]] | None = None) -> Path:
    """Write ``demos`` in robomimic's layout; ``masks`` default to a train/valid split with the last
    demo for validation, and a 20_percent key as the published files have. ``args`` None: no
    env_args, as a robot's own recording has none."""
    names = [f"demo_{i}" for i in range(len(demos))]
    if masks is None:
        masks = {"train": names[:-1], "valid": names[-1:], "20_percent": names[: max(1, len(names) // 5)]}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for name, demo in zip(names, demos):
            group = data.create_group(name)
            n = len(demo["actions"])
            group.attrs["num_samples"] = n
            if "model_file" in demo:  # a simulator's: a robot's own recording has neither it nor states
                group.attrs["model_file"] = demo["model_file"]
            group.create_dataset("actions", data=np.asarray(demo["actions"], dtype=np.float64))
            if "states" in demo:
                group.create_dataset("states", data=np.asarray(demo["states"], dtype=np.float64))
            group.create_dataset("rewards", data=np.asarray(demo["rewards"], dtype=np.float64))
            dones = (np.asarray(demo["rewards"]) > 0).astype(np.int64)  # done mode 2: at success and at the end
            dones[-1] = 1
            group.create_dataset("dones", data=dones)
            for kind in ("obs", "next_obs"):
                for key, value in demo[kind].items():
                    group.create_dataset(f"{kind}/{key}", data=value)
        data.attrs["total"] = sum(len(d["actions"]) for d in demos)
        if args is not None:
            data.attrs["env_args"] = json.dumps(args, indent=4)
        for key, listed in masks.items():
            f[f"mask/{key}"] = np.array(listed, dtype="S")
    return path


def published_file(path: Path, task: str, images: bool, n_demos: int = 3, length: int = 24, size: int = 84,
                   seed: int = 0) -> Path:
    """A synthetic file with the keys of robomimic's ``<task>/<ph|mh>/{low_dim,image}_v15.hdf5``."""
    env_name = ENV_NAMES[task]
    cameras = CAMERAS if images else ()
    rng = np.random.default_rng(seed)
    demos = [synthetic_demo(env_name, length + i, cameras, size, rng) for i in range(n_demos)]
    return write_robomimic(path, env_args(env_name, cameras, size), demos)


def robot_file(path: Path, action_dim: int, state_dims: dict[str, int], n_demos: int = 3, length: int = 30,
               seed: int = 0) -> Path:
    """A robot's own recording in robomimic's layout: ``action_dim``-wide actions (14: a bimanual pair
    of arms, 6: a 6-joint arm), low-dim keys of the given widths, and no env_args, simulator states or
    model: random numbers of those shapes, which is all training reads."""
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n_demos):
        n = length + i
        steps = {k: rng.normal(size=(n + 1, d)) for k, d in state_dims.items()}
        demos.append({"actions": rng.uniform(-1, 1, (n, action_dim)), "rewards": np.zeros(n),
                      "obs": {k: v[:-1] for k, v in steps.items()}, "next_obs": {k: v[1:] for k, v in steps.items()}})
    return write_robomimic(path, None, demos)
