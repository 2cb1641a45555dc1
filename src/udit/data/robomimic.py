"""Robomimic-style HDF5 demonstrations: reading them into training windows, and writing them.

A sample is a window of ``horizon`` steps of one demonstration: the first ``n_obs_steps``
observations and all ``horizon`` actions, placed by :class:`udit.chunking.ChunkGeometry`; missing
steps before and after the demonstration repeat its edge frame.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from udit import actions as actions_lib
from udit.chunking import ChunkGeometry
from udit.errors import UditError
from udit.shapes import is_image

LOWDIM_KEYS = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]


def demo_index(name: str) -> int:
    """The i of ``demo_<i>``, or -1 for any other group name."""
    match = re.fullmatch(r"demo_(\d+)", name)
    return int(match.group(1)) if match else -1


class Demos:
    """Selected demonstrations of one HDF5 file, checked and loaded into memory.

    Low-dim keys become float32 arrays. Camera keys stay uint8 [N, H, W, 3]: in memory, or with
    ``images_in_memory=False`` as :class:`LazyFrames` read from the file a batch at a time.
    Actions are ``action_space``'s (see :mod:`udit.data.actions`); ``reference`` is that module's
    rotation-vector reference, shared by the splits of one file.
    """

    def __init__(
        self, path: str | Path, obs_keys: list[str], demos: list[str], action_dim: int | None = None,
        action_space: str = "delta", reference: np.ndarray | None = None, images_in_memory: bool = True,
    ) -> None:
        self.path = Path(path)
        self.obs_keys = obs_keys
        self.names = demos
        key = actions_lib.dataset_key(action_space)
        with open_robomimic(self.path) as f:
            actions, obs = [], {k: [] for k in obs_keys}
            for name in demos:
                group = f["data"][name]
                actions.append(read_dataset(self.path, group, key))
                for k in obs_keys:
                    dataset = get_dataset(self.path, group, f"obs/{k}")
                    lazy = not images_in_memory and is_image(list(dataset.shape[1:]))
                    obs[k].append(dataset.shape if lazy else read_dataset(self.path, group, f"obs/{k}"))
        _check_actions(self.path, demos, actions, action_dim, key)
        for k in obs_keys:
            shape = (obs[k][0] if isinstance(obs[k][0], tuple) else obs[k][0].shape)[1:]
            for name, a, o in zip(demos, actions, obs[k]):
                steps = o[0] if isinstance(o, tuple) else len(o)
                if steps != len(a):
                    raise UditError(f"{self.path}: data/{name}/obs/{k} has {steps} steps, {key} have {len(a)}")
                mine = (o if isinstance(o, tuple) else o.shape)[1:]
                if mine != shape:  # the first demo's is the shape the policy is built for
                    raise UditError(f"{self.path}: data/{name}/obs/{k} has steps of shape {list(mine)}, "
                                    f"data/{demos[0]}/obs/{k} of shape {list(shape)}; expected every demo alike")
                if not isinstance(o, tuple):
                    check_values(self.path, f"data/{name}/obs/{k}", o)
        self.lengths = np.array([len(a) for a in actions])
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.actions = actions_lib.from_dataset(np.concatenate(actions), action_space, reference)
        self.obs = {
            k: LazyFrames(self.path, k, demos, v) if isinstance(v[0], tuple) else _obs_array(np.concatenate(v))
            for k, v in obs.items()
        }

    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Min and max of actions and every low-dim observation key."""
        return min_max(self.actions, self.obs)


def min_max(actions: np.ndarray, obs: dict[str, Any]) -> dict[str, dict[str, torch.Tensor]]:
    """Per-dimension min and max of the actions and of every low-dim observation key (the normaliser's)."""
    arrays = {"action": actions, **{k: v for k, v in obs.items() if not is_image(list(v.shape[1:]))}}
    return {k: {"min": torch.from_numpy(v.min(0)), "max": torch.from_numpy(v.max(0))} for k, v in arrays.items()}


class LazyFrames:
    """One camera key of several demos, read from the HDF5 file when indexed (for datasets beyond RAM).

    Each process opens its own file handle on first use, so DataLoader workers read in parallel and
    no h5py handle crosses a fork; pickling drops the handle.
    """

    def __init__(self, path: Path, key: str, demos: list[str], shapes: list[tuple[int, ...]]) -> None:
        self.path, self.key, self.demos = path, key, demos
        self.starts = np.concatenate([[0], np.cumsum([s[0] for s in shapes])[:-1]])
        self.shape = (sum(s[0] for s in shapes), *shapes[0][1:])
        self.dtype = np.dtype(np.uint8)
        self._pid: int | None = None
        self._datasets: list[h5py.Dataset] = []

    def __len__(self) -> int:
        return self.shape[0]

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_pid": None, "_datasets": []}

    def _open(self) -> list[h5py.Dataset]:
        if self._pid != os.getpid():
            file = h5py.File(self.path, "r")
            self._datasets = [file["data"][name]["obs"][self.key] for name in self.demos]
            self._pid = os.getpid()
        return self._datasets

    def __getitem__(self, rows: np.ndarray) -> np.ndarray:
        """Frames at global row indices of any shape -> uint8 [*rows.shape, H, W, 3]."""
        rows = np.asarray(rows)
        flat = rows.reshape(-1)
        demo = np.searchsorted(self.starts, flat, side="right") - 1
        out = np.empty((len(flat), *self.shape[1:]), dtype=np.uint8)
        datasets = self._open()
        for d in np.unique(demo):
            picked = demo == d
            local = flat[picked] - self.starts[d]
            lo, hi = int(local.min()), int(local.max()) + 1
            out[picked] = datasets[d][lo:hi][local - lo]  # one contiguous read per demo
        return out.reshape(*rows.shape, *self.shape[1:])


def check_values(path: Path, key: str, values: np.ndarray) -> None:
    """Stored actions or observations are real numbers and finite; the error names the first bad step."""
    real = (np.issubdtype(values.dtype, np.number) and not np.issubdtype(values.dtype, np.complexfloating))
    if not (real or values.dtype == np.bool_):
        raise UditError(f"{path}: {key} holds {values.dtype} values, expected real numbers")
    if np.issubdtype(values.dtype, np.floating):
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            first = int(np.argmax(bad))
            raise UditError(f"{path}: {key} contains NaN or inf (first at step {first} of {len(values)})")


def _obs_array(x: np.ndarray) -> np.ndarray:
    """Images stay uint8 [N, H, W, 3]; low-dim keys become float32 [N, D]."""
    return x if is_image(list(x.shape[1:])) else x.astype(np.float32).reshape(len(x), -1)


def open_robomimic(path: Path) -> h5py.File:
    """Open ``path`` read-only, with a one-line error for a missing, unreadable or non-robomimic file."""
    if path.is_dir():
        raise UditError(f"{path}: is a folder, expected a robomimic HDF5 file")
    if not path.is_file():
        raise UditError(f"{path}: no such file (expected a robomimic HDF5 dataset)")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise UditError(f"{path}: not a readable HDF5 file ({str(e).splitlines()[0]})") from None
    try:
        check_contained(path, f)  # before any name is looked up: a lookup follows an external link
        if "data" not in f or not any(demo_index(n) >= 0 for n in f["data"]):
            raise UditError(f"{path}: not a robomimic dataset (expected groups data/demo_<i>)")
    except BaseException:
        f.close()
        raise
    return f


def check_contained(path: Path, f: h5py.File) -> None:
    """Refuse, in one line naming the dataset, an HDF5 file that is not wholly its own: an external link
    (to any file, HDF5 or not), a dataset whose raw data lives in another file (``dset.external``:
    /etc/passwd read as actions) or is a virtual view of others, a soft link to nothing, or a link
    type HDF5 does not define; and any dataset whose declared shape is not backed by stored data
    (:func:`check_stored`). Every link is listed without being followed; only hard-linked datasets
    are opened."""
    stat = path.stat()
    version = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if version in _contained:  # a run opens its file several times (layout, training and validation demos)
        return
    links: list[tuple[str, int]] = []  # (name, link type): h5py hands every call the same LinkInfo, refilled
    f.id.links.visit(lambda name, info: links.append((name.decode(errors="replace"), info.type)), info=True)
    for name, kind in links:
        if kind == h5py.h5l.TYPE_EXTERNAL:
            file, target = (v.decode(errors="replace") for v in f.id.links.get_val(name.encode()))
            raise UditError(f"{path}: {name} is an external link to {target} in {file}; udit reads only "
                            "self-contained HDF5 files (copy the data in: h5copy, or h5py's copy)")
        if kind not in (h5py.h5l.TYPE_HARD, h5py.h5l.TYPE_SOFT):
            raise UditError(f"{path}: {name} is a user-defined link; udit reads only self-contained HDF5 files")
    for name, kind in links:
        if kind == h5py.h5l.TYPE_SOFT:
            target = f.id.links.get_val(name.encode()).decode(errors="replace")
            if not _resolves(f, target):
                raise UditError(f"{path}: {name} is a soft link to {target}, which is not in the file")
            continue
        # The low-level API: a file of 4,000 datasets is checked in a fraction of a second, not seconds.
        dataset = h5py.h5o.open(f.id, name.encode())
        if not isinstance(dataset, h5py.h5d.DatasetID):
            continue
        plist = dataset.get_create_plist()
        if plist.get_layout() == h5py.h5d.VIRTUAL:
            raise UditError(f"{path}: {name} is a virtual dataset (a view of other files' data); udit reads only "
                            "self-contained HDF5 files")
        if plist.get_external_count():
            raise UditError(f"{path}: {name} keeps its data outside the file (in "
                            f"{plist.get_external(0)[0].decode(errors='replace')}); udit reads only self-contained "
                            "HDF5 files")
        check_stored(path, name, dataset, plist)
    _contained.add(version)


_contained: set[tuple[str, int, int]] = set()  # the files (path, size, mtime) this process found self-contained


def _resolves(f: h5py.File, target: str) -> bool:
    """Whether a soft link's target is an object of ``f`` (whose external links were refused already)."""
    try:
        return target in f
    except (KeyError, RuntimeError, OSError, ValueError):  # a loop of soft links, a malformed path
        return False


def check_stored(path: Path, name: str, dataset: h5py.h5d.DatasetID, plist: h5py.h5p.PropDCID) -> None:
    """Refuse a dataset whose declared shape is more than the file stores, before anything is allocated
    for it: a demo declaring 10**9 steps in a file of kilobytes (its chunks never written read back
    as zeros) asked for 26 GiB. The rule compares what is declared with what is stored, not sizes:
    compressed chunks are legitimately far smaller than the data they hold (a black camera frame),
    so a chunked dataset must have every chunk its shape spans allocated (HDF5 writes a chunk for
    every one written, whatever its content, so udit collect's, robomimic's and h5py's files have
    them all), and a contiguous or compact one must store all its bytes. A dataset larger than this
    machine's memory is refused too: reading it whole could only fail."""
    shape, kind = dataset.get_space().shape, dataset.get_type()
    if not shape or 0 in shape or kind.get_class() == h5py.h5t.VLEN or (
            kind.get_class() == h5py.h5t.STRING and kind.is_variable_str()):
        return  # scalar or empty, or strings of any length, stored apart from the dataset
    declared = math.prod(shape) * kind.get_size()
    if plist.get_layout() == h5py.h5d.CHUNKED:
        spans = math.prod(-(-n // c) for n, c in zip(shape, plist.get_chunk()))
        stored = dataset.get_num_chunks()
        if stored < spans:
            raise UditError(f"{path}: {name} declares shape {list(shape)} but stores {stored} of the {spans} chunks "
                            "it spans (the rest would read as zeros); refused before reading it")
    elif dataset.get_storage_size() < declared:
        raise UditError(f"{path}: {name} declares shape {list(shape)} ({declared:,} bytes) but stores "
                        f"{dataset.get_storage_size():,}; refused before reading it")
    memory = _memory_bytes()
    if memory and declared > memory:
        raise UditError(f"{path}: {name} declares shape {list(shape)}, {declared / 2**30:.1f} GiB, more than this "
                        f"machine's {memory / 2**30:.1f} GiB of memory; refused before reading it")


def _memory_bytes() -> int | None:
    """This machine's physical memory, where the OS says (not on Windows)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def get_dataset(path: Path, group: h5py.Group, key: str) -> h5py.Dataset:
    """``group[key]``, or a one-line error naming the file, the group and the keys it has."""
    if key not in group:
        available = ", ".join(sorted(group["obs"])) if key.startswith("obs/") and "obs" in group else ""
        hint = f" (available: {available})" if available else ""
        if key == "actions_abs":
            hint = " (absolute action spaces need it; `udit collect` records it beside the delta `actions`)"
        raise UditError(f"{path}: {group.name.lstrip('/')} has no key '{key}'{hint}")
    return group[key]


def read_dataset(path: Path, group: h5py.Group, key: str) -> np.ndarray:
    """The whole of ``group[key]``, or a one-line error for a missing or unreadable key."""
    dataset = get_dataset(path, group, key)
    try:
        return dataset[()]
    except OSError as e:
        raise UditError(f"{path}: {group.name.lstrip('/')}/{key} cannot be read ({str(e).splitlines()[0]})") from None


def parse_env_args(text: str | bytes, where: str) -> dict[str, Any]:
    """robomimic's JSON ``env_args``, refused in one line unless it names an env and its kwargs."""
    try:
        env_args = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UditError(f"{where} is not valid JSON ({e})") from None
    return check_env_args(env_args, where)


_JSON_KINDS = {list: "a list", str: "a string", int: "a number", float: "a number", bool: "a boolean",
               type(None): "null"}


def check_env_args(env_args: Any, where: str) -> dict[str, Any]:
    """``env_args``, refused in one line unless it is a dict that names an env and its kwargs."""
    if not isinstance(env_args, dict):
        kind = _JSON_KINDS.get(type(env_args), f"a {type(env_args).__name__}")
        raise UditError(f"{where} must be a JSON object with env_name and env_kwargs, got {kind}")
    if not isinstance(env_args.get("env_name"), str) or not isinstance(env_args.get("env_kwargs"), dict):
        raise UditError(f"{where} must hold env_name (a string) and env_kwargs (an object); got keys "
                        f"{sorted(env_args)}")
    return env_args


# robomimic v1.5's published files, as its download script lays them out under --download_dir:
# <task>/<dataset type>/<hdf5 type>_v15.hdf5 (the raw file is demo_v15.hdf5). Image files are not
# hosted: robomimic makes them from the raw file's states (scripts/extract_obs_from_raw_datasets.sh),
# with done mode 2 (done at success and at the end) for human demos, 0 for machine-generated ones.
_PUBLISHED_TASKS = {"ph": ("lift", "can", "square", "transport", "tool_hang"),
                    "mh": ("lift", "can", "square", "transport"), "mg": ("lift", "can"), "paired": ("can",)}
_HOSTED = {"ph": ("low_dim", "demo"), "mh": ("low_dim", "demo"), "paired": ("low_dim", "demo"),
           "mg": ("low_dim_sparse", "low_dim_dense", "demo")}
_EXTRACTED = {"image": "--done_mode 2", "image_sparse": "--done_mode 0", "image_dense": "--done_mode 0 --shaped"}
_CAMERAS = "--camera_names agentview robot0_eye_in_hand --camera_height 84 --camera_width 84"


def published_source(path: Path) -> str | None:
    """How robomimic makes ``path`` when it is one of robomimic's v1.5 files where its download script
    puts them (``<dir>/can/ph/low_dim_v15.hdf5``), else None."""
    match = re.fullmatch(r"(\w+)/(\w+)/(\w+)_v15\.hdf5", "/".join(path.parts[-3:]))
    if match is None or match[1] not in _PUBLISHED_TASKS.get(match[2], ()):
        return None
    task, kind, name = match.groups()
    root = path.parents[2]

    def download(hdf5_type: str) -> str:
        return (f"python -m robomimic.scripts.download_datasets --download_dir {root} --tasks {task} "
                f"--dataset_types {kind} --hdf5_types {hdf5_type}")

    if name in _HOSTED[kind]:
        return f"robomimic publishes it: {download('raw' if name == 'demo' else name)}"
    if name not in _EXTRACTED or (name == "image") == (kind == "mg"):  # mg has sparse and dense images only
        return None
    return (f"robomimic makes it from the raw demos: {download('raw')}, then python -m "
            f"robomimic.scripts.dataset_states_to_obs {_EXTRACTED[name]} --dataset {path.parent / 'demo_v15.hdf5'} "
            f"--output_name {path.name} {_CAMERAS}")


def check_action_shape(path: Path, key: str, actions: np.ndarray) -> None:
    """Actions are a [steps, width] array with at least one step."""
    if actions.ndim != 2 or len(actions) == 0:
        raise UditError(f"{path}: {key} has shape {actions.shape}, expected [steps >= 1, action width]")


def _check_actions(path: Path, demos: list[str], actions: list[np.ndarray], width: int | None,
                   key: str = "actions") -> None:
    """Every demo's actions are finite and ``width`` wide (default: as wide as the first demo's)."""
    for name, a in zip(demos, actions):
        check_action_shape(path, f"data/{name}/{key}", a)
    width = width or actions[0].shape[-1]
    for name, a in zip(demos, actions):
        if a.ndim != 2 or a.shape[1] != width:
            got = a.shape[1] if a.ndim == 2 else f"shape {a.shape}"
            raise UditError(f"{path}: data/{name}/{key} has width {got}, expected {width} like the other demos")
        check_values(path, f"data/{name}/{key}", a)


@dataclass(frozen=True)
class Layout:
    """What one run reads of a robomimic file, found from its metadata and shapes (no demo is loaded)."""

    obs_shapes: dict[str, list[int]]  # per step, of each observation key the run reads
    stored_action_dim: int  # the stored actions' width (0 for a file whose actions are not [T, D])
    reference: np.ndarray | None  # the first action's rotation vector: one reference for every split
    env_args: dict[str, Any] | None  # data.attrs["env_args"], parsed and checked
    image_bytes: int  # the camera observations of every demo, uncompressed
    train: list[str]  # the demos trained on, in demo order
    train_steps: int  # their steps, summed
    valid: list[str]  # the demos validated on
    control_hz: float | None = None  # the rate the data says it was recorded at (a LeRobot dataset's fps)


def read_layout(path: Path, obs_keys: list[str], action_space: str, train_filter: str | None = "train",
                valid_filter: str | None = "valid", n_demos: int | None = None) -> Layout:
    """The demos a run trains and validates on (``mask/<filter>`` keys, the first ``n_demos`` of the
    training ones) and what it reads of them. A filter the user named must exist, or the run would
    silently train or validate on other demos; the default ones may be absent (a file with no masks
    trains on every demo)."""
    with open_robomimic(path) as f:
        demos = sorted((n for n in f["data"] if demo_index(n) >= 0), key=demo_index)
        first = f["data"][demos[0]]
        obs_shapes = {k: list(get_dataset(path, first, f"obs/{k}").shape[1:]) for k in obs_keys}
        key = actions_lib.dataset_key(action_space)
        action = read_dataset(path, first, key)
        check_action_shape(path, f"data/{demos[0]}/{key}", action)
        actions_lib.check_width(action_space, int(action.shape[1]), f"{path}: data/{demos[0]}/{key}")
        env_args = f["data"].attrs.get("env_args")
        image_bytes = sum(np.prod(f["data"][name]["obs"][k].shape, dtype=np.int64)
                          for name in demos for k in obs_keys if is_image(obs_shapes[k]))
        masks = list(f["mask"]) if "mask" in f else []
        for name, default, flag in ((train_filter, "train", "train_filter"), (valid_filter, "valid", "valid_filter")):
            if name not in (None, default) and name not in masks:
                raise UditError(f"--data.{flag}={name}: {path} has no mask/{name}; its filter keys: "
                                f"{', '.join(masks) or 'none'}")
        train, valid = demos, []
        if train_filter in masks:
            train = _filtered(path, f, train_filter, demos)
            if not train:
                raise UditError(f"{path}: mask/{train_filter} names no demo to train on")
        if valid_filter and valid_filter in masks:
            valid = _filtered(path, f, valid_filter, demos)
        if n_demos is not None:
            if not 0 < n_demos <= len(train):
                raise UditError(f"--data.n_demos={n_demos}: {path} has {len(train)} training demos")
            train = train[:n_demos]
        train_steps = sum(get_dataset(path, f["data"][name], key).shape[0] for name in train)
    stored_dim = int(action.shape[-1]) if action.ndim == 2 else 0
    return Layout(
        obs_shapes=obs_shapes, stored_action_dim=stored_dim,
        reference=action[0, 3:6].astype(np.float64) if stored_dim >= 6 else None,
        env_args=None if env_args is None else parse_env_args(env_args, f"{path}: data.attrs['env_args']"),
        image_bytes=int(image_bytes), train=train, train_steps=int(train_steps), valid=valid)


def _filtered(path: Path, f: h5py.File, name: str, demos: list[str]) -> list[str]:
    """The demos a ``mask/<name>`` filter key lists; each must exist in the file."""
    listed = sorted((n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][name][()]), key=demo_index)
    missing = [n for n in listed if n not in demos]
    if missing:
        raise UditError(f"{path}: mask/{name} names demos that are not in data/: {', '.join(missing[:5])}")
    return listed


class WindowDataset(Dataset):
    """Fixed-length windows over the demonstrations, with edge padding."""

    def __init__(self, demos: Demos, geometry: ChunkGeometry, pad_after: str = "action_steps") -> None:
        self.demos, self.horizon, self.n_obs_steps = demos, geometry.horizon, geometry.n_obs_steps
        self.windows = np.array(
            [(e, s) for e, length in enumerate(demos.lengths) for s in geometry.window_starts(int(length), pad_after)]
        )

    def __len__(self) -> int:
        return len(self.windows)

    def __getitems__(self, indices: list[int]) -> dict[str, Any]:
        """A whole batch in one vectorised gather (DataLoader uses this instead of per-item calls)."""
        episode, start = self.windows[indices].T
        steps = np.clip(start[:, None] + np.arange(self.horizon), 0, self.demos.lengths[episode][:, None] - 1)
        rows = self.demos.starts[episode][:, None] + steps
        obs_rows = rows[:, : self.n_obs_steps]
        return {
            "obs": {k: torch.from_numpy(v[obs_rows]) for k, v in self.demos.obs.items()},
            "action": torch.from_numpy(self.demos.actions[rows]),
        }

    def __getitem__(self, index: int) -> dict[str, Any]:
        batch = self.__getitems__([index])
        return {"obs": {k: v[0] for k, v in batch["obs"].items()}, "action": batch["action"][0]}


# ---- writing ------------------------------------------------------------------------------------

VALID_FRACTION = 0.1


@dataclass
class Demo:
    """One demonstration as robomimic stores it: per-step arrays, each with one row per action.

    ``actions_abs`` holds the same steps as absolute controller goals (:mod:`udit.actions`);
    ``model_file`` is the MJCF of the episode's model, taken after reset, since some tasks (Door)
    move bodies in the model itself, which the flattened sim state does not record.
    """

    states: np.ndarray
    actions: np.ndarray
    actions_abs: np.ndarray
    rewards: np.ndarray
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    model_file: str
    seed: int

    def __len__(self) -> int:
        return len(self.actions)


def create_obs_dataset(group: h5py.Group, key: str, value: np.ndarray) -> None:
    """Store one observation key; images are gzip-compressed (they dominate the file size)."""
    if value.dtype == np.uint8 and value.ndim == 4:
        # One chunk per frame keeps random access to single frames cheap for data loaders.
        chunks = (1, *value.shape[1:])
        group.create_dataset(key, data=value, chunks=chunks, compression="gzip", compression_opts=4)
    else:
        group.create_dataset(key, data=value)


def write_demo(data: h5py.Group, name: str, demo: Demo) -> None:
    """Write one demonstration as data/<name> in the robomimic layout."""
    group = data.create_group(name)
    n = len(demo)
    group.attrs["num_samples"] = n
    group.attrs["model_file"] = demo.model_file
    # Not part of robomimic's layout (readers ignore it): reset(env, seed) rebuilds the
    # episode's initial scene, model-side placements included.
    group.attrs["seed"] = demo.seed
    group.create_dataset("states", data=demo.states)
    group.create_dataset("actions", data=demo.actions.astype(np.float32))
    group.create_dataset("actions_abs", data=demo.actions_abs.astype(np.float32))
    group.create_dataset("rewards", data=demo.rewards.astype(np.float64))
    dones = np.zeros(n, dtype=np.int64)
    dones[-1] = 1
    group.create_dataset("dones", data=dones)
    for group_name, frames in (("obs", demo.obs), ("next_obs", demo.next_obs)):
        obs_group = group.create_group(group_name)
        for key, value in frames.items():
            create_obs_dataset(obs_group, key, value)


def split_masks(names: list[str], seed: int) -> dict[str, list[str]]:
    """90/10 train/valid split of demo names, with a valid demo whenever there are two."""
    n_valid = max(1, round(VALID_FRACTION * len(names))) if len(names) >= 2 else 0
    order = np.random.default_rng(seed).permutation(len(names))
    valid = {names[i] for i in order[:n_valid]}
    return {
        "train": [name for name in names if name not in valid],
        "valid": [name for name in names if name in valid],
    }


def write_masks(file: h5py.File, masks: dict[str, list[str]]) -> None:
    """Store each mask as a bytes-string array under mask/<name>."""
    group = file.create_group("mask")
    for key, names in masks.items():
        group.create_dataset(key, data=np.array(names, dtype="S"))
