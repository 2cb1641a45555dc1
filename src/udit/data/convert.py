"""``udit data convert``: a robomimic HDF5 file to a LeRobot v3.0 dataset folder, and back.

Robomimic to LeRobot: each ``data/demo_<i>`` is an episode, in demo order. Low-dim observation keys
are float32 features ``observation.<key>``, camera keys ``<camera>_image`` are H.264 videos
``observation.images.<camera>`` (every episode one after another in one file per camera; see
:data:`CODECS`), ``actions``
is ``action`` (float32) and udit's ``actions_abs`` is ``action.absolute``; ``states`` (the flattened
MuJoCo state, float64) is ``sim_state``, ``rewards`` and ``dones`` are ``next.reward`` and
``next.done``. What LeRobot has no place for is kept where LeRobot's own readers pass it by:
``env_args`` and the ``mask/*`` filter keys (as episode indices) under ``meta/info.json``'s ``udit``
key, and each demo's name, ``model_file`` and ``seed`` in the episode table's ``udit/demo``,
``udit/model_file`` and ``udit/seed`` columns. ``next_obs`` is not written (it is the next step's
``obs``, but for the last step).

LeRobot to robomimic writes what the folder holds back under robomimic's names, and the
``mask/train`` and ``mask/valid`` that udit trains and validates on from the folder
(:func:`udit.data.lerobot.read_layout`), so either form of a dataset trains on the same episodes.

A round trip keeps actions and low-dim observations to float32 (udit trains on float32), states and
everything else exactly, and camera frames to the video's error (:data:`CODECS`).
"""

from __future__ import annotations

import json
import shutil
from fractions import Fraction
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from udit.data.lerobot import (
    BOOKKEEPING,
    CAMERA_PREFIX,
    VERSION,
    LeRobotFolder,
    read_layout,
)
from udit.data.robomimic import (
    create_obs_dataset,
    demo_index,
    open_robomimic,
    parse_env_args,
    read_dataset,
    write_masks,
)
from udit.errors import UditError
from udit.files import atomic_path, check_writable, sync, tmp_path
from udit.shapes import is_image

DATA_FILE = "data/chunk-000/file-000.parquet"
EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
# How camera streams are encoded, both H.264 with a keyframe every other frame (LeRobot's g=2: a frame
# anywhere is reached decoding at most one other). lossless: 4:4:4 at crf 0, exact in YUV, so a frame
# is off only by the RGB <-> YUV rounding (measured on udit's 84 px Lift cameras: max 2, mean 0.39 of
# 255; 188 KB for 2 x 84 frames, 1/7.5 of raw). compact: 4:2:0 at crf 18, which browsers and the Hub's
# viewer play (max 83 at colour edges, mean 1.9; 46 KB).
CODECS = {"lossless": {"codec": "libx264", "pix_fmt": "yuv444p", "options": {"crf": "0", "g": "2"}},
          "compact": {"codec": "libx264", "pix_fmt": "yuv420p", "options": {"crf": "18", "g": "2"}}}
# robomimic's per-step keys besides actions and observations -> the LeRobot feature that keeps them
EXTRAS = {"actions_abs": "action.absolute", "states": "sim_state", "rewards": "next.reward", "dones": "next.done"}


def convert(src: str | Path, dst: str | Path, fps: float | None = None, video: str | None = None) -> dict[str, Any]:
    """robomimic file -> LeRobot folder, or LeRobot folder -> robomimic file, by what ``src`` is;
    ``dst`` must not exist and is written whole or not at all."""
    src, dst = Path(src), Path(dst)
    if not src.exists():
        raise UditError(f"{src}: no such file or folder (expected a robomimic HDF5 file or a LeRobot v3.0 "
                        "dataset folder)")
    check_writable(dst, "DST")
    if src.is_dir():
        for flag, value in (("--fps", fps), ("--video", video)):
            if value is not None:
                raise UditError(f"{flag} {value}: sets how a robomimic file becomes a LeRobot dataset; {src} is one "
                                "already")
        return to_robomimic(src, dst)
    return to_lerobot(src, dst, fps, video or "lossless")


# ---- robomimic -> LeRobot ---------------------------------------------------------------------------

def to_lerobot(src: Path, dst: Path, fps: float | None = None, video: str = "lossless") -> dict[str, Any]:
    with open_robomimic(src) as f:
        names = sorted((n for n in f["data"] if demo_index(n) >= 0), key=demo_index)
        text = f["data"].attrs.get("env_args")
        env_args = None if text is None else parse_env_args(text, f"{src}: data.attrs['env_args']")
        groups = [f["data"][n] for n in names]
        keys = _common_obs_keys(src, names, groups)
        demos = [_read_demo(src, n, g, keys) for n, g in zip(names, groups)]
        masks = {k: _mask_indices(src, k, f["mask"][k][()], names) for k in (f["mask"] if "mask" in f else ())}
        extras = {k: all(k in d for d in demos) for k in EXTRAS}
        model_files = [g.attrs.get("model_file") for g in groups]
        seeds = [g.attrs.get("seed") for g in groups]
    fps = fps or float((env_args or {}).get("env_kwargs", {}).get("control_freq") or 20)
    if not fps > 0:
        raise UditError(f"--fps {fps:g}: must be positive")
    if video not in CODECS:
        raise UditError(f"--video {video}: choose one of {', '.join(CODECS)}")
    cameras = [k for k in keys if is_image(list(demos[0]["obs"][k].shape[1:]))]
    lowdim = [k for k in keys if k not in cameras]
    for key in cameras:
        height, width = demos[0]["obs"][key].shape[1:3]
        if CODECS[video]["pix_fmt"] == "yuv420p" and (height % 2 or width % 2):
            raise UditError(f"--video {video}: 4:2:0 video needs even frame sides, and {src}'s {key} is {height} x "
                            f"{width}; use --video lossless")
    out = tmp_path(dst)
    try:
        out.mkdir(parents=True)
        columns, features = _frame_columns(demos, lowdim, extras, fps)
        lengths = [len(d["actions"]) for d in demos]
        bounds = np.concatenate([[0], np.cumsum(lengths)])
        episodes: dict[str, Any] = {
            "episode_index": list(range(len(demos))), "tasks": [[_task(env_args)]] * len(demos), "length": lengths,
            "data/chunk_index": [0] * len(demos), "data/file_index": [0] * len(demos),
            "dataset_from_index": bounds[:-1].tolist(), "dataset_to_index": bounds[1:].tolist()}
        for key in cameras:
            feature = CAMERA_PREFIX + key.removesuffix("_image")
            info = encode_video(out / VIDEO_PATH.format(video_key=feature, chunk_index=0, file_index=0),
                                [d["obs"][key] for d in demos], fps, CODECS[video])
            features[feature] = {"dtype": "video", "shape": list(demos[0]["obs"][key].shape[1:]),
                                 "names": ["height", "width", "channels"], "info": info}
            starts = bounds / fps
            episodes |= {f"videos/{feature}/chunk_index": [0] * len(demos),
                         f"videos/{feature}/file_index": [0] * len(demos),
                         f"videos/{feature}/from_timestamp": starts[:-1].tolist(),
                         f"videos/{feature}/to_timestamp": starts[1:].tolist()}
            columns.setdefault("__stats__", {})[feature] = np.concatenate([d["obs"][key] for d in demos])
        image_stats = columns.pop("__stats__", {})
        episodes |= {"meta/episodes/chunk_index": [0] * len(demos), "meta/episodes/file_index": [0] * len(demos),
                     "udit/demo": names}
        if all(isinstance(m, (str, bytes)) for m in model_files):
            episodes["udit/model_file"] = [m.decode() if isinstance(m, bytes) else m for m in model_files]
        if all(s is not None for s in seeds):
            episodes["udit/seed"] = [int(s) for s in seeds]
        _write_parquet(out / DATA_FILE, columns)
        _write_parquet(out / EPISODES_FILE, episodes)
        _write_tasks(out, _task(env_args))
        _write_json(out / "meta" / "stats.json", _stats(columns, features, image_stats))
        udit = {"source": src.name, **({"env_args": env_args} if env_args is not None else {}),
                **({"masks": masks} if masks else {})}
        robots = (env_args or {}).get("env_kwargs", {}).get("robots")
        _write_json(out / "meta" / "info.json", {
            "codebase_version": VERSION,
            "robot_type": ",".join(robots) if isinstance(robots, list) else robots,
            "total_episodes": len(demos), "total_frames": int(bounds[-1]), "total_tasks": 1,
            "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
            "fps": int(fps) if float(fps).is_integer() else fps, "splits": {"train": f"0:{len(demos)}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH if cameras else None,
            "features": features, "udit": udit})
        for path in out.rglob("*"):
            if path.is_file():
                sync(path)
        out.rename(dst)
    finally:
        if out.exists():
            shutil.rmtree(out)
    return {"path": str(dst), "format": f"LeRobot {VERSION}", "episodes": len(demos), "frames": int(bounds[-1]),
            "cameras": cameras, "fps": fps}


def _mask_indices(src: Path, key: str, listed: np.ndarray, names: list[str]) -> list[int]:
    """A ``mask/<key>`` filter key as the episode indices of the demos it lists."""
    listed = [n.decode() if isinstance(n, bytes) else str(n) for n in listed]
    missing = [n for n in listed if n not in names]
    if missing:
        raise UditError(f"{src}: mask/{key} names demos that are not in data/: {', '.join(missing[:5])}")
    return [names.index(n) for n in listed]


def _common_obs_keys(src: Path, names: list[str], groups: list[h5py.Group]) -> list[str]:
    """The observation keys every demo holds (a key some demos lack cannot be a LeRobot feature)."""
    keys = [k for k, v in groups[0]["obs"].items() if isinstance(v, h5py.Dataset)] if "obs" in groups[0] else []
    for name, group in zip(names, groups):
        missing = [k for k in keys if k not in group.get("obs", {})]
        if missing:
            raise UditError(f"{src}: data/{name}/obs has no '{missing[0]}', which data/{names[0]}/obs has; "
                            "every episode of a LeRobot dataset has the same features")
    return keys


def _read_demo(src: Path, name: str, group: h5py.Group, keys: list[str]) -> dict[str, Any]:
    actions = read_dataset(src, group, "actions")
    if actions.ndim != 2 or len(actions) == 0:
        raise UditError(f"{src}: data/{name}/actions has shape {list(actions.shape)}, expected [steps >= 1, width]")
    demo = {"actions": actions, "obs": {}}
    for key in keys:
        value = read_dataset(src, group, f"obs/{key}")
        if len(value) != len(actions):
            raise UditError(f"{src}: data/{name}/obs/{key} has {len(value)} steps, its actions {len(actions)}")
        demo["obs"][key] = value
    for key in EXTRAS:
        if key in group:
            value = read_dataset(src, group, key)
            if len(value) != len(actions):
                raise UditError(f"{src}: data/{name}/{key} has {len(value)} steps, its actions {len(actions)}")
            demo[key] = value
    return demo


def _frame_columns(demos: list[dict[str, Any]], lowdim: list[str], extras: dict[str, bool],
                   fps: float) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The data file's columns (one row per step of every demo) and their LeRobot features."""
    lengths = [len(d["actions"]) for d in demos]
    columns: dict[str, np.ndarray] = {}
    features: dict[str, Any] = {}

    def add(name: str, values: np.ndarray, dtype: str) -> None:
        values = values.astype(dtype)
        columns[name] = values
        features[name] = {"dtype": dtype, "shape": list(values.shape[1:]) or [1], "names": None}

    add("action", np.concatenate([d["actions"] for d in demos]), "float32")
    for key in lowdim:
        add(f"observation.{key}", np.concatenate([d["obs"][key] for d in demos]), "float32")
    kinds = {"actions_abs": "float32", "states": "float64", "rewards": "float32", "dones": "bool"}
    for key, name in EXTRAS.items():
        if extras[key]:
            values = np.concatenate([d[key] for d in demos])
            add(name, values.reshape(len(values), -1) if values.ndim == 1 else values, kinds[key])
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    bookkeeping = {"timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
                   "episode_index": np.repeat(np.arange(len(demos)), lengths),
                   "index": np.arange(sum(lengths)), "task_index": np.zeros(sum(lengths), dtype=np.int64)}
    for name in BOOKKEEPING:
        values = bookkeeping[name]
        columns[name] = values.astype(np.float32 if name == "timestamp" else np.int64)
        features[name] = {"dtype": "float32" if name == "timestamp" else "int64", "shape": [1], "names": None}
    return columns, features


def encode_video(path: Path, episodes: list[np.ndarray], fps: float, codec: dict[str, Any]) -> dict[str, Any]:
    """Episodes' frames uint8 [T, H, W, 3], one after another, as one mp4 whose frame k is shown at
    k / fps; returns the ``info`` LeRobot records for a video feature."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = episodes[0].shape[1:3]
    rate = Fraction(fps).limit_denominator(1001)
    try:
        with av.open(str(path), "w") as container:
            stream = container.add_stream(codec["codec"], rate=rate, options=codec["options"])
            stream.width, stream.height, stream.pix_fmt = width, height, codec["pix_fmt"]
            stream.time_base = 1 / rate
            k = 0
            for frames in episodes:
                for image in frames:
                    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                    frame.pts, frame.time_base = k, 1 / rate
                    container.mux(stream.encode(frame))
                    k += 1
            container.mux(stream.encode())
    except av.error.FFmpegError as e:
        raise UditError(f"{path}: {width} x {height} frames cannot be encoded with {codec['codec']} ({e})") from None
    return {"video.height": int(height), "video.width": int(width), "video.codec": "h264",
            "video.pix_fmt": codec["pix_fmt"], "video.is_depth_map": False, "video.fps": int(round(fps)),
            "video.channels": 3, "has_audio": False}


def _write_parquet(path: Path, columns: dict[str, Any]) -> None:
    """Columns as one parquet table; an array [N, D] becomes a fixed-size list column, as LeRobot's are
    (and one of [N, 1] a plain column)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    for name, values in columns.items():
        if isinstance(values, np.ndarray) and values.ndim == 2 and values.shape[1] == 1:
            arrays[name] = pa.array(values.reshape(-1))  # a feature of shape [1] is a plain column in LeRobot's
        elif isinstance(values, np.ndarray) and values.ndim == 2:
            arrays[name] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
        else:
            arrays[name] = pa.array(values)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(arrays), path, compression="snappy")


def _write_tasks(root: Path, task: str) -> None:
    """meta/tasks.parquet as LeRobot writes it with pandas: the task text is the table's index."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pandas = {"index_columns": ["__index_level_0__"], "column_indexes": [],
              "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                           "numpy_type": "int64", "metadata": None},
                          {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                           "numpy_type": "object", "metadata": None}]}
    table = pa.table({"task_index": pa.array([0], pa.int64()), "__index_level_0__": pa.array([task])})
    pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(pandas)}), root / "meta" / "tasks.parquet")


def _task(env_args: dict[str, Any] | None) -> str:
    return env_args["env_name"] if env_args else "demonstration"


def _stats(columns: dict[str, np.ndarray], features: dict[str, Any], images: dict[str, np.ndarray]) -> dict[str, Any]:
    """meta/stats.json: per feature min, max, mean, std and count; images per channel in [0, 1]."""
    out = {}
    for name, values in columns.items():
        v = values.astype(np.float64).reshape(len(values), -1)
        out[name] = {"min": v.min(0).tolist(), "max": v.max(0).tolist(), "mean": v.mean(0).tolist(),
                     "std": v.std(0).tolist(), "count": [len(v)]}
    for name, frames in images.items():
        channels = frames.reshape(-1, 3).astype(np.float64) / 255.0
        out[name] = {k: getattr(channels, k)(0).reshape(3, 1, 1).tolist() for k in ("min", "max", "mean", "std")}
        out[name]["count"] = [len(frames)]
    return out


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4))


# ---- LeRobot -> robomimic ---------------------------------------------------------------------------

def to_robomimic(src: Path, dst: Path) -> dict[str, Any]:
    data = LeRobotFolder(src)
    obs = data.obs_features()
    names = data.names
    demo_names = [str(n) for n in data.episodes["udit/demo"]] if "udit/demo" in data.episodes else \
        [f"demo_{i}" for i in data.episodes["episode_index"]]
    if len(set(demo_names)) != len(demo_names) or any(demo_index(n) < 0 for n in demo_names):
        raise UditError(f"{src}: the episode table's udit/demo column must name distinct demo_<i> groups")
    stored = [n for n in ("action", *(EXTRAS[k] for k in EXTRAS)) if n in data.features]
    rows = data.rows(names, stored + [f.name for f in obs.values() if f.dtype != "video"])
    frames = {k: data.frames(f.name, names, rows["timestamp"]) for k, f in obs.items() if f.dtype == "video"}
    layout = read_layout(src, [], "delta") if names else None
    with atomic_path(dst) as tmp, h5py.File(tmp, "w") as f:
        group = f.create_group("data")
        for i, demo in enumerate(demo_names):
            g = group.create_group(demo)
            g.attrs["num_samples"] = len(rows["action"][i])
            for column in ("udit/model_file", "udit/seed"):
                if column in data.episodes:
                    value = data.episodes[column][i]
                    g.attrs[column.removeprefix("udit/")] = value if isinstance(value, str) else int(value)
            g.create_dataset("actions", data=rows["action"][i])
            for key, feature in EXTRAS.items():
                if feature in rows:
                    value = rows[feature][i]
                    if key in ("rewards", "dones"):
                        value = value.reshape(-1).astype(np.float64 if key == "rewards" else np.int64)
                    g.create_dataset(key, data=value)
            for key, feature in obs.items():
                value = frames[key][i] if key in frames else rows[feature.name][i]
                create_obs_dataset(g.create_group("obs") if "obs" not in g else g["obs"], key, value)
        group.attrs["total"] = int(sum(len(a) for a in rows["action"]))
        env_args = data.env_args()
        if env_args is not None:
            group.attrs["env_args"] = json.dumps(env_args)
        masks = {k: [demo_names[names.index(n)] for n in v] for k, v in data.filter_keys().items()}
        if layout is not None:  # what udit trains and validates on from the folder, under udit's default filters
            masks |= {"train": [demo_names[names.index(n)] for n in layout.train],
                      "valid": [demo_names[names.index(n)] for n in layout.valid]}
        write_masks(f, {k: v for k, v in masks.items() if v})
    return {"path": str(dst), "format": "robomimic HDF5", "episodes": len(names),
            "frames": int(sum(len(a) for a in rows["action"])), "cameras": list(frames), "fps": data.fps}
