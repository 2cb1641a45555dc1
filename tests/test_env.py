"""Environment args from published robomimic files (robosuite 1.4) under robosuite 1.5."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from udit.policy import DiffusionPolicy
from udit.sim.env import make_env, reset, upgrade_env_args
from udit.sim.rollouts import roll_out
from udit.training.datamodule import RobomimicDataModule


def robosuite_14_env_args(control_delta: bool) -> dict:
    """env_args as robomimic's published Lift files store them (flat OSC_POSE controller config)."""
    controller = {"type": "OSC_POSE", "input_max": 1, "input_min": -1,
                  "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
                  "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
                  "kp": 150, "damping": 1, "impedance_mode": "fixed", "kp_limits": [0, 300], "damping_limits": [0, 10],
                  "position_limits": None, "orientation_limits": None, "uncouple_pos_ori": True,
                  "control_delta": control_delta, "interpolation": None, "ramp_ratio": 0.2}
    kwargs = {"has_renderer": False, "has_offscreen_renderer": False, "ignore_done": True, "use_object_obs": True,
              "use_camera_obs": False, "control_freq": 20, "controller_configs": controller, "robots": ["Panda"],
              "camera_depths": False, "camera_heights": 84, "camera_widths": 84, "reward_shaping": False}
    return {"env_name": "Lift", "type": 1, "env_kwargs": kwargs}


@pytest.mark.parametrize(("control_delta", "input_type"), [(True, "delta"), (False, "absolute")])
def test_robosuite_14_controller_becomes_a_composite_arm(control_delta: bool, input_type: str) -> None:
    upgraded = upgrade_env_args(robosuite_14_env_args(control_delta))
    arm = upgraded["env_kwargs"]["controller_configs"]["body_parts"]["right"]
    assert arm["type"] == "OSC_POSE" and arm["input_type"] == input_type
    assert arm["damping_ratio"] == 1 and "damping" not in arm and "control_delta" not in arm
    env = make_env(robosuite_14_env_args(control_delta))
    reset(env, 0)
    assert env.robots[0].part_controllers["right"].input_type == input_type
    env.step(np.zeros(7))
    env.close()


def test_current_env_args_are_left_alone(lift_hdf5: Path) -> None:
    env_args = RobomimicDataModule(path=str(lift_hdf5)).env_args
    assert upgrade_env_args(env_args) == env_args


def test_dataset_with_robosuite_14_env_args_rolls_out(lift_hdf5: Path, tmp_path: Path) -> None:
    path = tmp_path / "v14.hdf5"
    shutil.copy(lift_hdf5, path)
    with h5py.File(path, "a") as f:
        f["data"].attrs["env_args"] = json.dumps(robosuite_14_env_args(control_delta=True))
    dm = RobomimicDataModule(path=str(path))
    policy = DiffusionPolicy(width=16, head_dim=8, action_dim=dm.action_dim, obs_shapes=dm.obs_shapes,
                             env_args=dm.env_args)
    policy.normalizer.fit(dm.stats())
    episodes = roll_out(policy.eval(), policy.hparams.env_args, [100000], max_steps=8).episodes
    assert episodes[0].error is None and episodes[0].length == 8


# env_kwargs a dataset, checkpoint or server may hold that would open a window or pick a GPU: robosuite's
# viewer (GLFW), its OpenCV window, a camera of no such name for it, and the fifth GPU.
ON_SCREEN = [{"has_renderer": True}, {"has_renderer": True, "renderer": "mujoco"},
             {"has_renderer": True, "render_camera": "no_such_camera", "renderer_config": {"cam_config": {}}},
             {"render_gpu_device_id": 4, "has_offscreen_renderer": True}]


@pytest.mark.parametrize("kwargs", ON_SCREEN)
def test_env_args_from_a_file_build_a_headless_environment_on_the_default_device(kwargs: dict) -> None:
    from udit.sim.env import default_env_args

    env_args = default_env_args("Lift")
    env_args["env_kwargs"].update(kwargs)
    env = make_env(env_args)
    assert (env.has_renderer, env.render_gpu_device_id, env.renderer, env.viewer) == (False, -1, "mjviewer", None)
    env.close()


def test_every_path_that_builds_an_environment_from_a_file_steps_it_on_a_headless_machine(lift_hdf5: Path,
                                                                                            tmp_path: Path) -> None:
    """A viewer needs a display: robosuite's ends the process with 'could not initialize GLFW' at the
    first step, in a rollout of udit fit or udit eval (in-process, workers, or from a server's env_args)."""
    import subprocess
    import sys

    script = (
        "import sys, json\n"
        "from udit.policy import DiffusionPolicy\n"
        "from udit.sim.rollouts import roll_out\n"
        "from udit.training.datamodule import RobomimicDataModule\n"
        "dm = RobomimicDataModule(path=sys.argv[1])\n"
        "env_args = {**dm.env_args, 'env_kwargs': {**dm.env_args['env_kwargs'], **json.loads(sys.argv[2])}}\n"
        "policy = DiffusionPolicy(width=16, head_dim=8, action_dim=dm.action_dim, obs_shapes=dm.obs_shapes,\n"
        "                         env_args=env_args)\n"
        "policy.normalizer.fit(dm.stats())\n"
        "for workers in (0, 1):\n"
        "    episodes = roll_out(policy.eval(), env_args, [100000], max_steps=4, n_workers=workers).episodes\n"
        "    print('episode', workers, episodes[0].error, episodes[0].length)\n")
    done = subprocess.run([sys.executable, "-c", script, str(lift_hdf5), json.dumps({"has_renderer": True})],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "DISPLAY": ""})
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines() == ["episode 0 None 4", "episode 1 None 4"]
    assert "GLFW" not in done.stderr
