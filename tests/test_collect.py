"""Tests for the environment factory, the Lift expert, the demo collector and its cameras."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

import udit.sim.collect as collect_module
from udit.errors import UditError
from udit.sim.collect import collect
from udit.sim.env import default_env_args, make_env, observation, reset

N_EPISODES = 4
DEMO_DATASETS = ("states", "actions", "rewards", "dones")
# Keys fixed by the simulator state; joint_acc also depends on the last control torques.
POSE_KEYS = (
    "object",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_joint_pos",
)
# Read straight from qpos, so exact in every frame.
QPOS_KEYS = ("robot0_gripper_qpos", "robot0_joint_pos")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A small collected Lift dataset and the summary collect returned."""
    out = tmp_path_factory.mktemp("demos") / "nested" / "lift.hdf5"
    summary = collect("Lift", N_EPISODES, out, seed=0, progress=False)
    return out, summary


@pytest.fixture(scope="module")
def env() -> Iterator[Any]:
    """One Lift environment built from the default env_args."""
    environment = make_env(default_env_args("Lift"))
    yield environment
    environment.close()


def _demo_names(file: h5py.File) -> list[str]:
    """Demo group names in index order."""
    return sorted(file["data"], key=lambda name: int(name.split("_")[1]))


def test_summary_reports_every_episode_kept(dataset: tuple[Path, dict[str, Any]]) -> None:
    out, summary = dataset
    assert summary["path"] == str(out)
    assert summary["n_attempted"] == N_EPISODES
    assert summary["n_kept"] == N_EPISODES
    assert summary["success_rate"] == 1.0
    assert 0 < summary["mean_length"] < 100
    assert summary["seconds"] > 0


def test_file_has_robomimic_layout(dataset: tuple[Path, dict[str, Any]]) -> None:
    out, summary = dataset
    with h5py.File(out, "r") as file:
        names = _demo_names(file)
        assert names == [f"demo_{i}" for i in range(summary["n_kept"])]
        lengths = []
        for name in names:
            demo = file["data"][name]
            n = int(demo.attrs["num_samples"])
            lengths.append(n)
            assert "<mujoco" in demo.attrs["model_file"]
            for key in DEMO_DATASETS:
                assert demo[key].shape[0] == n
            assert demo["actions"].shape == (n, 7)
            assert demo["actions"].dtype == np.float32
            assert np.abs(demo["actions"][:]).max() <= 1.0
            assert demo["states"].ndim == 2
            assert demo["dones"][:].tolist() == [0] * (n - 1) + [1]
            assert demo["rewards"][-1] == 1.0
            assert set(demo["obs"]) == set(demo["next_obs"])
            assert {"object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"} <= set(demo["obs"])
            assert "object-state" not in demo["obs"]
            for key in demo["obs"]:
                assert demo["obs"][key].shape[0] == n
                # next_obs is obs shifted by one step.
                np.testing.assert_array_equal(demo["next_obs"][key][:-1], demo["obs"][key][1:])
        assert file["data"].attrs["total"] == sum(lengths)
        train = [name.decode() for name in file["mask/train"][:]]
        valid = [name.decode() for name in file["mask/valid"][:]]
        assert file["mask/train"].dtype.kind == "S"
        assert len(valid) >= 1
        assert sorted(train + valid) == sorted(names)
        assert not set(train) & set(valid)


def test_env_args_round_trip_and_build(dataset: tuple[Path, dict[str, Any]]) -> None:
    out, _ = dataset
    with h5py.File(out, "r") as file:
        env_args = json.loads(file["data"].attrs["env_args"])
        model_file = file["data/demo_0"].attrs["model_file"]
        seed = int(file["data/demo_0"].attrs["seed"])
    assert env_args == default_env_args("Lift")
    assert env_args["type"] == 1
    arm = env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
    assert (arm["type"], arm["input_type"]) == ("OSC_POSE", "delta")
    environment = make_env(env_args)
    try:
        assert environment.action_dim == 7
        # The rebuilt model, reset to the demo's seed, is the one the demo was recorded in
        # (same cube size; reset also sets the sites' display colours).
        reset(environment, seed)
        assert environment.sim.model.get_xml() == model_file
    finally:
        environment.close()


def test_states_replay_reproduces_obs(dataset: tuple[Path, dict[str, Any]], env: Any) -> None:
    out, _ = dataset
    with h5py.File(out, "r") as file:
        demo = file["data/demo_1"]
        states = demo["states"][:]
        recorded = {key: demo["obs"][key][:] for key in POSE_KEYS}
    env.reset()
    for index in range(len(states)):
        env.sim.set_state_from_flattened(states[index])
        env.sim.forward()
        replayed = observation(env._get_observations(force_update=True))
        # After env.step, robosuite reads body poses that MuJoCo computed before the last
        # physics substep's integration (no mj_forward follows it), so they lag qpos by
        # one 2 ms substep; only the reset frame, which is forwarded, matches exactly.
        pose_tolerance = 1e-10 if index == 0 else 2e-3
        for key in POSE_KEYS:
            atol = 1e-10 if key in QPOS_KEYS else pose_tolerance
            np.testing.assert_allclose(
                replayed[key], recorded[key][index], rtol=0, atol=atol, err_msg=f"{key}[{index}]"
            )


def test_same_seed_same_initial_state_across_instances(env: Any) -> None:
    other = make_env(default_env_args("Lift"))
    try:
        reset(env, 11)  # whatever ran before must not matter
        first = reset(env, 3)
        second = reset(other, 3)
    finally:
        other.close()
    np.testing.assert_array_equal(first["object"], second["object"])
    np.testing.assert_array_equal(first["robot0_joint_pos"], second["robot0_joint_pos"])
    different = reset(env, 4)
    assert not np.allclose(first["object"][:3], different["object"][:3])


def test_observation_renames_object_state() -> None:
    raw = {
        "object-state": np.zeros(10),
        "robot0_eef_pos": np.ones(3),
        "agentview_image": np.zeros((2, 2, 3)),
    }
    obs = observation(raw)
    assert set(obs) == {"object", "robot0_eef_pos", "agentview_image"}
    assert obs["agentview_image"].shape == (2, 2, 3)


def test_existing_output_is_not_overwritten(tmp_path: Path) -> None:
    out = tmp_path / "demos.hdf5"
    out.write_bytes(b"precious")
    with pytest.raises(UditError, match=str(out)):
        collect("Lift", 1, out, progress=False)
    assert out.read_bytes() == b"precious"
    assert list(tmp_path.iterdir()) == [out]


def test_interrupted_run_leaves_existing_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "demos.hdf5"
    out.write_bytes(b"precious")
    real_run = collect_module.run_episode
    calls = []

    def interrupt_second(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_run(*args, **kwargs)

    monkeypatch.setattr(collect_module, "run_episode", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        collect("Lift", 3, out, progress=False, overwrite=True)
    assert out.read_bytes() == b"precious"
    assert list(tmp_path.iterdir()) == [out]


@pytest.mark.parametrize("out_name", ["lift.hdf5", "other.hdf5"])
def test_leftovers_of_killed_collects_are_removed_and_live_ones_kept(out_name: str, tmp_path: Path) -> None:
    """Whatever output the killed collects wrote: the next collect into their folder removes their files."""
    import os
    import socket
    import subprocess

    gone = subprocess.Popen(["true"])
    gone.wait()  # a process id that no longer runs
    host = socket.gethostname()
    killed = [tmp_path / f".lift.hdf5.{host}.{gone.pid}.0badc0de.tmp",
              tmp_path / f".my.demos.v2.hdf5.{host}.{gone.pid}.12345678.tmp"]
    live = tmp_path / f".lift.hdf5.{host}.{os.getppid()}.0badc0de.tmp"
    elsewhere = tmp_path / f".lift.hdf5.another-host.{gone.pid}.0badc0de.tmp"  # not ours to judge
    unrelated = tmp_path / ".notes.json.tmp"  # no collect's
    for f in (*killed, live, elsewhere, unrelated):
        f.write_bytes(b"half a dataset")
    collect("Lift", 1, tmp_path / out_name, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out_name, live.name, elsewhere.name, unrelated.name])


@pytest.mark.parametrize("flags, message", [
    (["--out", "afile/c.hdf5"], "--out afile/c.hdf5: afile is a file, not a folder"),
    (["--out", "afile/sub/c.hdf5"], "--out afile/sub/c.hdf5: afile is a file, not a folder"),
    (["--out", "/proc/udit/c.hdf5"], "--out /proc/udit/c.hdf5: cannot be written (No such file or directory)"),
    (["--out", "/sys/c.hdf5"], "--out /sys/c.hdf5: cannot be written (Permission denied)"),
    (["--cameras", "agentview", "nocam"], "--cameras: 'nocam' is not a camera of Lift; choose from frontview, "
                                          "birdview, agentview, sideview, robot0_robotview, robot0_eye_in_hand"),
    (["--n_episodes", "0"], "--n_episodes 0: must be at least 1"),
    (["--n_workers", "-1"], "--n_workers -1: must be 0 (this process) or more"),
])
def test_bad_collect_flags_are_one_line_naming_the_flag_before_any_episode(flags: list[str], message: str,
                                                                           tmp_path: Path, udit_here: Callable) -> None:
    (tmp_path / "afile").write_text("precious")
    done = udit_here("collect", "--n_episodes", "1", "--out", "c.hdf5", *flags, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [f"udit: error: {message}"]
    assert (tmp_path / "afile").read_text() == "precious" and list(tmp_path.iterdir()) == [tmp_path / "afile"]


def test_unknown_task_is_a_one_line_error() -> None:
    with pytest.raises(UditError, match="Lift") as info:
        default_env_args("Wipe")
    assert "\n" not in str(info.value)


def test_camera_env_args() -> None:
    env_kwargs = default_env_args("Lift", cameras=["agentview"], image_size=64)["env_kwargs"]
    assert env_kwargs["has_offscreen_renderer"] and env_kwargs["use_camera_obs"]
    assert env_kwargs["camera_names"] == ["agentview"]
    assert (env_kwargs["camera_heights"], env_kwargs["camera_widths"]) == (64, 64)
    assert "camera_names" not in default_env_args("Lift")["env_kwargs"]


def test_observation_flips_images_upright() -> None:
    image = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    obs = observation({"agentview_image": image})
    # robosuite renders with OpenGL's convention, bottom row first.
    np.testing.assert_array_equal(obs["agentview_image"], image[::-1])
    assert obs["agentview_image"].dtype == np.uint8


def _red_pixels(image: np.ndarray) -> np.ndarray:
    """(row, col) of the clearly red pixels (the Lift cube) of an RGB image."""
    rgb = image.astype(int)
    return np.argwhere((rgb[..., 0] > rgb[..., 1] + 60) & (rgb[..., 0] > rgb[..., 2] + 60))


@pytest.mark.slow
def test_camera_collection_is_upright(tmp_path: Path, env: Any) -> None:
    from robosuite.utils.camera_utils import (
        get_camera_transform_matrix,
        project_points_from_world_to_camera,
    )

    out = tmp_path / "lift_images.hdf5"
    cameras = ["agentview", "robot0_eye_in_hand"]
    summary = collect("Lift", 1, out, progress=False, cameras=cameras, image_size=84)
    assert summary["n_kept"] == 1
    with h5py.File(out, "r") as file:
        assert json.loads(file["data"].attrs["env_args"]) == default_env_args("Lift", cameras=cameras)
        demo = file["data/demo_0"]
        n = int(demo.attrs["num_samples"])
        for group in ("obs", "next_obs"):
            for camera in cameras:
                images = demo[group][f"{camera}_image"]
                assert images.shape == (n, 84, 84, 3) and images.dtype == np.uint8
        first_image = demo["obs/agentview_image"][0]
        cube = demo["obs/object"][0][:3]
    # Where the red cube must appear in an upright picture (row 0 at the top).
    reset(env, 0)
    transform = get_camera_transform_matrix(env.sim, "agentview", 84, 84)
    row, col = project_points_from_world_to_camera(cube[None], transform, 84, 84)[0]
    red = _red_pixels(first_image)
    assert len(red) > 0
    centre = red.mean(axis=0)
    assert abs(centre[0] - row) < 3 and abs(centre[1] - col) < 3
    # In an upside-down image the cube would sit this far from where it belongs.
    assert abs((83 - centre[0]) - row) > 6


def test_no_success_is_an_error_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "demos.hdf5"
    # One step is far too few to lift the cube.
    with pytest.raises(UditError, match="none of 1 episodes"):
        collect("Lift", 1, out, max_steps=1, progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_camera_demos_collected_in_worker_processes_are_the_ones_one_process_writes(tmp_path: Path) -> None:
    """Rendering is most of a camera demo's cost: workers share it out, and the file is unchanged."""
    cameras = ["agentview"]
    one, two = tmp_path / "one.hdf5", tmp_path / "two.hdf5"
    collect("Lift", 3, one, seed=5, progress=False, cameras=cameras, image_size=48)
    summary = collect("Lift", 3, two, seed=5, progress=False, cameras=cameras, image_size=48, n_workers=2)
    assert summary["n_kept"] == 3
    with h5py.File(one, "r") as a, h5py.File(two, "r") as b:
        assert _demo_names(a) == _demo_names(b) == ["demo_0", "demo_1", "demo_2"]
        assert a["data"].attrs["env_args"] == b["data"].attrs["env_args"]
        for name in _demo_names(a):
            for key in ("actions", "actions_abs", "states", "obs/agentview_image", "obs/object"):
                assert np.array_equal(a[f"data/{name}/{key}"][()], b[f"data/{name}/{key}"][()]), (name, key)
        assert list(a["mask"]) == list(b["mask"])


def _collect_once(out: str) -> bool:
    from udit.sim.collect import collect_once

    return collect_once("Lift", 2, Path(out), progress=False)


@pytest.mark.slow
def test_runs_that_need_the_same_scripted_file_at_once_collect_it_once(tmp_path: Path) -> None:
    # Two grid runs starting together on the default dataset: one collects, the other waits for it.
    import multiprocessing as mp

    out = tmp_path / "data" / "lift_scripted_2.hdf5"  # its folder made on the way, as a fresh clone's data/
    with mp.get_context("spawn").Pool(2) as pool:
        collected = pool.map(_collect_once, [str(out)] * 2)
    assert sorted(collected) == [False, True]
    assert sorted(p.name for p in out.parent.iterdir()) == [f".{out.name}.lock", out.name]  # no partial file
    with h5py.File(out) as f:
        assert len(f["data"]) >= 1


def test_a_claim_held_by_a_dead_collector_holds_nobody_up(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / "lift_scripted_1.hdf5"
    # A collector killed while it held the claim: the kernel released its lock with it.
    holder = subprocess.Popen([sys.executable, "-c", "import fcntl, sys, time; f = open(sys.argv[1], 'a'); "
                               "fcntl.flock(f, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)",
                               str(tmp_path / f".{out.name}.lock")], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    holder.kill()
    holder.wait()
    assert collect_module.collect_once("Lift", 1, out, progress=False)
    assert out.is_file()
