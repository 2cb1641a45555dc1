"""A robot's own data: actions and states of any width train, export, serve and act, with no simulator
(no env_args: rollouts are off, the actions' meaning is reported as unknown, the control rate is the
one the user states)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from robomimic_layout import published_file, robot_file

from udit.checkpoints import load_policy
from udit.errors import UditError
from udit.serve.client import PolicyClient
from udit.training.cli import UditCLI
from udit.training.datamodule import RobomimicDataModule

ROOT = Path(__file__).resolve().parents[1]
# A bimanual pair of arms (two 7-D arm commands) and a 6-joint arm, each with low-dim keys of its own widths.
ROBOTS = {"bimanual": (14, {"joint_pos": 14, "gripper_pos": 2, "wrist_wrench": 12}),
          "arm6": (6, {"joint_pos": 6, "tool_pos": 3})}


def fit(data: Path, runs: Path, keys: list[str], *extra: str) -> UditCLI:
    """A few training steps of a tiny U-DiT, no wandb (the flags a new user would give, and no rollout flag)."""
    return UditCLI(["fit", "--data.path", str(data), "--data.obs_keys", json.dumps(keys),
                    "--trainer.default_root_dir", str(runs), "--model.width", "16", "--model.head_dim", "8",
                    "--data.batch_size", "16", "--trainer.max_steps", "3", "--model.num_inference_steps", "2",
                    "--wandb.mode", "disabled", "--trainer.enable_progress_bar", "false",
                    "--trainer.enable_model_summary", "false", *extra])


@pytest.mark.slow
@pytest.mark.parametrize("robot", list(ROBOTS))
def test_a_robots_own_data_of_any_width_trains_exports_serves_and_acts(
        robot: str, tmp_path: Path, udit_here: Callable, caplog: pytest.LogCaptureFixture) -> None:
    width, dims = ROBOTS[robot]
    data = robot_file(tmp_path / f"{robot}.hdf5", width, dims)
    rate = ["--data.control_hz", "15"] if robot == "arm6" else []  # stated for one, unknown for the other
    with caplog.at_level(logging.INFO):
        fit(data, tmp_path / "runs", list(dims), *rate)
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("rollouts: ")]
    assert said == [f"rollouts: off ({data} has no data.attrs['env_args'], so there is no simulator to roll out "
                    "in)"]
    run = tmp_path / "runs" / "version_0"
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["rollout"]["n_episodes"] == 0  # the run's record says what ran
    ckpt = run / "checkpoints" / "last.ckpt"
    assert udit_here("export", "--ckpt_path", str(ckpt), "--out", "exported", cwd=tmp_path).returncode == 0
    folder = tmp_path / "exported"
    card = (folder / "README.md").read_text()
    assert f"{width}-D actions" in card and "robosuite" not in card.split("---")[1]  # no simulator in its tags
    policy = load_policy(folder)
    hz = 15.0 if rate else None
    assert policy.hparams.action_dim == width and policy.hparams.control_hz == hz

    server = subprocess.Popen([sys.executable, "-m", "udit.cli", "serve", "--ckpt_path", str(folder), "--port", "0",
                               "--device", "cpu"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        banner = server.stdout.readline()
        assert " on tcp://127.0.0.1:" in banner, server.stderr.read()
        with PolicyClient(banner.split(" on ")[1].split(";")[0]) as client:
            info = client.info
            assert info["action_dim"] == width and info["n_obs_steps"] == 2 and info["control_hz"] == hz
            assert info["obs"] == {k: {"shape": [d], "dtype": "float32"} for k, d in dims.items()}
            assert info["action"]["known"] is False and info["action"]["kind"] is None
            assert f"the dataset's actions as stored ({width} wide)" in info["action"]["note"]
            rng = np.random.default_rng(0)
            steps = [{k: rng.normal(size=d) for k, d in dims.items()} for _ in range(10)]
            client.reset(seed=5)
            remote = np.stack([client.act(o) for o in steps])
    finally:
        server.terminate()
        server.communicate(timeout=30)
    policy.reset(seed=5)
    local = np.stack([policy.act({k: v.astype(np.float32) for k, v in o.items()}) for o in steps])
    assert remote.shape == (10, width) and np.array_equal(remote, local)


def test_rollout_flags_on_data_without_a_simulator_are_refused_in_one_line(tmp_path: Path,
                                                                          udit_here: Callable) -> None:
    data = robot_file(tmp_path / "arm6.hdf5", 6, {"joint_pos": 6})
    done = udit_here("fit", "--data.path", str(data), "--data.obs_keys", '["joint_pos"]', "--rollout.n_episodes",
                     "5", "--trainer.default_root_dir", str(tmp_path / "runs"), "--wandb.mode", "disabled",
                     cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr == (f"udit: error: --rollout.n_episodes sets rollouts, and {data} has no "
                           "data.attrs['env_args'], so there is no simulator to roll out in: drop it\n")


def test_the_control_rate_is_the_files_or_the_users_and_never_two(tmp_path: Path) -> None:
    simulated = published_file(tmp_path / "lift.hdf5", "lift", images=False)  # env_args' control_freq 20
    assert RobomimicDataModule(str(simulated)).control_hz == 20.0
    assert RobomimicDataModule(str(simulated), control_hz=20).control_hz == 20.0
    with pytest.raises(UditError, match=r"^--data.control_hz 10: .*lift.hdf5 was recorded at 20 Hz \(its env_args' "
                                        r"control_freq\); leave the flag out$"):
        RobomimicDataModule(str(simulated), control_hz=10).control_hz  # noqa: B018 - read, it refuses
    own = robot_file(tmp_path / "arm6.hdf5", 6, {"joint_pos": 6})
    assert RobomimicDataModule(str(own), obs_keys=["joint_pos"]).control_hz is None
    assert RobomimicDataModule(str(own), obs_keys=["joint_pos"], control_hz=12.5).control_hz == 12.5


def test_the_absolute_spaces_take_one_7d_pose_and_refuse_other_widths(tmp_path: Path) -> None:
    import h5py

    own = robot_file(tmp_path / "arm6.hdf5", 14, {"joint_pos": 6})
    with h5py.File(own, "a") as f:
        for name in f["data"]:
            f["data"][name]["actions_abs"] = f["data"][name]["actions"][()]
    with pytest.raises(UditError, match=r"^.*arm6.hdf5: data/demo_0/actions_abs is 14 wide: --data.action_space "
                                        r"absolute_6d reads 7-D poses \(position, rotation vector, gripper\); train "
                                        r"on the file's actions as stored with --data.action_space delta$"):
        RobomimicDataModule(str(own), obs_keys=["joint_pos"], action_space="absolute_6d").action_dim  # noqa: B018
    assert RobomimicDataModule(str(own), obs_keys=["joint_pos"]).action_dim == 14
