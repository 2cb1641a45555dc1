"""udit data info and udit data play, on udit's own files and on files in robomimic's published layout."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import imageio.v3 as iio
import numpy as np
import pytest
from robomimic_layout import CAMERAS, lift_demos, published_file, write_robomimic

# What the udit command has loaded before it renders anything. Loaded after an offscreen renderer exists,
# torchvision's triton crashes the process where Mesa's software EGL has brought in its own LLVM.
import udit.cli  # noqa: F401, E402


def names(f: h5py.File) -> list[str]:
    return sorted(f["data"], key=lambda n: int(n.split("_")[1]))


def expected_info(path: Path) -> dict:
    """The numbers udit data info reports, read from the file here with h5py alone."""
    with h5py.File(path, "r") as f:
        demos = [f["data"][n] for n in names(f)]
        lengths = [len(d["actions"]) for d in demos]
        actions = np.concatenate([d["actions"][()] for d in demos])
        first = demos[0]
        return {
            "n_demos": len(demos),
            "n_samples": sum(lengths),
            "lengths": {"min": min(lengths), "mean": float(np.mean(lengths)), "max": max(lengths)},
            "obs": {k: {"shape": list(v.shape[1:]), "dtype": str(v.dtype), "n_demos": len(demos)}
                    for k, v in first["obs"].items()},
            "actions_min": actions.min(0).tolist(),
            "actions_max": actions.max(0).tolist(),
            "filter_keys": {k: len(v) for k, v in f["mask"].items()},
            "state_dim": first["states"].shape[1],
            "env_args": json.loads(f["data"].attrs["env_args"]),
        }


def info_json(udit_here: Callable, path: Path) -> dict:
    done = udit_here("data", "info", str(path), "--json", cwd=path.parent)
    assert done.returncode == 0 and done.stderr == ""
    return json.loads(done.stdout)


def check_info(info: dict, path: Path) -> dict:
    """Every number of ``info`` against the file; returns what was expected, for more checks."""
    want = expected_info(path)
    assert (info["n_demos"], info["n_samples"], info["lengths"]) == (want["n_demos"], want["n_samples"],
                                                                       want["lengths"])
    assert info["obs"] == want["obs"]
    assert info["actions"]["shape"] == [7] and info["actions"]["n_demos"] == want["n_demos"]
    np.testing.assert_allclose(info["actions"]["min"], want["actions_min"], rtol=1e-6)
    np.testing.assert_allclose(info["actions"]["max"], want["actions_max"], rtol=1e-6)
    assert info["filter_keys"] == want["filter_keys"]
    assert info["states"] == {"n_demos": want["n_demos"], "dim": want["state_dim"], "model_file": want["n_demos"]}
    env = info["env"]
    assert env["env_name"] == want["env_args"]["env_name"] and env["robots"] == ["Panda"]
    assert (env["controller"], env["input_type"], env["control_freq"]) == ("BASIC (right arm: OSC_POSE)", "delta", 20)
    return want


def test_info_on_a_udit_collected_file(lift_hdf5: Path, udit_here: Callable) -> None:
    info = info_json(udit_here, lift_hdf5)
    want = check_info(info, lift_hdf5)
    assert want["filter_keys"] == {"train": 5, "valid": 1}
    assert info["env"]["env_version"] == want["env_args"]["env_version"] and info["env"]["cameras"] is None
    # udit records the absolute goals beside the deltas: reported with their own range.
    with h5py.File(lift_hdf5, "r") as f:
        absolute = np.concatenate([f["data"][n]["actions_abs"][()] for n in names(f)])
    assert info["actions_abs"]["shape"] == [7]
    np.testing.assert_allclose(info["actions_abs"]["max"], absolute.max(0), rtol=1e-6)

    # The text form prints the same numbers.
    text = udit_here("data", "info", str(lift_hdf5), cwd=lift_hdf5.parent).stdout.splitlines()
    lengths = want["lengths"]
    assert text[1] == (f"demos         6, {want['n_samples']} samples; length min {lengths['min']}, "
                       f"mean {lengths['mean']:.1f}, max {lengths['max']}")
    assert "filter keys   train 5, valid 1" in text
    assert f"states        [{want['state_dim']}] per step in every demo; MJCF model (model_file) in every demo" in text
    row = next(line for line in text if line.startswith("  robot0_eef_pos "))
    assert row.split() == ["robot0_eef_pos", "[3]", "float64"]
    assert text[text.index("actions       [7] float32") + 2].split() == [
        "max", *(f"{v:.3f}" for v in want["actions_max"])]


@pytest.fixture(scope="module")
def robomimic_lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An image_v15.hdf5-like file of two real Lift episodes (udit's expert in robosuite), written in
    robomimic's layout and nothing more: states, model_file, cameras and robot keys as robomimic stores them."""
    args, demos = lift_demos([3, 4], cameras=CAMERAS, size=84)
    return write_robomimic(tmp_path_factory.mktemp("robomimic") / "image_v15.hdf5", args, demos,
                           {"train": ["demo_0"], "valid": ["demo_1"], "20_percent": ["demo_0"]})


@pytest.mark.slow
def test_info_on_a_robomimic_layout_file(robomimic_lift: Path, udit_here: Callable) -> None:
    info = info_json(udit_here, robomimic_lift)
    check_info(info, robomimic_lift)
    assert info["filter_keys"] == {"train": 1, "valid": 1, "20_percent": 1}
    assert info["env"]["cameras"] == list(CAMERAS)
    assert info["obs"]["agentview_image"] == {"shape": [84, 84, 3], "dtype": "uint8", "n_demos": 2}
    assert "actions_abs" not in info


def test_info_describes_a_robosuite_14_controller(tmp_path: Path, udit_here: Callable) -> None:
    """Older robomimic files (robosuite 1.4) keep a flat arm controller whose control_delta sets the input."""
    path = published_file(tmp_path / "low_dim.hdf5", "can", images=False)
    with h5py.File(path, "a") as f:
        args = json.loads(f["data"].attrs["env_args"])
        args["env_kwargs"]["controller_configs"] = {"type": "OSC_POSE", "control_delta": False}
        del args["env_version"]
        f["data"].attrs["env_args"] = json.dumps(args)
    info = info_json(udit_here, path)
    assert (info["env"]["env_name"], info["env"]["controller"], info["env"]["input_type"]) == (
        "PickPlaceCan", "OSC_POSE", "absolute")
    text = udit_here("data", "info", str(path), cwd=tmp_path).stdout
    assert "environment   PickPlaceCan, robots Panda, controller OSC_POSE, absolute input, 20 Hz\n" in text


def read_video(path: Path) -> np.ndarray:
    return iio.imread(path)  # [frames, H, W, 3]


@pytest.mark.slow
def test_play_films_every_stored_state_of_a_udit_demo(lift_hdf5: Path, tmp_path: Path, udit_here: Callable) -> None:
    out = tmp_path / "videos" / "demo.mp4"
    done = udit_here("data", "play", str(lift_hdf5), "--demo", "2", "--out", str(out), "--size", "64", cwd=tmp_path)
    with h5py.File(lift_hdf5, "r") as f:
        length = len(f["data/demo_2/states"])
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"wrote {out}: {length} frames of demo_2 from agentview (64 px, 20 fps)"
    frames = read_video(out).astype(float)
    assert frames.shape == (length, 64, 64, 3)
    steps = np.abs(np.diff(frames, axis=0)).mean(axis=(1, 2, 3))
    # The arm moves in most steps, and the last frame (the cube lifted) is far from the first: a mean
    # difference beyond any compression loss (a replayed frame is within 5 of the recorded one, below).
    assert (steps > 0.5).mean() > 0.5, steps
    assert np.abs(frames[-1] - frames[0]).mean() > 10


@pytest.mark.slow
def test_play_of_a_robomimic_file_shows_what_its_camera_recorded(robomimic_lift: Path, tmp_path: Path,
                                                                  udit_here: Callable) -> None:
    out = tmp_path / "demo.mp4"
    done = udit_here("data", "play", str(robomimic_lift), "--demo", "1", "--out", str(out), "--size", "84",
                     "--fps", "10", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    with h5py.File(robomimic_lift, "r") as f:
        recorded = f["data/demo_1/obs/agentview_image"][()].astype(float)
    frames = read_video(out).astype(float)
    assert frames.shape == recorded.shape
    assert iio.immeta(out)["fps"] == 10
    # Each replayed frame is the recorded one up to H.264's loss (about 3 of 255 at 84 px, mostly its colour
    # conversion), and closer to it than to any other recorded frame.
    error = np.abs(frames - recorded).mean(axis=(1, 2, 3))
    apart = np.abs(frames[:, None] - recorded[None]).mean(axis=(2, 3, 4))
    assert error.max() < 5, error
    assert (apart.argmin(axis=1) == np.arange(len(frames))).mean() > 0.9
    assert np.abs(frames[-1] - frames[0]).mean() > 4 * error.mean()


# ---- refusals: one line, exit 2, nothing written ------------------------------------------------------

@pytest.fixture(scope="module")
def small_lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic file with robomimic's low-dim Lift keys, the base of the broken files below."""
    return published_file(tmp_path_factory.mktemp("lift") / "low_dim_v15.hdf5", "lift", images=False)


def broken(small_lift: Path, tmp_path: Path, change: Callable[[h5py.File], None]) -> Path:
    path = tmp_path / "broken.hdf5"
    shutil.copy(small_lift, path)
    with h5py.File(path, "a") as f:
        change(f)
    return path


def set_env_args(f: h5py.File, **changes) -> None:
    args = json.loads(f["data"].attrs["env_args"])
    f["data"].attrs["env_args"] = json.dumps({**args, **changes})


def no_states(f: h5py.File) -> None:
    del f["data/demo_0/states"]


def no_env_args(f: h5py.File) -> None:
    del f["data"].attrs["env_args"]


def another_task(f: h5py.File) -> None:
    set_env_args(f, env_name="PickPlaceCan")
    del f["data/demo_0"].attrs["model_file"]  # the environment's own model: PickPlaceCan's state


def text_env_args(text: str) -> Callable[[h5py.File], None]:
    def change(f: h5py.File) -> None:
        f["data"].attrs["env_args"] = text

    return change


# The file's model_file is a stand-in (synthetic_demo), so the cases that reach it fail there.
PLAY_REFUSALS = {
    "no states": (no_states, [], "{path}: data/demo_0 has no 'states' to replay (expected the flattened MuJoCo "
                                 "state of every step, as robomimic stores it)"),
    "no such demo": (None, ["--demo", "7"], "--demo 7: {path} has no data/demo_7; its 3 demos are demo_0 .. demo_2"),
    "no env_args": (no_env_args, [], "{path}: data.attrs['env_args'] is missing; it names the robosuite environment "
                                     "the states belong to"),
    "env_args not JSON": (text_env_args("{'env_name': 'Lift'}"), [],
                          "{path}: data.attrs['env_args'] is not valid JSON ("),
    "env_args without kwargs": (text_env_args('{"env_name": "Lift"}'), [],
                                "{path}: data.attrs['env_args'] must hold env_name (a string) and env_kwargs "
                                "(an object); got keys ['env_name']"),
    "unknown env": (lambda f: set_env_args(f, env_name="NoSuchTask"), [],
                    "{path}: data.attrs['env_args'] does not build a robosuite environment (Exception: Environment "
                    "NoSuchTask not found."),
    "unknown camera": (None, ["--camera", "nope"],
                       "--camera 'nope': not a camera of Lift; choose from frontview, birdview, agentview, sideview, "
                       "robot0_robotview, robot0_eye_in_hand"),
    "model that does not load": (None, [], "{path}: data/demo_0.attrs['model_file'] does not load as a Lift model ("),
    "states of another task": (another_task, [], "{path}: data/demo_0/states are 32 numbers per step, but the "
                                                 "PickPlaceCan environment of its env_args has a state of 71"),
    "odd size": (None, ["--size", "63"], "--size 63: must be an even number of pixels, 2 or more (H.264 videos "
                                         "have even sides)"),
    "zero fps": (None, ["--fps", "0"], "--fps 0: must be at least 1"),
}


@pytest.mark.parametrize("case", list(PLAY_REFUSALS))
def test_play_refuses_in_one_line(case: str, small_lift: Path, tmp_path: Path, udit_here: Callable) -> None:
    change, flags, message = PLAY_REFUSALS[case]
    path = broken(small_lift, tmp_path, change) if change else small_lift
    out = tmp_path / "out" / "demo.mp4"
    done = udit_here("data", "play", str(path), "--out", str(out), *flags, cwd=tmp_path)
    assert done.returncode == 2
    [line] = done.stderr.strip().splitlines()
    assert line.startswith("udit: error: " + message.format(path=path)), line
    assert not out.exists()


def test_play_never_overwrites_its_output(small_lift: Path, tmp_path: Path, udit_here: Callable) -> None:
    out = tmp_path / "demo.mp4"
    out.write_bytes(b"mine")
    done = udit_here("data", "play", str(small_lift), "--out", str(out), cwd=tmp_path)
    assert (done.returncode, done.stderr) == (2, f"udit: error: --out {out}: file exists; choose another path\n")
    assert out.read_bytes() == b"mine"


@pytest.mark.parametrize("tool", [["info"], ["play", "--out", "x.mp4"]])
def test_both_refuse_a_file_that_is_not_a_robomimic_dataset(tool: list[str], tmp_path: Path,
                                                            udit_here: Callable) -> None:
    missing = tmp_path / "missing.hdf5"
    done = udit_here("data", tool[0], str(missing), *tool[1:], cwd=tmp_path)
    assert (done.returncode, done.stderr) == (2, f"udit: error: {missing}: no such file (expected a robomimic HDF5 "
                                                 "dataset)\n")
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f["x"] = [1]
    done = udit_here("data", tool[0], str(other), *tool[1:], cwd=tmp_path)
    assert (done.returncode, done.stderr) == (2, f"udit: error: {other}: not a robomimic dataset (expected groups "
                                                 "data/demo_<i>)\n")


def test_info_refuses_demos_whose_observations_do_not_match_their_actions(small_lift: Path, tmp_path: Path,
                                                                          udit_here: Callable) -> None:
    def truncate(f: h5py.File) -> None:
        short = f["data/demo_1/obs/object"][:-3]
        del f["data/demo_1/obs/object"]
        f["data/demo_1/obs/object"] = short

    path = broken(small_lift, tmp_path, truncate)
    done = udit_here("data", "info", str(path), cwd=tmp_path)
    assert (done.returncode, done.stderr) == (2, f"udit: error: {path}: data/demo_1/obs/object has 22 steps, "
                                                 "expected 25 like its actions\n")
