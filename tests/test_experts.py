"""Collection tests for the scripted experts of the tasks beyond Lift."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import mujoco
import numpy as np
import pytest

from udit.sim.collect import collect
from udit.sim.env import default_env_args, make_env, reset, with_input_type
from udit.sim.experts import Expert
from udit.sim.tasks import TASKS
from udit.sim.tasks import robosuite_success as is_success

SUPPORTED_TASKS = tuple(TASKS)


N_EPISODES = 3
LOW_DIM_KEYS = {"object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"}


@pytest.fixture(scope="module", params=[task for task in SUPPORTED_TASKS if task != "Lift"])
def collected(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path, dict[str, Any]]:
    """A few demos of one task, with the summary collect returned."""
    task = request.param
    out = tmp_path_factory.mktemp(task) / f"{task}.hdf5"
    return task, out, collect(task, N_EPISODES, out, seed=0, progress=False)


def _demo_names(file: h5py.File) -> list[str]:
    """Demo group names in index order."""
    return sorted(file["data"], key=lambda name: int(name.split("_")[1]))


def _check_demo(demo: h5py.Group) -> None:
    """Assert the robomimic per-demo layout."""
    n = int(demo.attrs["num_samples"])
    assert "<mujoco" in demo.attrs["model_file"]
    assert demo["states"].shape[0] == n and demo["states"].ndim == 2
    assert demo["actions"].shape == (n, 7) and demo["actions"].dtype == np.float32
    assert np.abs(demo["actions"][:]).max() <= 1.0
    assert demo["actions_abs"].shape == (n, 7) and np.isfinite(demo["actions_abs"][:]).all()
    np.testing.assert_array_equal(demo["actions_abs"][:, 6], demo["actions"][:, 6])  # same gripper command
    assert demo["rewards"].shape == (n,) and demo["rewards"][-1] == 1.0
    assert demo["dones"][:].tolist() == [0] * (n - 1) + [1]
    assert LOW_DIM_KEYS <= set(demo["obs"]) and set(demo["obs"]) == set(demo["next_obs"])
    for key in demo["obs"]:
        assert demo["obs"][key].shape[0] == n
        np.testing.assert_array_equal(demo["next_obs"][key][:-1], demo["obs"][key][1:])


def test_every_task_has_an_agent_expert_and_a_budget() -> None:
    for task in TASKS.values():
        assert issubclass(task.expert, Expert), task.name
        assert default_env_args(task.name)["env_kwargs"]["horizon"] == task.max_steps


def test_expert_keeps_every_episode(collected: tuple[str, Path, dict[str, Any]]) -> None:
    task, _, summary = collected
    assert summary["n_kept"] == N_EPISODES, f"{task}: {summary}"
    assert summary["mean_length"] <= default_env_args(task)["env_kwargs"]["horizon"]


def test_demos_have_robomimic_layout(collected: tuple[str, Path, dict[str, Any]]) -> None:
    task, out, summary = collected
    with h5py.File(out, "r") as file:
        names = _demo_names(file)
        assert names == [f"demo_{i}" for i in range(summary["n_kept"])]
        assert json.loads(file["data"].attrs["env_args"]) == default_env_args(task)
        for name in names:
            _check_demo(file["data"][name])
        assert file["data"].attrs["total"] == sum(file["data"][n].attrs["num_samples"] for n in names)
        masks = [name.decode() for key in ("train", "valid") for name in file[f"mask/{key}"][:]]
        assert sorted(masks) == sorted(names)


def test_model_file_is_the_episode_scene(collected: tuple[str, Path, dict[str, Any]]) -> None:
    task, out, _ = collected
    with h5py.File(out, "r") as file:
        demo = file["data/demo_1"]
        seed, model_file = int(demo.attrs["seed"]), demo.attrs["model_file"]
    env = make_env(default_env_args(task))
    try:
        # Door places its frame by editing the model (PickPlace its unused objects), so each
        # demo keeps its own MJCF. The text itself is not compared: MuJoCo's export adds
        # attributes after the first call.
        reset(env, seed)
        saved = mujoco.MjModel.from_xml_string(model_file)
        # The MJCF keeps about six significant digits.
        np.testing.assert_allclose(saved.body_pos, env.sim.model.body_pos, rtol=0, atol=1e-5)
        np.testing.assert_allclose(saved.body_quat, env.sim.model.body_quat, rtol=0, atol=1e-5)
    finally:
        env.close()


def test_last_recorded_state_is_a_success(collected: tuple[str, Path, dict[str, Any]]) -> None:
    task, out, _ = collected
    with h5py.File(out, "r") as file:
        demos = [(int(d.attrs["seed"]), d["states"][-1]) for d in file["data"].values()]
    env = make_env(default_env_args(task))
    try:
        for seed, last_state in demos:
            # The seeded reset restores placements kept in the model (Door's frame), which the
            # flattened state does not hold.
            reset(env, seed)
            env.sim.set_state_from_flattened(last_state)
            env.sim.forward()
            assert is_success(env), f"{task} seed {seed}"
    finally:
        env.close()


def test_absolute_actions_replay_to_success(collected: tuple[str, Path, dict[str, Any]]) -> None:
    """Each task's actions_abs, stepped under input_type=absolute, solves the task like the deltas did."""
    task, out, _ = collected
    with h5py.File(out, "r") as file:
        demo = file["data/demo_0"]
        seed, absolute = int(demo.attrs["seed"]), demo["actions_abs"][()]
    env = make_env(with_input_type(default_env_args(task), "absolute"))
    try:
        reset(env, seed)
        for action in absolute:
            env.step(action)
        assert is_success(env), task
    finally:
        env.close()


@pytest.mark.slow
# Cameras are recorded the same way for every task (udit.sim.collect); each task's expert and
# low-dim layout is checked above. The shortest episodes: Lift's, and Door's (another robot scene).
@pytest.mark.parametrize("task", ["Lift", "Door"])
def test_camera_files_have_robomimic_layout(task: str, tmp_path: Path) -> None:
    cameras = ["agentview", "robot0_eye_in_hand"]
    out = tmp_path / f"{task}_cams.hdf5"
    summary = collect(task, 1, out, seed=0, progress=False, cameras=cameras, image_size=32)
    assert summary["n_kept"] == 1
    with h5py.File(out, "r") as file:
        assert json.loads(file["data"].attrs["env_args"]) == default_env_args(task, cameras=cameras, image_size=32)
        demo = file["data/demo_0"]
        _check_demo(demo)
        n = int(demo.attrs["num_samples"])
        for camera in cameras:
            image = demo["obs"][f"{camera}_image"]
            assert image.shape == (n, 32, 32, 3) and image.dtype == np.uint8 and image[0].std() > 5
