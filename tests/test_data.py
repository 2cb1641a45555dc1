"""The robomimic datamodule: windows, padding, filters, statistics, and one-line errors on bad files."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from udit.chunking import ChunkGeometry
from udit.data.robomimic import Demos, LazyFrames, WindowDataset
from udit.errors import UditError
from udit.normalizer import Normalizer
from udit.training.datamodule import RobomimicDataModule


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def datamodule(path: Path, **kwargs) -> RobomimicDataModule:
    dm = RobomimicDataModule(path=str(path), horizon=16, n_obs_steps=2, n_action_steps=8, **kwargs)
    dm.setup("fit")
    return dm


def test_windows_pad_with_edge_frames(lift_hdf5: Path) -> None:
    dm = datamodule(lift_hdf5)
    demos = dm.train_demos
    dataset = WindowDataset(demos, ChunkGeometry(16, 2, 8))
    first = dataset[0]
    length = int(demos.lengths[0])
    actions = demos.actions[:length]
    # The first window starts one step before the episode: frame 0 is repeated.
    assert torch.equal(first["obs"]["robot0_eef_pos"][0], first["obs"]["robot0_eef_pos"][1])
    assert torch.equal(first["action"][1:], torch.from_numpy(actions[:15]))
    # The last window of the episode runs 7 steps past its end: the last action is repeated.
    last = dataset[len([w for w in dataset.windows if w[0] == 0]) - 1]
    assert torch.equal(last["action"][-8:], torch.from_numpy(actions[-1]).expand(8, -1))
    assert first["obs"]["object"].shape == (2, 10) and first["action"].shape == (16, 7)


def test_a_long_chunk_leaves_the_end_of_short_demos_out_unless_windows_pad_to_the_horizon(lift_hdf5: Path) -> None:
    """Diffusion Policy's padding lets a window run n_action_steps - 1 past a demo: at horizon 32
    the present step of a 34-step demo never passes step 10. pad_after="horizon" makes every step
    the present of one window, its chunk repeating the last action past the end."""
    demos = datamodule(lift_hdf5).train_demos
    length = int(demos.lengths[0])
    geometry = ChunkGeometry(32, 2, 8)
    present = [start + geometry.now for start in geometry.window_starts(length)]
    assert present == list(range(0, length - 32 + 8 + 1))  # the last 32 - 8 - 1 steps are never the present
    every = WindowDataset(demos, geometry, pad_after="horizon")
    present = [s + geometry.now for e, s in every.windows if e == 0]
    assert present == list(range(length))
    last = every[len(present) - 1]
    actions = torch.from_numpy(demos.actions[:length])
    assert torch.equal(last["action"][geometry.now], actions[-1])  # the present is the demo's last step
    assert torch.equal(last["action"][geometry.now:], actions[-1].expand(32 - geometry.now, -1))
    assert torch.equal(last["obs"]["robot0_eef_pos"][-1], torch.from_numpy(demos.obs["robot0_eef_pos"][length - 1]))
    dp = datamodule(lift_hdf5)
    padded = datamodule(lift_hdf5, pad_after="horizon")
    assert len(padded._windows(padded.train_demos)) > len(dp._windows(dp.train_demos))


def test_an_unknown_padding_is_refused_not_read_as_diffusion_policys() -> None:
    """A misspelt pad_after from Python (the CLI's type already refuses it) must not train on the default windows."""
    with pytest.raises(UditError, match="pad_after='horizons': choose one of action_steps, horizon"):
        ChunkGeometry(32, 2, 8).window_starts(34, "horizons")


def test_batches_gather_the_same_windows_as_items(lift_hdf5: Path) -> None:
    dm = datamodule(lift_hdf5, batch_size=4)
    batch = next(iter(dm.val_dataloader()))
    items = [WindowDataset(dm.valid_demos, ChunkGeometry(16, 2, 8))[i] for i in range(4)]
    assert torch.equal(batch["action"], torch.stack([i["action"] for i in items]))
    assert batch["obs"]["object"].shape == (4, 2, 10)


def test_train_and_valid_follow_the_mask_filters(lift_hdf5: Path) -> None:
    dm = datamodule(lift_hdf5)
    with h5py.File(lift_hdf5) as f:
        train = sorted(n.decode() for n in f["mask/train"][()])
        valid = [n.decode() for n in f["mask/valid"][()]]
    assert sorted(dm.train_demos.names) == train
    assert dm.valid_demos.names == valid
    assert not set(train) & set(valid)


def test_n_demos_limits_training_demos(lift_hdf5: Path) -> None:
    dm = datamodule(lift_hdf5, n_demos=2)
    assert len(dm.train_demos.names) == 2
    with pytest.raises(UditError, match="n_demos=99"):
        datamodule(lift_hdf5, n_demos=99)


def test_shapes_and_env_args_come_from_the_file(lift_hdf5: Path) -> None:
    dm = RobomimicDataModule(path=str(lift_hdf5))
    assert dm.action_dim == 7
    assert dm.obs_shapes == {"object": [10], "robot0_eef_pos": [3], "robot0_eef_quat": [4],
                             "robot0_gripper_qpos": [2]}
    assert dm.env_args["env_name"] == "Lift"


def test_normaliser_maps_training_range_to_unit_interval(lift_hdf5: Path) -> None:
    dm = datamodule(lift_hdf5)
    stats = dm.stats()
    norm = Normalizer({"action": 7, "robot0_eef_pos": 3, "robot0_eef_quat": 4})
    norm.fit(stats)
    pos = torch.from_numpy(dm.train_demos.obs["robot0_eef_pos"])
    y = norm.normalize("robot0_eef_pos", pos)
    assert torch.allclose(y.min(0).values, -torch.ones(3), atol=1e-5)
    assert torch.allclose(y.max(0).values, torch.ones(3), atol=1e-5)
    assert torch.allclose(norm.unnormalize("robot0_eef_pos", y), pos, atol=1e-5)
    quat = torch.from_numpy(dm.train_demos.obs["robot0_eef_quat"])
    assert torch.equal(norm.normalize("robot0_eef_quat", quat), quat)  # rotations are left alone


def test_normaliser_maps_constant_dimensions_to_zero() -> None:
    norm = Normalizer({"x": 2})
    norm.fit({"x": {"min": torch.tensor([0.0, 3.0]), "max": torch.tensor([2.0, 3.0])}})
    assert norm.normalize("x", torch.tensor([[1.0, 3.0]])).tolist() == [[0.0, 0.0]]
    assert bool(norm.fitted)


# ---- bad input: one clear error naming the file and key; the file is never touched ---------------


def copy(lift_hdf5: Path, tmp_path: Path) -> Path:
    path = tmp_path / "copy.hdf5"
    shutil.copy(lift_hdf5, path)
    return path


def expect_error(path: Path, match: str, **kwargs) -> None:
    before = digest(path) if path.exists() else None
    with pytest.raises(UditError, match=match) as info:
        datamodule(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message and (str(path) in message)
    assert (digest(path) if path.exists() else None) == before


def test_missing_file(tmp_path: Path) -> None:
    expect_error(tmp_path / "nope.hdf5", "no such file")
    assert not (tmp_path / "nope.hdf5").exists()  # a user's path is never generated


def test_truncated_file(lift_hdf5: Path, tmp_path: Path) -> None:
    path = copy(lift_hdf5, tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    expect_error(path, "not a readable HDF5 file|cannot be read")


def test_not_hdf5(tmp_path: Path) -> None:
    path = tmp_path / "notes.hdf5"
    path.write_text("not a dataset")
    expect_error(path, "not a readable HDF5 file")


def test_hdf5_without_robomimic_layout(tmp_path: Path) -> None:
    path = tmp_path / "other.hdf5"
    with h5py.File(path, "w") as f:
        f["images"] = np.zeros((3, 4))
    expect_error(path, "not a robomimic dataset")


def test_missing_observation_key(lift_hdf5: Path) -> None:
    expect_error(lift_hdf5, r"data/demo_\d+ has no key 'obs/nonexistent'", obs_keys=["object", "nonexistent"])


def test_nan_actions(lift_hdf5: Path, tmp_path: Path) -> None:
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        f["data/demo_2/actions"][3, 1] = np.nan
    expect_error(path, r"data/demo_2/actions contains NaN")


@pytest.mark.parametrize("demo, key, value", [("demo_1", "object", np.nan), ("demo_4", "robot0_eef_pos", np.inf),
                                               ("demo_2", "robot0_gripper_qpos", -np.inf)])
def test_non_finite_observations_are_named_with_their_step(demo: str, key: str, value: float, lift_hdf5: Path,
                                                           tmp_path: Path) -> None:
    """A single NaN would otherwise train a NaN model that exits 0 (one of them is in the valid split)."""
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        f[f"data/{demo}/obs/{key}"][4, 0] = value
    expect_error(path, rf"data/{demo}/obs/{key} contains NaN or inf \(first at step 4 of \d+\)")


def with_obs(lift_hdf5: Path, tmp_path: Path, key: str, change) -> Path:
    """A copy of the Lift file whose dataset ``key`` holds ``change(its values)`` (any dtype or shape)."""
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        values = f[key][()]
        del f[key]
        f[key] = change(values)
    return path


def test_observations_stored_as_strings_are_refused(lift_hdf5: Path, tmp_path: Path) -> None:
    path = with_obs(lift_hdf5, tmp_path, "data/demo_0/obs/object", lambda v: np.array([b"cube"] * len(v)))
    expect_error(path, r"data/demo_0/obs/object holds \|S4 values, expected real numbers")


def test_complex_observations_are_refused_not_cast(lift_hdf5: Path, tmp_path: Path) -> None:
    """Casting would drop the imaginary part without a word."""
    path = with_obs(lift_hdf5, tmp_path, "data/demo_3/obs/object", lambda v: v.astype(np.complex64))
    expect_error(path, r"data/demo_3/obs/object holds complex64 values, expected real numbers")


def test_a_demo_whose_observations_have_another_shape(lift_hdf5: Path, tmp_path: Path) -> None:
    # [T, 10, 1] where the others are [T, 10]
    path = with_obs(lift_hdf5, tmp_path, "data/demo_2/obs/object", lambda v: v[..., None])
    expect_error(path, r"data/demo_2/obs/object has steps of shape \[10, 1\], data/demo_0/obs/object of "
                       r"shape \[10\]; expected every demo alike")


@pytest.mark.parametrize("flag", ["train_filter", "valid_filter"])
def test_a_named_filter_key_must_exist(flag: str, lift_hdf5: Path) -> None:
    """Without it the run would silently train (or validate) on other demos than the user asked for."""
    expect_error(lift_hdf5, rf"--data\.{flag}=nope: .* has no mask/nope; its filter keys: train, valid",
                 **{flag: "nope"})


def test_a_file_without_masks_still_trains_on_every_demo_under_the_default_filters(lift_hdf5: Path,
                                                                                   tmp_path: Path) -> None:
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        del f["mask"]
    dm = datamodule(path)
    assert len(dm._read_meta()["train"]) == 6 and dm._read_meta()["valid"] == []


def test_wrong_action_width(lift_hdf5: Path, tmp_path: Path) -> None:
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        actions = f["data/demo_3/actions"][()]
        del f["data/demo_3/actions"]
        f["data/demo_3/actions"] = actions[:, :6]
    expect_error(path, r"data/demo_3/actions has width 6, expected 7")


def test_demos_load_every_selected_demo(lift_hdf5: Path) -> None:
    demos = Demos(lift_hdf5, ["object"], ["demo_0", "demo_1"])
    assert len(demos.actions) == demos.lengths.sum() and len(demos.obs["object"]) == len(demos.actions)


IMAGE_KEYS = ["agentview_image", "robot0_eye_in_hand_image", "robot0_eef_pos"]


def test_lazy_images_give_the_same_batches_as_in_memory(camera_hdf5: Path) -> None:
    names = ["demo_0", "demo_1"]
    eager = WindowDataset(Demos(camera_hdf5, IMAGE_KEYS, names), ChunkGeometry(16, 2, 8))
    lazy = WindowDataset(Demos(camera_hdf5, IMAGE_KEYS, names, images_in_memory=False), ChunkGeometry(16, 2, 8))
    assert isinstance(lazy.demos.obs["agentview_image"], LazyFrames)
    assert isinstance(lazy.demos.obs["robot0_eef_pos"], np.ndarray)  # low-dim keys are always in memory
    indices = list(np.random.default_rng(0).permutation(len(eager))[:40])
    a, b = eager.__getitems__(indices), lazy.__getitems__(indices)
    for key in IMAGE_KEYS:
        assert a["obs"][key].dtype == b["obs"][key].dtype and torch.equal(a["obs"][key], b["obs"][key])
    assert torch.equal(a["action"], b["action"])


def test_lazy_images_load_in_worker_processes(camera_hdf5: Path) -> None:
    """Each DataLoader worker opens the file itself; the batches equal the in-memory ones."""
    def batches(**kwargs) -> list[dict]:
        dm = datamodule(camera_hdf5, obs_keys=IMAGE_KEYS, valid_filter=None, batch_size=8, **kwargs)
        return list(dm._loader(dm.train_demos, shuffle=False))

    eager = batches()
    lazy = batches(images_in_memory_gb=0, num_workers=2)
    assert len(eager) == len(lazy)
    for a, b in zip(eager, lazy):
        assert torch.equal(a["obs"]["agentview_image"], b["obs"]["agentview_image"])


def test_image_datasets_above_the_memory_limit_stay_on_disk(camera_hdf5: Path) -> None:
    keys = ["agentview_image", "robot0_eef_pos"]
    assert isinstance(datamodule(camera_hdf5, obs_keys=keys).train_demos.obs["agentview_image"], np.ndarray)
    small_limit = datamodule(camera_hdf5, obs_keys=keys, images_in_memory_gb=1e-6)
    assert isinstance(small_limit.train_demos.obs["agentview_image"], LazyFrames)


def test_a_folder_as_the_dataset_path(tmp_path: Path) -> None:
    """A folder is read as a LeRobot dataset; one without its metadata is refused as neither kind."""
    with pytest.raises(UditError, match=rf"^{tmp_path}/meta/info.json: missing; expected a LeRobot v3.0 dataset "
                                        r"folder \(meta/info.json, meta/episodes, data/\) or a robomimic HDF5 file$"):
        datamodule(tmp_path)


def test_one_dimensional_and_empty_actions(lift_hdf5: Path, tmp_path: Path) -> None:
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        actions = f["data/demo_1/actions"][()]
        del f["data/demo_1/actions"]
        f["data/demo_1/actions"] = actions[:, 0]
    expect_error(path, r"data/demo_1/actions has shape \(\d+,\), expected \[steps >= 1, action width\]")
    (tmp_path / "b").mkdir()
    path = copy(lift_hdf5, tmp_path / "b")
    with h5py.File(path, "a") as f:
        del f["data/demo_0/actions"]
        f["data/demo_0/actions"] = np.zeros((0, 7), dtype=np.float32)
    expect_error(path, r"data/demo_0/actions has shape \(0, 7\), expected \[steps >= 1, action width\]")


@pytest.mark.parametrize("names, message", [([], "mask/train names no demo to train on"),
                                            (["demo_0", "demo_99"], "mask/train names demos that are not in "
                                                                    "data/: demo_99")])
def test_bad_train_masks(names: list[str], message: str, lift_hdf5: Path, tmp_path: Path) -> None:
    path = copy(lift_hdf5, tmp_path)
    with h5py.File(path, "a") as f:
        del f["mask/train"]
        f["mask/train"] = np.array(names, dtype="S")
    expect_error(path, message)


def test_demos_too_short_for_one_window(lift_hdf5: Path) -> None:
    dm = RobomimicDataModule(path=str(lift_hdf5), horizon=64, n_obs_steps=2, n_action_steps=8)
    with pytest.raises(UditError, match=r"is long enough for one window: a window of horizon 64 needs 56 steps"):
        dm.setup("fit")  # when the data is read, before the Trainer starts
