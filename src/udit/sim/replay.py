"""Replay a demonstration's stored simulator states into a video (``udit data play``).

robomimic's way: build the file's environment, load the demo's own MJCF model (``model_file``, which
holds what the flattened state does not: object sizes, and placements some tasks make by editing the
model) where the file keeps it, then set each step's flattened MuJoCo state, forward the simulation
and render. Nothing is stepped, so the video shows exactly the recorded states.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from udit.data.robomimic import check_values, demo_index, open_robomimic, parse_env_args, read_dataset
from udit.errors import UditError
from udit.files import check_writable
from udit.sim.env import build_env, render, with_renderer
from udit.sim.rollouts import check_video_size, write_video


def replay(path: str | Path, demo: int, out: str | Path, camera: str = "agentview", size: int | None = None,
           fps: int | None = None) -> dict[str, Any]:
    """Render ``data/demo_<demo>`` of the robomimic file at ``path`` from ``camera`` into the mp4 ``out``
    (never overwritten), one frame per stored state (``size`` 256 px, ``fps`` 20 unless given); of a
    LeRobot folder, episode ``demo`` (:func:`play_lerobot`). Returns what was written."""
    path, out = Path(path), Path(out)
    if size is not None:
        check_video_size(size, "--size")
    if fps is not None and fps < 1:
        raise UditError(f"--fps {fps}: must be at least 1")
    check_writable(out, "--out")
    if path.is_dir():
        return play_lerobot(path, demo, out, camera, size, fps)
    size, fps = size or 256, fps or 20
    name = f"demo_{demo}"
    with open_robomimic(path) as f:
        names = sorted((n for n in f["data"] if demo_index(n) >= 0), key=demo_index)
        if name not in f["data"]:
            raise UditError(f"--demo {demo}: {path} has no data/{name}; its {len(names)} demos are "
                            f"{_span(names)}")
        group = f["data"][name]
        if "states" not in group:
            raise UditError(f"{path}: data/{name} has no 'states' to replay (expected the flattened MuJoCo "
                            "state of every step, as robomimic stores it)")
        states = read_dataset(path, group, "states")
        model = group.attrs.get("model_file")
        text = f["data"].attrs.get("env_args")
    where = f"{path}: data.attrs['env_args']"
    if text is None:
        raise UditError(f"{where} is missing; it names the robosuite environment the states belong to")
    if states.ndim != 2 or len(states) == 0:
        raise UditError(f"{path}: data/{name}/states has shape {list(states.shape)}, expected "
                        "[steps >= 1, state width]")
    check_values(path, f"data/{name}/states", states)
    model = model.decode() if isinstance(model, bytes) else model
    frames = _render_states(parse_env_args(text, where), where, f"{path}: data/{name}", states, model, camera, size)
    write_video(out, frames, fps)
    return {"path": str(out), "demo": name, "frames": len(frames), "camera": camera, "size": size, "fps": fps}


def play_lerobot(path: Path, episode: int, out: Path, camera: str, size: int | None, fps: int | None) -> dict[str, Any]:
    """Episode ``episode`` of a LeRobot folder as an mp4: the frames its camera ``camera`` recorded
    (at their recorded size; ``fps`` the dataset's unless given), or, for a camera it did not record,
    its stored simulator states (``sim_state``, from udit data convert) rendered as a robomimic demo's are."""
    from udit.data.lerobot import LeRobotFolder, episode_name

    data = LeRobotFolder(path)
    name = episode_name(episode)
    if name not in data.names:
        raise UditError(f"--demo {episode}: {path} has no episode {episode}; its {len(data.names)} episodes are "
                        f"{_span(data.names, 'episode_')}")
    recorded = {k.removesuffix("_image"): f for k, f in data.obs_features().items() if f.camera}
    rate = fps or max(1, round(data.fps))
    if camera in recorded:
        feature = recorded[camera]
        height, width = feature.shape[:2]
        if size is not None and (size, size) != (height, width):
            raise UditError(f"--size {size}: {path}'s {camera} frames are filmed as recorded, {height} x {width}")
        rows = data.rows([name], [feature.name] if feature.dtype == "image" else [])
        frames = (rows[feature.name] if feature.dtype == "image"
                  else data.frames(feature.name, [name], rows["timestamp"]))[0]
        write_video(out, frames, rate)
        return {"path": str(out), "demo": name, "frames": len(frames), "camera": camera, "size": height, "fps": rate}
    env_args = data.env_args()
    if "sim_state" not in data.features or env_args is None:
        cameras = ", ".join(recorded) or "none"
        raise UditError(f"--camera {camera!r}: {path} recorded no such camera (its cameras: {cameras}) and holds no "
                        "simulator states (sim_state) and env_args to render one")
    states = data.rows([name], ["sim_state"])["sim_state"][0].astype(np.float64)
    check_values(data.episode_file(name), f"sim_state of {name}", states)
    i = data.names.index(name)
    model = data.episodes["udit/model_file"][i] if "udit/model_file" in data.episodes else None
    size = size or 256
    frames = _render_states(env_args, f"{data.info_path}: udit.env_args", f"{path}: {name}", states, model, camera,
                            size)
    write_video(out, frames, rate)
    return {"path": str(out), "demo": name, "frames": len(frames), "camera": camera, "size": size, "fps": rate}


def _render_states(env_args: dict[str, Any], where: str, demo: str, states: np.ndarray, model: str | None,
                   camera: str, size: int) -> np.ndarray:
    """Frames of ``states`` in the environment of ``env_args`` (``where`` names them in errors)."""
    env = build_env(_renders_only(env_args), where)
    try:
        cameras = list(env.sim.model.camera_names)
        if camera not in cameras:
            raise UditError(f"--camera {camera!r}: not a camera of {env_args['env_name']}; choose from "
                            f"{', '.join(cameras)}")
        return _frames(env, demo, env_args["env_name"], states, model, camera, size)
    finally:
        env.close()


def _renders_only(env_args: dict[str, Any]) -> dict[str, Any]:
    """env_args with an offscreen renderer and no camera observations: frames are rendered here, from
    one camera at the video's size, not for every observation."""
    rendering = with_renderer(env_args)
    return {**rendering, "env_kwargs": {**rendering["env_kwargs"], "has_renderer": False, "use_camera_obs": False}}


def _frames(env: Any, where: str, env_name: str, states: np.ndarray, model: str | None, camera: str,
            size: int) -> np.ndarray:
    """One frame per state; ``where`` names the demo in errors."""
    env.reset()
    if model:
        # edit_model_xml points the model's mesh and texture paths at this machine's robosuite;
        # reset_from_xml_string rebuilds the simulation from it (robomimic's reset_to does the same).
        try:
            env.reset_from_xml_string(env.edit_model_xml(model))
        except Exception as e:  # noqa: BLE001 - MuJoCo's XML parser and robosuite raise several kinds
            message = " ".join(str(e).split())[:160]
            raise UditError(f"{where}.attrs['model_file'] does not load as a {env_name} model "
                            f"({type(e).__name__}: {message})") from None
        env.sim.reset()
    width = env.sim.get_state().flatten().size
    if states.shape[1] != width:
        raise UditError(f"{where}/states are {states.shape[1]} numbers per step, but the {env_name} "
                        f"environment of its env_args has a state of {width}")
    frames = []
    for state in states:
        env.sim.set_state_from_flattened(state)
        env.sim.forward()
        frames.append(render(env, camera, size))
    return np.stack(frames)


def _span(names: list[str], prefix: str = "demo_") -> str:
    """demo names as a reader scans them: 'demo_0 .. demo_199' when they run without a gap."""
    indices = [int(n.removeprefix(prefix)) for n in names] if prefix != "demo_" else [demo_index(n) for n in names]
    if len(names) > 2 and indices == list(range(indices[0], indices[0] + len(names))):
        return f"{names[0]} .. {names[-1]}"
    return ", ".join(names[:10]) + (", ..." if len(names) > 10 else "")
