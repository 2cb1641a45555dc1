"""configs/robomimic/: one config per published robomimic dataset (Lift, Can, Square; ph, mh; low-dim,
image), each training on a file in robomimic's layout and refusing to run without its file."""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch
import yaml
from robomimic_layout import ENV_NAMES, OBJECT_DIM, published_file

from udit.cli import main
from udit.data.robomimic import published_source

FOLDER = Path(__file__).resolve().parents[1] / "configs" / "robomimic"
DATASETS = list(itertools.product(["lift", "can", "square"], ["ph", "mh"], ["low_dim", "image"]))
LOW_DIM_KEYS = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
IMAGE_KEYS = ["agentview_image", "robot0_eye_in_hand_image", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]


def config(task: str, kind: str, obs: str) -> Path:
    return FOLDER / f"{task}_{kind}_{obs}.yaml"


def test_the_folder_holds_one_config_per_published_dataset_and_their_two_bases() -> None:
    expected = {config(*d).name for d in DATASETS} | {"low_dim.yaml", "image.yaml"}
    assert {p.name for p in FOLDER.glob("*.yaml")} == expected


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str, str], Path]:
    """One small robomimic-layout file per task and observation kind, made when first asked for."""
    folder = tmp_path_factory.mktemp("robomimic")
    made: dict[tuple[str, str], Path] = {}

    def get(task: str, obs: str) -> Path:
        if (task, obs) not in made:
            made[task, obs] = published_file(folder / f"{task}_{obs}_v15.hdf5", task, images=obs == "image")
        return made[task, obs]

    return get


@pytest.fixture
def one_thread() -> Iterator[None]:
    """Batches of four are too small to share among threads: one thread trains them several times faster,
    and far faster on a machine whose cores are busy."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.parametrize("task, kind, obs", DATASETS, ids=lambda v: v)
def test_each_config_trains_on_a_file_in_robomimic_layout(task: str, kind: str, obs: str, files: Callable,
                                                         tmp_path: Path, one_thread: None) -> None:
    data = files(task, obs)
    main(["fit", "--config", str(config(task, kind, obs)), "--data.path", str(data),
          "--trainer.default_root_dir", str(tmp_path), "--trainer.max_steps", "2", "--data.batch_size", "4",
          "--rollout.n_episodes", "0", "--checkpoint.save_top_k", "0", "--wandb.mode", "disabled",
          "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"])
    run = tmp_path / "version_0"
    last = run / "checkpoints" / "last.ckpt"
    ckpt = torch.load(last, weights_only=False, map_location="cpu")
    last.unlink()  # 400 MB with two ResNet-18s and their optimiser state: not kept in the test's temp folder
    hp = ckpt["hyper_parameters"]
    assert ckpt["global_step"] == 2
    # The shapes and the environment came from the file, through the config's observation keys.
    keys = IMAGE_KEYS if obs == "image" else LOW_DIM_KEYS
    widths = {"object": [OBJECT_DIM[ENV_NAMES[task]]], "robot0_eef_pos": [3], "robot0_eef_quat": [4],
              "robot0_gripper_qpos": [2], "agentview_image": [84, 84, 3], "robot0_eye_in_hand_image": [84, 84, 3]}
    assert hp["obs_shapes"] == {k: widths[k] for k in keys}
    assert hp["env_args"]["env_name"] == ENV_NAMES[task] and hp["action_dim"] == 7
    assert (hp["horizon"], hp["n_obs_steps"], hp["n_action_steps"]) == (16, 2, 8)
    assert (hp["lr"], hp["warmup_steps"]) == (1e-4, 500)
    if obs == "image":
        assert hp["obs_encoder"] == "resnet18" and hp["obs_encoder_kwargs"] == {"crop": 76, "num_keypoints": 32}
    # What the run was configured with beyond the model: Diffusion Policy's protocol for the dataset.
    resolved = yaml.safe_load((run / "config.yaml").read_text())
    assert resolved["data"]["path"] == str(data)
    assert resolved["trainer"]["max_epochs"] == (3050 if obs == "image" else 5000)
    rollout = resolved["rollout"]
    assert (rollout["n_episodes"], rollout["seed"], rollout["every_n_epochs"]) == (0, 100000, 50)
    assert rollout["max_steps"] == (500 if kind == "mh" else 400)


@pytest.mark.parametrize("task, kind, obs", DATASETS, ids=lambda v: v)
def test_without_its_file_each_config_refuses_in_one_line_naming_the_file_and_how_to_get_it(
        task: str, kind: str, obs: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, udit_here: Callable) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))  # the config's ~/robomimic/... then names a file that is not there
    done = udit_here("fit", "--config", str(config(task, kind, obs)), cwd=tmp_path)
    expected = tmp_path / "robomimic" / task / kind / f"{obs}_v15.hdf5"
    assert done.returncode == 2
    [line] = done.stderr.strip().splitlines()
    assert line.startswith(f"udit: error: --data.path {expected}: no such file (expected a robomimic HDF5 dataset; ")
    # The error gives the commands the config's header gives, for the same place.
    header = [c.strip("# \\\n") for c in config(task, kind, obs).read_text().splitlines() if c.startswith("#   ")]
    commands = " ".join(header).replace("~", str(tmp_path))
    for command in re.split(r"(?= python -m )", commands):
        assert command.strip() in line
    assert list(tmp_path.iterdir()) == []  # no run folder, no dataset collected in its place


@pytest.mark.parametrize("name, source", [
    ("tool_hang/ph/low_dim_v15.hdf5", "robomimic publishes it: python -m robomimic.scripts.download_datasets "
                                      "--download_dir /d --tasks tool_hang --dataset_types ph --hdf5_types low_dim"),
    ("can/paired/demo_v15.hdf5", "robomimic publishes it: python -m robomimic.scripts.download_datasets "
                                 "--download_dir /d --tasks can --dataset_types paired --hdf5_types raw"),
    ("lift/mg/image_dense_v15.hdf5", "robomimic makes it from the raw demos: python -m robomimic.scripts."
                                     "download_datasets --download_dir /d --tasks lift --dataset_types mg --hdf5_types "
                                     "raw, then python -m robomimic.scripts.dataset_states_to_obs --done_mode 0 "
                                     "--shaped --dataset /d/lift/mg/demo_v15.hdf5 --output_name image_dense_v15.hdf5 "
                                     "--camera_names agentview robot0_eye_in_hand --camera_height 84 "
                                     "--camera_width 84"),
    ("lift/mg/image_v15.hdf5", None),  # machine-generated demos come as sparse and dense files only
    ("tool_hang/mh/low_dim_v15.hdf5", None),  # no multi-human Tool Hang
    ("can/ph/low_dim.hdf5", None),  # robomimic's older names: not what its download script fetches now
])
def test_published_files_are_named_with_how_robomimic_makes_them(name: str, source: str | None) -> None:
    assert published_source(Path("/d") / name) == source
