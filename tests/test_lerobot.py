"""LeRobot v3.0 datasets: read for training (a dataset LeRobot's own writer made), summarised and played
by udit data, refused in one line when malformed, and converted from and to robomimic files."""

from __future__ import annotations

import importlib.util
import io
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from udit.data.convert import convert
from udit.errors import UditError
from udit.training.datamodule import RobomimicDataModule

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "tests" / "data" / "lerobot_arm"  # tests/data/make_lerobot_fixture.py wrote it with lerobot 0.4.4
DATA = ARM / "data" / "chunk-000" / "file-000.parquet"
EPISODES = ARM / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
VIDEO = ARM / "videos" / "observation.images.front" / "chunk-000" / "file-000.mp4"


def fixture_module():
    spec = importlib.util.spec_from_file_location("make_lerobot_fixture", ARM.parent / "make_lerobot_fixture.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def datamodule(path: Path, obs_keys: list[str], **kwargs) -> RobomimicDataModule:
    dm = RobomimicDataModule(path=str(path), obs_keys=obs_keys, horizon=16, n_obs_steps=2, n_action_steps=8, **kwargs)
    dm.setup("fit")
    return dm


def test_a_lerobot_dataset_reads_as_its_writer_stored_it() -> None:
    dm = datamodule(ARM, ["state", "front_image"])
    assert dm.obs_shapes == {"state": [6], "front_image": [64, 64, 3]} and dm.action_dim == 6
    assert dm.env_args is None
    # LeRobot writes one split, train 0:3: a seeded tenth of the episodes (one of three) validates.
    assert dm.train_demos.names + dm.valid_demos.names == ["episode_0", "episode_1", "episode_2"]
    rows = pq.read_table(DATA).to_pydict()
    by_episode = {e: [i for i, x in enumerate(rows["episode_index"]) if x == e] for e in range(3)}
    for demos in (dm.train_demos, dm.valid_demos):
        want = [i for name in demos.names for i in by_episode[int(name.split("_")[1])]]
        np.testing.assert_array_equal(demos.actions, np.array(rows["action"], dtype=np.float32)[want])
        np.testing.assert_array_equal(demos.obs["state"], np.array(rows["observation.state"], dtype=np.float32)[want])
    # Each decoded frame is the scene its row's state drew, up to AV1's loss (LeRobot's default codec), and
    # further from the scene five rows away: the frames sit at the rows' timestamps, episode by episode.
    frames = dm.train_demos.obs["front_image"].astype(float)
    drawn = np.stack([fixture_module().frame(s) for s in dm.train_demos.obs["state"]]).astype(float)
    error = np.abs(frames - drawn).mean(axis=(1, 2, 3))
    shifted = np.abs(frames[5:] - drawn[:-5]).mean(axis=(1, 2, 3))
    assert error.max() < 5 and error.mean() < 1 and shifted.mean() > 3 * error.mean(), (error, shifted)
    assert frames.shape == (sum(dm.train_demos.lengths), 64, 64, 3)
    assert dm.train_demos.obs["front_image"].dtype == np.uint8
    # The normaliser's range is the training episodes' own, not meta/stats.json's (which covers all three).
    stats = dm.stats()
    torch.testing.assert_close(stats["action"]["min"], torch.from_numpy(dm.train_demos.actions.min(0)))


@pytest.mark.slow
@pytest.mark.parametrize("obs_keys", ["[state]", "[front_image, state]"])
def test_a_lerobot_dataset_trains_for_20_steps(obs_keys: str, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from udit.training.cli import UditCLI

    caplog.set_level("INFO")
    camera = "front_image" in obs_keys
    encoder = ["--model.obs_encoder", "small_cnn", "--model.obs_encoder_kwargs", "{crop: 56}"] if camera else []
    cli = UditCLI(["fit", "--data.path", str(ARM), "--data.obs_keys", obs_keys, "--trainer.default_root_dir",
                   str(tmp_path), "--model.width", "16", "--model.head_dim", "8", "--model.horizon", "16",
                   "--data.batch_size", "32", "--trainer.max_steps", "20", "--trainer.enable_progress_bar", "false",
                   "--wandb.mode", "disabled", *encoder])
    assert cli.trainer.global_step == 20 and cli.model.hparams.action_dim == 6
    assert cli.model.hparams.obs_shapes == {"state": [6], **({"front_image": [64, 64, 3]} if camera else {})}
    assert (tmp_path / "version_0" / "checkpoints" / "last.ckpt").is_file()
    assert (f"rollouts: off ({ARM} has no simulator metadata (env_args; --data.env_task TASK names the robosuite "
            "task of data recorded in one), so there is no simulator to roll out in)") in caplog.messages


def test_rollouts_asked_for_on_the_command_line_are_refused_without_an_environment(tmp_path: Path) -> None:
    from udit.training.cli import UditCLI

    with pytest.raises(UditError, match=rf"^--rollout.n_episodes sets rollouts, and {ARM} has no simulator metadata"):
        UditCLI(["fit", "--data.path", str(ARM), "--data.obs_keys", "[state]", "--rollout.n_episodes", "2",
                 "--trainer.default_root_dir", str(tmp_path), "--model.width", "16", "--model.head_dim", "8",
                 "--wandb.mode", "disabled"])


def test_info_summarises_a_lerobot_dataset(udit_here: Callable) -> None:
    done = udit_here("data", "info", str(ARM), "--json", cwd=ARM.parent)
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    assert (info["n_demos"], info["n_samples"], info["lengths"]) == (3, 82, {"min": 24, "mean": 82 / 3, "max": 30})
    assert info["obs"] == {"state": {"shape": [6], "dtype": "float32", "n_demos": 3, "feature": "observation.state"},
                           "front_image": {"shape": [64, 64, 3], "dtype": "uint8", "n_demos": 3, "stored": "video",
                                           "feature": "observation.images.front"}}
    actions = np.array(pq.read_table(DATA).column("action").to_pylist(), dtype=np.float32)
    assert info["actions"]["shape"] == [6]
    np.testing.assert_array_equal(info["actions"]["max"], actions.max(0).astype(float))
    assert info["format"] == {"name": "LeRobot", "codebase_version": "v3.0", "fps": 10.0, "robot_type": "toy_arm",
                              "tasks": ["move the square to its goal"]}
    assert info["split"] == {"train": 2, "valid": 1, "validation": "a seeded tenth of the training episodes (seed 0)"}
    text = udit_here("data", "info", str(ARM), cwd=ARM.parent).stdout.splitlines()
    assert "normaliser    the training episodes' own min and max (udit does not use meta/stats.json)" in text
    assert text[1] == "format        LeRobot v3.0, 10 fps, robot toy_arm, 1 task (move the square to its goal)"
    assert "environment   none (no simulator metadata: rollouts are off unless --data.env_task TASK names its " \
           "robosuite task)" in text


def test_play_writes_an_episode_as_its_camera_recorded_it(tmp_path: Path, udit_here: Callable) -> None:
    import imageio.v3 as iio

    out = tmp_path / "episode.mp4"
    done = udit_here("data", "play", str(ARM), "--demo", "1", "--camera", "front", "--out", str(out), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"wrote {out}: 28 frames of episode_1 from front (64 px, 10 fps)"
    frames = iio.imread(out).astype(float)
    dm = datamodule(ARM, ["front_image"], valid_filter=None)
    recorded = dm.train_demos.obs["front_image"][24:52].astype(float)
    assert frames.shape == recorded.shape and np.abs(frames - recorded).mean() < 4
    refused = udit_here("data", "play", str(ARM), "--camera", "top", "--out", str(out.with_name("x.mp4")), cwd=tmp_path)
    assert refused.returncode == 2 and refused.stderr == (
        f"udit: error: --camera 'top': {ARM} recorded no such camera (its cameras: front) and holds no simulator "
        "states (sim_state) and env_args to render one\n")


# ---- refusals: one line naming the file and the key -------------------------------------------------

def copy_arm(tmp_path: Path) -> Path:
    return Path(shutil.copytree(ARM, tmp_path / "arm"))


def edit_info(root: Path, change: Callable[[dict], None]) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))


def edit_table(path: Path, name: str, change: Callable[[list], list]) -> None:
    table = pq.read_table(path)
    at = table.schema.get_field_index(name)
    column = pa.array(change(table.column(name).to_pylist()), table.schema.field(name).type)
    pq.write_table(table.set_column(at, name, column), path)


def no_info(root: Path) -> None:
    (root / "meta" / "info.json").unlink()


def older_version(root: Path) -> None:
    edit_info(root, lambda info: info.update(codebase_version="v2.1"))


def wider_state(root: Path) -> None:
    edit_info(root, lambda info: info["features"]["observation.state"].update(shape=[7]))


def late_video(root: Path) -> None:
    edit_table(root / EPISODES.relative_to(ARM), "videos/observation.images.front/from_timestamp",
               lambda starts: [*starts[:2], starts[2] + 0.55])


def nan_action(root: Path) -> None:
    def poison(rows: list) -> list:
        rows[24 + 3][2] = float("nan")  # episode 1's step 3
        return rows

    edit_table(root / DATA.relative_to(ARM), "action", poison)


REFUSALS = {
    "no info.json": (no_info, "{root}/meta/info.json: missing; expected a LeRobot v3.0 dataset folder"),
    "older version": (older_version, "{root}/meta/info.json: codebase_version 'v2.1'; udit reads LeRobot v3.0 datasets "
                                     "(lerobot's lerobot.datasets.v30.convert_dataset_v21_to_v30 converts v2.1 ones)"),
    "shape disagrees": (wider_state, "{root}/data/chunk-000/file-000.parquet: column 'observation.state' holds 6 "
                                     "values per row, but meta/info.json's features['observation.state'] has "
                                     "shape [7]"),
    "no frame at a timestamp": (late_video, "{root}/videos/observation.images.front/chunk-000/file-000.mp4: no frame "
                                            "at 5.7500 s (within 0.0001 s) for row 0 of episode 2 (from_timestamp "
                                            "5.7500 + timestamp 0.0000); 30 of its 30 frames are missing"),
    "NaN action": (nan_action, "{root}/data/chunk-000/file-000.parquet: action of episode_1 contains NaN or inf "
                               "(first at step 3 of 28)"),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_a_malformed_lerobot_dataset_is_refused_in_one_line(case: str, tmp_path: Path, udit_here: Callable) -> None:
    change, message = REFUSALS[case]
    root = copy_arm(tmp_path)
    change(root)
    expected = message.format(root=root)
    with pytest.raises(UditError) as refused:
        datamodule(root, ["state", "front_image"], valid_filter=None)
    assert str(refused.value).startswith(expected) and "\n" not in str(refused.value), refused.value
    if case != "no frame at a timestamp":  # info reads no frames
        done = udit_here("data", "info", str(root), cwd=tmp_path)
        assert done.returncode == 2 and done.stderr.startswith("udit: error: " + expected), done.stderr
        assert len(done.stderr.splitlines()) == 1


def test_an_observation_key_the_dataset_lacks_is_named_with_those_it_has() -> None:
    with pytest.raises(UditError, match=rf"^{ARM}: no feature for observation key 'object'; its keys: state "
                                        r"\(observation.state\), front_image \(observation.images.front\) "
                                        r"\(choose with --data.obs_keys\)$"):
        RobomimicDataModule(path=str(ARM)).setup("fit")


# ---- udit data convert ------------------------------------------------------------------------------

def read_demos(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        data = f["data"]
        return {"env_args": json.loads(data.attrs["env_args"]),
                "masks": {k: [n.decode() for n in v[()]] for k, v in f["mask"].items()},
                "demos": {name: {"attrs": dict(g.attrs), **{k: g[k][()] for k in g if k not in ("obs", "next_obs")},
                                 "obs": {k: v[()] for k, v in g["obs"].items()}} for name, g in data.items()}}


def check_round_trip(original: Path, back: Path, frame_error: float) -> float:
    """Every action, state and low-dim observation of ``back`` equals ``original``'s in float32; frames
    are within ``frame_error`` of it at most; returns the frames' mean error."""
    a, b = read_demos(original), read_demos(back)
    assert a["env_args"] == b["env_args"] and a["masks"] == b["masks"] and a["demos"].keys() == b["demos"].keys()
    errors = []
    for name, demo in a["demos"].items():
        other = b["demos"][name]
        assert other["attrs"]["model_file"] == demo["attrs"]["model_file"]
        assert other["attrs"]["seed"] == demo["attrs"]["seed"]
        for key in ("actions", "actions_abs", "states", "rewards", "dones"):
            np.testing.assert_array_equal(other[key].astype(np.float32), demo[key].astype(np.float32), err_msg=key)
        np.testing.assert_array_equal(other["states"], demo["states"])  # float64 kept as it was
        assert other["obs"].keys() == demo["obs"].keys()
        for key, value in demo["obs"].items():
            if value.dtype == np.uint8:
                error = np.abs(other["obs"][key].astype(int) - value)
                assert other["obs"][key].shape == value.shape and error.max() <= frame_error, (key, error.max())
                errors.append(error.mean())
            else:
                np.testing.assert_array_equal(other["obs"][key], value.astype(np.float32), err_msg=key)
    return float(np.mean(errors)) if errors else 0.0


def test_convert_round_trips_a_udit_file_exactly(lift_hdf5: Path, tmp_path: Path, udit_here: Callable) -> None:
    folder, back = tmp_path / "lift_lerobot", tmp_path / "back.hdf5"
    done = udit_here("data", "convert", str(lift_hdf5), str(folder), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"wrote {folder}: LeRobot v3.0, 6 episodes, ") and "at 20 fps" in done.stdout
    info = json.loads((folder / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["udit"]["env_args"]["env_name"] == "Lift"
    assert udit_here("data", "convert", str(folder), str(back), cwd=tmp_path).returncode == 0
    check_round_trip(lift_hdf5, back, frame_error=0)
    # The folder trains on what the file does: the same demos, batches and statistics.
    keys = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
    original, converted = datamodule(lift_hdf5, keys), datamodule(folder, keys)
    assert converted.env_args == original.env_args and converted.action_dim == original.action_dim == 7
    assert [n.replace("episode", "demo") for n in converted.train_demos.names] == original.train_demos.names
    assert [n.replace("episode", "demo") for n in converted.valid_demos.names] == original.valid_demos.names
    for k in ("action", *keys):
        for bound in ("min", "max"):
            assert torch.equal(converted.stats()[k][bound], original.stats()[k][bound])
    torch.manual_seed(0)
    first = next(iter(original.train_dataloader()))
    torch.manual_seed(0)
    again = next(iter(converted.train_dataloader()))
    assert torch.equal(first["action"], again["action"])
    assert all(torch.equal(first["obs"][k], again["obs"][k]) for k in keys)


@pytest.mark.slow
def test_convert_round_trips_camera_frames_within_the_codecs_error(camera_hdf5: Path, tmp_path: Path) -> None:
    folder = tmp_path / "cams"
    convert(camera_hdf5, folder)
    convert(folder, tmp_path / "back.hdf5")
    # 4:4:4 H.264 at crf 0: only the RGB <-> YUV rounding (measured: max 2, mean 0.39 of 255).
    assert check_round_trip(camera_hdf5, tmp_path / "back.hdf5", frame_error=2) < 0.5
    convert(camera_hdf5, tmp_path / "compact", video="compact")
    convert(tmp_path / "compact", tmp_path / "compact.hdf5")
    assert check_round_trip(camera_hdf5, tmp_path / "compact.hdf5", frame_error=255) < 2.5


def test_convert_refuses_to_overwrite_and_flags_that_do_not_apply(lift_hdf5: Path, tmp_path: Path,
                                                                  udit_here: Callable) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    done = udit_here("data", "convert", str(lift_hdf5), str(taken), cwd=tmp_path)
    assert (done.returncode, done.stderr) == (2, f"udit: error: DST {taken}: file exists; choose another path\n")
    assert list(taken.iterdir()) == []
    done = udit_here("data", "convert", str(ARM), str(tmp_path / "x.hdf5"), "--fps", "30", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr == (
        f"udit: error: --fps 30.0: sets how a robomimic file becomes a LeRobot dataset; {ARM} is one already\n")
    assert not (tmp_path / "x.hdf5").exists()


def test_a_lerobot_dataset_converts_to_a_robomimic_file_that_trains_on_the_same_episodes(tmp_path: Path) -> None:
    back = tmp_path / "arm.hdf5"
    convert(ARM, back)
    with h5py.File(back, "r") as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1", "demo_2"]
        assert f["data/demo_1/obs/front_image"].shape == (28, 64, 64, 3) and "env_args" not in f["data"].attrs
    folder, file = datamodule(ARM, ["state", "front_image"]), datamodule(back, ["state", "front_image"])
    assert [n.replace("episode", "demo") for n in folder.valid_demos.names] == file.valid_demos.names
    np.testing.assert_array_equal(folder.train_demos.actions, file.train_demos.actions)
    np.testing.assert_array_equal(folder.train_demos.obs["front_image"], file.train_demos.obs["front_image"])


# ---- rollouts from data that does not say where it was recorded -------------------------------------

@pytest.fixture
def anonymous_lift(lift_hdf5: Path, tmp_path: Path) -> Path:
    """Converted Lift demos without their env_args, as a LeRobot dataset recorded elsewhere would come."""
    folder = tmp_path / "lift"
    convert(lift_hdf5, folder)
    edit_info(folder, lambda info: info["udit"].pop("env_args"))
    return folder


def test_env_task_gives_rollouts_the_tasks_environment(anonymous_lift: Path, lift_hdf5: Path) -> None:
    keys = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
    assert RobomimicDataModule(path=str(anonymous_lift), obs_keys=keys).env_args is None
    given = RobomimicDataModule(path=str(anonymous_lift), obs_keys=keys, env_task="Lift").env_args
    assert given == RobomimicDataModule(path=str(lift_hdf5), obs_keys=keys).env_args
    converted = anonymous_lift.with_name("with_env")
    convert(lift_hdf5, converted)
    with pytest.raises(UditError, match=rf"^--data.env_task PickPlaceCan: {converted} was recorded in Lift \(its "
                                        r"env_args say so\)$"):
        RobomimicDataModule(path=str(converted), obs_keys=keys, env_task="PickPlaceCan").setup("fit")


@pytest.mark.slow
def test_env_task_turns_rollouts_on_for_a_converted_lift_dataset(anonymous_lift: Path, tmp_path: Path) -> None:
    from udit.training.cli import UditCLI

    cli = UditCLI(["fit", "--data.path", str(anonymous_lift), "--data.env_task", "Lift", "--trainer.default_root_dir",
                   str(tmp_path / "runs"), "--model.width", "16", "--model.head_dim", "8", "--model.horizon", "16",
                   "--data.batch_size", "32", "--trainer.max_steps", "4", "--rollout.n_episodes", "1",
                   "--rollout.max_steps", "10", "--wandb.mode", "disabled", "--trainer.enable_progress_bar", "false"])
    assert "rollout/success_rate" in cli.trainer.logged_metrics
    assert cli.model.hparams.env_args["env_name"] == "Lift"


@pytest.mark.slow
def test_play_renders_a_converted_episodes_simulator_states_as_the_file_does(lift_hdf5: Path, tmp_path: Path,
                                                                             udit_here: Callable) -> None:
    import imageio.v3 as iio

    folder = tmp_path / "lift"
    convert(lift_hdf5, folder)
    films = {}
    for name, source in (("file", lift_hdf5), ("folder", folder)):
        out = tmp_path / f"{name}.mp4"
        done = udit_here("data", "play", str(source), "--demo", "2", "--size", "64", "--out", str(out), cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        films[name] = iio.imread(out)
    assert films["folder"].shape == films["file"].shape and np.array_equal(films["folder"], films["file"])


def test_image_features_stored_in_the_data_files_are_cameras(tmp_path: Path) -> None:
    """LeRobot's `image` dtype keeps each frame as PNG bytes in the data file's rows (a struct of bytes
    and path, as its embed_images writes it); they decode to the same pixels."""
    from PIL import Image

    root = copy_arm(tmp_path)
    rng = np.random.default_rng(0)
    pictures = rng.integers(0, 256, (82, 8, 8, 3), dtype=np.uint8)

    def png(image: np.ndarray) -> bytes:
        out = io.BytesIO()
        Image.fromarray(image).save(out, format="PNG")
        return out.getvalue()

    table = pq.read_table(root / DATA.relative_to(ARM))
    kind = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    column = pa.array([{"bytes": png(p), "path": None} for p in pictures], kind)
    pq.write_table(table.append_column("observation.images.top", column), root / DATA.relative_to(ARM))
    edit_info(root, lambda info: info["features"].update(
        {"observation.images.top": {"dtype": "image", "shape": [8, 8, 3], "names": ["height", "width", "channel"]}}))
    dm = datamodule(root, ["top_image", "state"], valid_filter=None)
    assert dm.obs_shapes["top_image"] == [8, 8, 3]
    np.testing.assert_array_equal(dm.train_demos.obs["top_image"], pictures)


@pytest.mark.slow
@pytest.mark.parametrize("obs_keys", ["[state]", "[front_image, state]"])
def test_a_lerobot_dataset_trains_exports_and_is_served(obs_keys: str, tmp_path: Path, udit_here: Callable) -> None:
    """LeRobot's own writer's dataset, from training to a robot's client: 20 steps, udit export, udit
    serve, and PolicyClient acting with the dataset's 6-wide actions at its 10 fps."""
    import subprocess
    import sys

    from udit.checkpoints import load_policy
    from udit.serve.client import PolicyClient
    from udit.training.cli import UditCLI

    camera = "front_image" in obs_keys
    encoder = ["--model.obs_encoder", "small_cnn", "--model.obs_encoder_kwargs", "{crop: 56}"] if camera else []
    UditCLI(["fit", "--data.path", str(ARM), "--data.obs_keys", obs_keys, "--trainer.default_root_dir",
             str(tmp_path / "runs"), "--model.width", "16", "--model.head_dim", "8", "--model.horizon", "16",
             "--model.num_inference_steps", "2", "--data.batch_size", "32", "--trainer.max_steps", "20",
             "--trainer.enable_progress_bar", "false", "--wandb.mode", "disabled", *encoder])
    ckpt = tmp_path / "runs" / "version_0" / "checkpoints" / "last.ckpt"
    assert udit_here("export", "--ckpt_path", str(ckpt), "--out", "exported", cwd=tmp_path).returncode == 0
    folder = tmp_path / "exported"
    server = subprocess.Popen([sys.executable, "-m", "udit.cli", "serve", "--ckpt_path", str(folder), "--port", "0",
                               "--device", "cpu"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    rng = np.random.default_rng(0)
    steps = [{"state": rng.uniform(-1, 1, 6).astype(np.float32),
              **({"front_image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)} if camera else {})}
             for _ in range(9)]
    try:
        banner = server.stdout.readline()
        assert " on tcp://127.0.0.1:" in banner, server.stderr.read()
        with PolicyClient(banner.split(" on ")[1].split(";")[0]) as client:
            assert client.info["action_dim"] == 6 and client.info["control_hz"] == 10.0
            assert client.info["obs"]["state"] == {"shape": [6], "dtype": "float32"}
            client.reset(seed=3)
            remote = np.stack([client.act(o) for o in steps])
    finally:
        server.terminate()
        server.communicate(timeout=30)
    policy = load_policy(folder)
    policy.reset(seed=3)
    local = np.stack([policy.act(o) for o in steps])
    assert remote.shape == (9, 6) and np.allclose(remote, local, atol=1e-5)
