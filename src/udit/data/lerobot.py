"""LeRobot v3.0 dataset folders read as udit's demonstrations, with pyarrow and PyAV (lerobot itself
is not imported: its pins conflict with udit's torch).

The layout, as LeRobot's ``lerobot_dataset.py`` and ``utils.py`` write it:

- ``meta/info.json``: ``codebase_version`` "v3.0", ``fps``, ``features`` (name -> dtype, shape,
  names), the ``data_path`` and ``video_path`` templates and ``splits`` (``{"train": "0:N"}``);
- ``meta/episodes/chunk-*/file-*.parquet``: a row per episode: ``episode_index``, ``length``,
  ``dataset_from_index`` / ``dataset_to_index``, ``data/chunk_index`` / ``data/file_index`` and, per
  video key, ``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp``;
- ``data/chunk-*/file-*.parquet``: a row per frame: the features, ``timestamp``, ``frame_index``,
  ``episode_index``, ``index``, ``task_index``;
- ``videos/<key>/chunk-*/file-*.mp4``: episodes one after another; a row's frame is the one shown at
  the episode's ``from_timestamp`` plus the row's ``timestamp``.

Features become udit's observation keys: ``observation.images.<camera>`` (dtype video or image) is the
camera key ``<camera>_image`` (uint8 [H, W, 3], as robomimic stores cameras); any other numeric feature
but the actions and LeRobot's bookkeeping columns is a low-dim key, named without its
``observation.`` prefix (``observation.state`` -> ``state``). ``action`` holds the actions, of any
width. What udit's converter adds (:mod:`udit.data.convert`) sits under ``info.json``'s ``udit`` key
(``env_args``, ``masks``) and in the episodes' ``udit/model_file`` and ``udit/seed`` columns.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from udit import actions as actions_lib
from udit.data.robomimic import Layout, check_action_shape, check_env_args, check_values, min_max, split_masks
from udit.errors import UditError
from udit.shapes import is_image

VERSION = "v3.0"
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
# The features udit's converter writes besides observations: not offered as observation keys.
ACTION_FEATURES = {"actions": "action", "actions_abs": "action.absolute"}
EXTRA_FEATURES = ("next.reward", "next.done", "next.success", "sim_state")
CAMERA_PREFIX = "observation.images."
TOLERANCE_S = 1e-4  # LeRobot's default: how far a decoded frame may lie from the timestamp asked for
SPLIT_SEED = 0  # the seeded validation fraction of a dataset without a validation split


def obs_key(feature: str) -> str:
    """The udit observation key of a LeRobot feature name."""
    if feature.startswith(CAMERA_PREFIX):
        return feature[len(CAMERA_PREFIX):] + "_image"
    return feature.removeprefix("observation.")


def episode_name(index: int) -> str:
    return f"episode_{index}"


@dataclass(frozen=True)
class Feature:
    name: str  # LeRobot's
    dtype: str
    shape: tuple[int, ...]

    @property
    def camera(self) -> bool:
        return self.dtype in ("video", "image")


class LeRobotFolder:
    """A LeRobot v3.0 dataset folder: its metadata checked, its columns and frames read on request."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.info_path = self.root / "meta" / "info.json"
        if not self.root.is_dir():
            raise UditError(f"{self.root}: no such folder (expected a LeRobot v3.0 dataset)")
        if not self.info_path.is_file():
            raise UditError(f"{self.info_path}: missing; expected a LeRobot v3.0 dataset folder (meta/info.json, "
                            "meta/episodes, data/) or a robomimic HDF5 file")
        try:
            info = json.loads(self.info_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise UditError(f"{self.info_path}: not valid JSON ({e})") from None
        if not isinstance(info, dict):
            raise UditError(f"{self.info_path}: expected a JSON object")
        version = info.get("codebase_version")
        if version != VERSION:
            raise UditError(f"{self.info_path}: codebase_version {version!r}; udit reads LeRobot {VERSION} datasets "
                            "(lerobot's lerobot.datasets.v30.convert_dataset_v21_to_v30 converts v2.1 ones)")
        self.info = info
        self.fps = self._fps()
        self.features = self._features()
        for key in ("data_path",) + (("video_path",) if any(f.dtype == "video" for f in self.features.values())
                                     else ()):
            if not isinstance(info.get(key), str):
                raise UditError(f"{self.info_path}: '{key}' must be a path template like LeRobot's, got "
                                f"{info.get(key)!r}")
        extra = info.get("udit", {})
        self.udit = extra if isinstance(extra, dict) else {}
        self.episodes = self._episodes()

    def _fps(self) -> float:
        fps = self.info.get("fps")
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0:
            raise UditError(f"{self.info_path}: fps must be a positive number, got {fps!r}")
        return float(fps)

    def _features(self) -> dict[str, Feature]:
        features = self.info.get("features")
        if not isinstance(features, dict) or not features:
            raise UditError(f"{self.info_path}: 'features' must map feature names to dtype and shape")
        out = {}
        for name, spec in features.items():
            shape = spec.get("shape") if isinstance(spec, dict) else None
            if not (isinstance(spec, dict) and isinstance(spec.get("dtype"), str) and isinstance(shape, list)
                    and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in shape)):
                raise UditError(f"{self.info_path}: features['{name}'] must hold a dtype and a shape of positive "
                                f"sizes, got {spec!r}")
            feature = Feature(name, spec["dtype"], tuple(shape))
            if feature.camera and not is_image(list(feature.shape)):
                raise UditError(f"{self.info_path}: features['{name}'] is a {feature.dtype} of shape {shape}; udit "
                                "reads camera streams of [height, width, 3]")
            out[name] = feature
        for name in ("action", "episode_index", "index", "timestamp"):
            if name not in out:
                raise UditError(f"{self.info_path}: features has no '{name}'")
        return out

    # ---- what the dataset offers --------------------------------------------------------------------

    def obs_features(self) -> dict[str, Feature]:
        """udit observation key -> the feature it reads: cameras and numeric features, actions and
        bookkeeping left out."""
        out = {}
        for name, f in self.features.items():
            if name in BOOKKEEPING or name.startswith("action") or name in EXTRA_FEATURES:
                continue
            if f.camera or (f.name.startswith("observation.") and _numeric(f.dtype)):
                out[obs_key(name)] = f
        return out

    def action_feature(self, action_space: str) -> Feature:
        name = ACTION_FEATURES[actions_lib.dataset_key(action_space)]
        if name not in self.features:
            raise UditError(f"{self.info_path}: features has no '{name}' (--data.action_space {action_space} needs "
                            "it; udit data convert writes it from a udit file's actions_abs)")
        return self.features[name]

    def feature(self, key: str) -> Feature:
        """The feature of observation key ``key``; a one-line error lists those there are."""
        features = self.obs_features()
        if key not in features:
            listed = ", ".join(f"{k} ({f.name})" for k, f in features.items())
            raise UditError(f"{self.root}: no feature for observation key '{key}'; its keys: {listed or 'none'} "
                            "(choose with --data.obs_keys)")
        return features[key]

    def env_args(self) -> dict[str, Any] | None:
        """robomimic-style env_args that udit's converter kept (``info.json``'s ``udit.env_args``), checked."""
        env_args = self.udit.get("env_args")
        return None if env_args is None else check_env_args(env_args, f"{self.info_path}: udit.env_args")

    def filter_keys(self) -> dict[str, list[str]]:
        """Episode lists by name: LeRobot's ``splits`` ("start:end" of episode indices), then the
        robomimic filter keys udit's converter kept (``udit.masks``, lists of episode indices), which win."""
        known = set(self.names)
        out: dict[str, list[str]] = {}
        splits = self.info.get("splits") or {}
        if not isinstance(splits, dict):
            raise UditError(f"{self.info_path}: splits must map split names to 'start:end', got {splits!r}")
        for name, span in splits.items():
            parts = span.split(":") if isinstance(span, str) else []
            if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
                raise UditError(f"{self.info_path}: splits['{name}'] is {span!r}, expected 'start:end' episode indices")
            out[name] = [episode_name(i) for i in range(int(parts[0]), int(parts[1]))]
        masks = self.udit.get("masks") or {}
        for name, indices in masks.items() if isinstance(masks, dict) else ():
            if not isinstance(indices, list) or not all(isinstance(i, int) for i in indices):
                raise UditError(f"{self.info_path}: udit.masks['{name}'] must list episode indices")
            out[name] = [episode_name(i) for i in indices]
        for name, listed in out.items():
            missing = [n for n in listed if n not in known]
            if missing:
                raise UditError(f"{self.info_path}: split '{name}' names episodes that meta/episodes lacks: "
                                f"{', '.join(missing[:5])}")
        return out

    @property
    def names(self) -> list[str]:
        return [episode_name(i) for i in self.episodes["episode_index"]]

    def length(self, name: str) -> int:
        return int(self.episodes["length"][self.names.index(name)])

    # ---- reading ------------------------------------------------------------------------------------

    def _episodes(self) -> dict[str, np.ndarray]:
        """meta/episodes' columns udit reads, one entry per episode, in episode order."""
        import pyarrow.parquet as pq

        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise UditError(f"{self.root / 'meta' / 'episodes'}: no chunk-*/file-*.parquet (the episode table)")
        videos = [n for n, f in self.features.items() if f.dtype == "video"]
        needed = ["episode_index", "length", "dataset_from_index", "dataset_to_index", "data/chunk_index",
                  "data/file_index"] + [f"videos/{k}/{c}" for k in videos
                                        for c in ("chunk_index", "file_index", "from_timestamp")]
        optional = ["udit/model_file", "udit/seed"]
        columns: dict[str, list[Any]] = {}
        for file in files:
            schema = _read_schema(file)
            for name in needed:
                if name not in schema.names:
                    raise UditError(f"{file}: no column '{name}' (expected LeRobot v3.0's episode table)")
            table = pq.read_table(file, columns=needed + [n for n in optional if n in schema.names])
            for name in table.column_names:
                columns.setdefault(name, []).extend(table.column(name).to_pylist())
        out = {}
        for name, values in columns.items():
            if len(values) != len(columns["episode_index"]):
                raise UditError(f"{self.root / 'meta' / 'episodes'}: column '{name}' is missing from some files")
            if name in needed and any(v is None for v in values):
                raise UditError(f"{self.root / 'meta' / 'episodes'}: column '{name}' has empty entries")
            out[name] = np.array(values, dtype=object if name == "udit/model_file" else None)
        order = np.argsort(out["episode_index"], kind="stable")
        out = {k: v[order] for k, v in out.items()}
        if len(set(out["episode_index"].tolist())) != len(order):
            raise UditError(f"{self.root / 'meta' / 'episodes'}: an episode_index is listed twice")
        bad = out["dataset_to_index"] - out["dataset_from_index"] != out["length"]
        if bad.any():
            e = int(out["episode_index"][np.argmax(bad)])
            raise UditError(f"{self.root / 'meta' / 'episodes'}: episode {e}'s length disagrees with its "
                            "dataset_from_index/to_index")
        return out

    def data_file(self, chunk: int, file: int) -> Path:
        return self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)

    def episode_file(self, name: str) -> Path:
        """The data file that holds episode ``name``'s rows."""
        i = self.names.index(name)
        return self.data_file(int(self.episodes["data/chunk_index"][i]), int(self.episodes["data/file_index"][i]))

    def video_file(self, key: str, chunk: int, file: int) -> Path:
        return self.root / self.info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)

    def rows(self, names: list[str], features: list[str]) -> dict[str, list[np.ndarray]]:
        """Per episode of ``names``, each feature's values [length, *shape] (and the row timestamps under
        'timestamp'), read from the data files that hold them; each checked against its declared shape."""
        import pyarrow.parquet as pq

        indices = [self.names.index(n) for n in names]
        by_file: dict[tuple[int, int], list[int]] = {}
        for i in indices:
            by_file.setdefault((int(self.episodes["data/chunk_index"][i]),
                                int(self.episodes["data/file_index"][i])), []).append(i)
        wanted = list(dict.fromkeys(["index", "timestamp", *features]))
        per_episode: dict[int, dict[str, np.ndarray]] = {}
        for (chunk, number), episodes in by_file.items():
            path = self.data_file(chunk, number)
            if not path.is_file():
                raise UditError(f"{path}: missing (meta/episodes places episode "
                                f"{int(self.episodes['episode_index'][episodes[0]])} in it)")
            schema = _read_schema(path)
            for name in wanted:
                if name not in schema.names:
                    raise UditError(f"{path}: no column '{name}' (meta/info.json lists it as a feature)")
            table = pq.read_table(path, columns=wanted)
            columns = {name: self._column(path, table, name) for name in wanted}
            order = np.argsort(columns["index"].reshape(-1), kind="stable")
            index = columns["index"].reshape(-1)[order]
            for i in episodes:
                lo, hi = int(self.episodes["dataset_from_index"][i]), int(self.episodes["dataset_to_index"][i])
                wanted_rows = np.arange(lo, hi)
                at = np.minimum(np.searchsorted(index, wanted_rows), max(len(index) - 1, 0))
                if hi > lo and (len(index) == 0 or not np.array_equal(index[at], wanted_rows)):
                    raise UditError(f"{path}: rows index {lo}..{hi - 1} of episode "
                                    f"{int(self.episodes['episode_index'][i])} (meta/episodes) are not all there")
                per_episode[i] = {name: v[order[at]] for name, v in columns.items()}
        out = {name: [per_episode[i][name] for i in indices] for name in wanted}
        out["timestamp"] = [t.reshape(-1).astype(np.float64) for t in out["timestamp"]]
        return out

    def _column(self, path: Path, table: Any, name: str) -> np.ndarray:
        """A column as an array [rows, *shape]; a column whose values disagree with the feature's shape
        is refused, naming the file and the key."""
        import pyarrow as pa

        column = table.column(name).combine_chunks()
        if column.null_count:
            raise UditError(f"{path}: column '{name}' has {column.null_count} empty values")
        feature = self.features[name]
        if feature.dtype == "image":
            return self._images(path, name, column)
        values, rows = column, len(column)
        while pa.types.is_list(values.type) or pa.types.is_large_list(values.type) or \
                pa.types.is_fixed_size_list(values.type):
            values = values.flatten()
        if not (pa.types.is_integer(values.type) or pa.types.is_floating(values.type) or
                pa.types.is_boolean(values.type)):
            raise UditError(f"{path}: column '{name}' holds {values.type} values, expected numbers")
        size = math.prod(feature.shape)
        if rows and len(values) != rows * size or _ragged(column, size):
            per_row = len(values) / rows if rows else 0
            raise UditError(f"{path}: column '{name}' holds {per_row:g} values per row, but meta/info.json's "
                            f"features['{name}'] has shape {list(feature.shape)}")
        return np.asarray(values.to_numpy(zero_copy_only=False)).reshape(rows, *feature.shape)

    def _images(self, path: Path, name: str, column: Any) -> np.ndarray:
        """An image feature's PNG (or JPEG) bytes, decoded to uint8 [rows, H, W, 3]."""
        from PIL import Image

        shape = self.features[name].shape
        frames = np.empty((len(column), *shape), dtype=np.uint8)
        for i, item in enumerate(column.to_pylist()):
            data = item.get("bytes") if isinstance(item, dict) else None
            if not data:
                raise UditError(f"{path}: column '{name}' row {i} holds no image bytes")
            image = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
            if image.shape != shape:
                raise UditError(f"{path}: column '{name}' row {i} is an image of {list(image.shape)}, but "
                                f"meta/info.json's features['{name}'] has shape {list(shape)}")
            frames[i] = image
        return frames

    def frames(self, name: str, episodes: list[str], timestamps: list[np.ndarray]) -> list[np.ndarray]:
        """A video feature's frames at each episode's row timestamps: uint8 [length, H, W, 3] per episode."""
        indices = [self.names.index(n) for n in episodes]
        wanted: dict[Path, list[tuple[int, np.ndarray]]] = {}
        for k, (i, ts) in enumerate(zip(indices, timestamps)):
            path = self.video_file(name, int(self.episodes[f"videos/{name}/chunk_index"][i]),
                                   int(self.episodes[f"videos/{name}/file_index"][i]))
            wanted.setdefault(path, []).append((k, float(self.episodes[f"videos/{name}/from_timestamp"][i]) + ts))
        out: list[np.ndarray] = [np.empty(0)] * len(indices)
        shape = self.features[name].shape
        for path, asks in wanted.items():
            found, filled = decode_at(path, np.concatenate([t for _, t in asks]), shape)
            at = 0
            for k, t in asks:
                missing = ~filled[at:at + len(t)]
                if missing.any():
                    row = int(np.argmax(missing))
                    start = float(self.episodes[f"videos/{name}/from_timestamp"][indices[k]])
                    raise UditError(f"{path}: no frame at {t[row]:.4f} s (within {TOLERANCE_S} s) for row {row} of "
                                    f"episode {episodes[k].split('_')[1]} (from_timestamp {start:.4f} + timestamp "
                                    f"{t[row] - start:.4f}); {int(missing.sum())} of its {len(t)} frames are missing")
                out[k] = found[at:at + len(t)]
                at += len(t)
        return out


def _read_schema(path: Path) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_schema(path)
    except (pa.ArrowException, OSError) as e:
        raise UditError(f"{path}: not a readable parquet file ({str(e).splitlines()[0]})") from None


def _ragged(column: Any, size: int) -> bool:
    """Whether a variable-length list column of numbers has a row of another length than ``size``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    lists = (pa.types.is_list, pa.types.is_large_list)
    if not any(is_list(column.type) for is_list in lists) or any(
            is_list(column.type.value_type) for is_list in (*lists, pa.types.is_fixed_size_list)):
        return False  # fixed-size lists cannot be ragged; nested ones are checked by their total count
    return bool((pc.list_value_length(column).to_numpy(zero_copy_only=False) != size).any())


def _numeric(dtype: str) -> bool:
    try:
        kind = np.dtype(dtype)
    except TypeError:
        return False
    return np.issubdtype(kind, np.number) or kind == np.bool_


def decode_at(path: Path, times: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The frames of the video at ``path`` shown at ``times`` (seconds), uint8 [len(times), H, W, 3], and
    which times had a frame within :data:`TOLERANCE_S` (the rest are left unset)."""
    import av

    if not path.is_file():
        raise UditError(f"{path}: missing (meta/episodes places frames in it)")
    order = np.argsort(times, kind="stable")
    sorted_times = times[order]
    out = np.empty((len(times), *shape), dtype=np.uint8)
    filled = np.zeros(len(times), dtype=bool)
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise UditError(f"{path}: holds no video stream")
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * frame.time_base)
                lo = np.searchsorted(sorted_times, t - TOLERANCE_S)
                hi = np.searchsorted(sorted_times, t + TOLERANCE_S)
                if hi > lo:
                    image = frame.to_ndarray(format="rgb24")
                    if image.shape != shape:
                        raise UditError(f"{path}: frames are {list(image.shape)}, but meta/info.json gives its "
                                        f"feature shape {list(shape)}")
                    out[order[lo:hi]] = image
                    filled[order[lo:hi]] = True
                if t > sorted_times[-1] + TOLERANCE_S:
                    break
    except av.error.FFmpegError as e:
        raise UditError(f"{path}: not a readable video ({e})") from None
    return out, filled


# ---- udit's view: a layout and the demonstrations ---------------------------------------------------

def read_layout(path: Path, obs_keys: list[str], action_space: str, train_filter: str | None = "train",
                valid_filter: str | None = "valid", n_demos: int | None = None) -> Layout:
    """The episodes a run trains and validates on, and what it reads of them (robomimic's
    :func:`udit.data.robomimic.read_layout` for a LeRobot folder). Without a split named
    ``valid_filter`` (LeRobot writes only ``train``), a seeded tenth of the training episodes validates."""
    data = LeRobotFolder(path)
    features = {k: data.feature(k) for k in obs_keys}
    action = data.action_feature(action_space)
    if len(action.shape) != 1:
        raise UditError(f"{data.info_path}: features['{action.name}'] has shape {list(action.shape)}, expected "
                        "[action width]")
    keys = data.filter_keys()
    for name, default, flag in ((train_filter, "train", "train_filter"), (valid_filter, "valid", "valid_filter")):
        if name not in (None, default) and name not in keys:
            raise UditError(f"--data.{flag}={name}: {data.info_path} has no split or mask '{name}'; its splits: "
                            f"{', '.join(keys) or 'none'}")
    train = keys.get(train_filter, data.names) if train_filter else data.names
    if not train:
        raise UditError(f"{data.info_path}: split '{train_filter}' names no episode to train on")
    if valid_filter and valid_filter in keys:
        valid = keys[valid_filter]
    elif valid_filter:
        split = split_masks(train, SPLIT_SEED)
        train, valid = split["train"], split["valid"]
    else:
        valid = []
    if n_demos is not None:
        if not 0 < n_demos <= len(train):
            raise UditError(f"--data.n_demos={n_demos}: {path} has {len(train)} training episodes")
        train = train[:n_demos]
    first = data.rows(train[:1], [action.name])[action.name][0]
    check_action_shape(data.info_path, f"features['{action.name}']", first)
    reference = first[0, 3:6].astype(np.float64) if action.shape[0] >= 6 and action_space != "delta" else None
    lengths = {n: data.length(n) for n in data.names}
    image_bytes = sum(lengths[n] * math.prod(f.shape) for n in train + valid for f in features.values() if f.camera)
    return Layout(
        obs_shapes={k: list(f.shape) if f.camera else [math.prod(f.shape)] for k, f in features.items()},
        stored_action_dim=action.shape[0], reference=reference, env_args=data.env_args(),
        image_bytes=int(image_bytes), train=train, train_steps=sum(lengths[n] for n in train), valid=valid,
        control_hz=data.fps)


class Episodes:
    """Selected episodes of a LeRobot folder in memory, as :class:`udit.data.robomimic.Demos` holds a
    robomimic file's: low-dim keys float32 [N, D], cameras uint8 [N, H, W, 3] decoded at the rows'
    timestamps, actions of ``action_space``."""

    def __init__(self, path: str | Path, obs_keys: list[str], episodes: list[str], action_dim: int | None = None,
                 action_space: str = "delta", reference: np.ndarray | None = None) -> None:
        data = LeRobotFolder(path)
        self.path, self.obs_keys, self.names = data.root, obs_keys, episodes
        features = {k: data.feature(k) for k in obs_keys}
        action = data.action_feature(action_space)
        columns = [action.name] + [f.name for f in features.values() if f.dtype != "video"]
        rows = data.rows(episodes, columns)
        actions = rows[action.name]
        for name, a in zip(episodes, actions):
            where = data.episode_file(name)
            check_action_shape(where, action.name, a)
            if action_dim and a.shape[1] != action_dim:
                raise UditError(f"{where}: {action.name} of {name} has width {a.shape[1]}, expected {action_dim}")
            check_values(where, f"{action.name} of {name}", a)
        self.lengths = np.array([len(a) for a in actions])
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.actions = actions_lib.from_dataset(np.concatenate(actions), action_space, reference)
        self.obs: dict[str, np.ndarray] = {}
        for key, f in features.items():
            if f.dtype == "video":
                values = data.frames(f.name, episodes, rows["timestamp"])
            else:
                values = rows[f.name]
                for name, v in zip(episodes, values):
                    check_values(data.episode_file(name), f"{f.name} of {name}", v)
            stacked = np.concatenate(values)
            self.obs[key] = stacked if f.camera else stacked.astype(np.float32).reshape(len(stacked), -1)

    def stats(self) -> dict[str, Any]:
        """Min and max of actions and every low-dim observation key, over these episodes (not meta/stats.json)."""
        return min_max(self.actions, self.obs)
