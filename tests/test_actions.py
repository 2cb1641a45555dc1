"""Action spaces: rotation conversions, absolute targets that replay the demonstrations, env controller setup."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from udit import actions
from udit.sim.env import with_input_type
from udit.training.datamodule import RobomimicDataModule


def random_rotvecs(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_rotvec()


def test_6d_round_trip_is_the_same_rotation() -> None:
    rotvec = random_rotvecs(100)
    back = actions.rot6d_to_rotvec(actions.rotvec_to_6d(rotvec))
    assert np.allclose(Rotation.from_rotvec(back).as_matrix(), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-9)


def test_6d_decoding_projects_a_noisy_prediction_onto_a_rotation() -> None:
    rotvec = random_rotvecs(50, seed=1)
    noisy = 1.3 * actions.rotvec_to_6d(rotvec) + 0.01 * np.random.default_rng(0).standard_normal((50, 6))
    back = Rotation.from_rotvec(actions.rot6d_to_rotvec(noisy))
    assert np.degrees((back.inv() * Rotation.from_rotvec(rotvec)).magnitude()).max() < 3.0


def test_closest_rotvec_removes_the_half_turn_flip() -> None:
    # A gripper pointing down is a half turn: scipy alternates between (pi, 0, 0)-like and (-pi, 0, 0)-like forms.
    wobble = Rotation.from_rotvec(0.05 * np.random.default_rng(0).standard_normal((200, 3)))
    rotations = wobble * Rotation.from_rotvec([np.pi, 0.0, 0.0])
    raw = rotations.as_rotvec()
    assert np.ptp(raw[:, 0]) > 6.0  # the flip is there
    fixed = actions.closest_rotvec(raw, raw[0])
    assert np.ptp(fixed, axis=0).max() < 1.0  # only the wobble is left
    assert np.allclose(Rotation.from_rotvec(fixed).as_matrix(), rotations.as_matrix(), atol=1e-9)


def test_policy_targets_have_the_right_width_and_map_back_to_env_actions(lift_hdf5: Path) -> None:
    with h5py.File(lift_hdf5) as f:
        stored = f["data/demo_0/actions_abs"][()]
    for space, width in (("absolute", 7), ("absolute_6d", 10)):
        target = actions.from_dataset(stored, space)
        assert target.shape == (len(stored), width) and target.dtype == np.float32
        env = actions.to_env(torch.from_numpy(target), space).numpy()
        assert env.shape == stored.shape
        assert np.allclose(env[:, :3], stored[:, :3]) and np.allclose(env[:, 6:], stored[:, 6:])
        same = Rotation.from_rotvec(env[:, 3:6]).as_matrix() - Rotation.from_rotvec(stored[:, 3:6]).as_matrix()
        assert np.abs(same).max() < 1e-5


def test_with_input_type_switches_the_arm_controller() -> None:
    from udit.sim.env import default_env_args

    env_args = default_env_args("Lift")
    absolute = with_input_type(env_args, "absolute_6d")
    assert absolute["env_kwargs"]["controller_configs"]["body_parts"]["right"]["input_type"] == "absolute"
    assert env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]["input_type"] == "delta"  # not mutated
    delta = with_input_type(absolute, "delta")
    assert delta["env_kwargs"]["controller_configs"]["body_parts"]["right"]["input_type"] == "delta"


@pytest.mark.slow
def test_absolute_actions_replay_the_delta_demonstration(lift_hdf5: Path) -> None:
    """Stepping an absolute-input env with actions_abs retraces the recorded states and succeeds."""
    from udit.sim.env import make_env, reset
    from udit.sim.tasks import robosuite_success as is_success

    with h5py.File(lift_hdf5) as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        demo = f["data/demo_0"]
        seed, states, absolute = int(demo.attrs["seed"]), demo["states"][()], demo["actions_abs"][()]
    env = make_env(with_input_type(env_args, "absolute"))
    try:
        reset(env, seed)
        errors = []
        for state, action in zip(states, absolute):
            errors.append(np.abs(env.sim.get_state().flatten() - state).max())
            env.step(action)
        assert max(errors) < 1e-4
        assert is_success(env)
    finally:
        env.close()


def test_datamodule_reads_the_action_space(lift_hdf5: Path) -> None:
    widths = {}
    for space in actions.ACTION_SPACES:
        dm = RobomimicDataModule(path=str(lift_hdf5), action_space=space)
        dm.setup("fit")
        widths[space] = (dm.action_dim, dm.train_demos.actions.shape[1])
        controller = dm.env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
        assert controller["input_type"] == ("delta" if space == "delta" else "absolute")
    assert widths == {"delta": (7, 7), "absolute": (7, 7), "absolute_6d": (10, 10)}


def test_absolute_targets_agree_between_splits(lift_hdf5: Path) -> None:
    """Train and valid rotation vectors are measured against one reference, so they lie together."""
    dm = RobomimicDataModule(path=str(lift_hdf5), action_space="absolute")
    dm.setup("fit")
    train, valid = dm.train_demos.actions[:, 3:6], dm.valid_demos.actions[:, 3:6]
    assert np.abs(valid.mean(0) - train.mean(0)).max() < 0.5
    assert np.ptp(np.concatenate([train, valid]), axis=0).max() < 1.0
