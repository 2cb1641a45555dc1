"""Robomimic-style HDF5 demonstrations as a Lightning datamodule.

A sample is a window of ``horizon`` steps of one demonstration: the first ``n_obs_steps``
observations and all ``horizon`` actions. Windows start up to ``n_obs_steps - 1`` steps before the
episode and end up to ``n_action_steps - 1`` steps after it; missing steps repeat the edge frame.
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path
from typing import Any

import h5py
import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities.rank_zero import rank_zero_only
from torch.utils.data import DataLoader, Dataset

from udit.data import actions as actions_lib
from udit.errors import UditError
from udit.nn.encoders import is_image

LOWDIM_KEYS = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]


def _demo_index(name: str) -> int:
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
                actions.append(_read(self.path, group, key))
                for k in obs_keys:
                    dataset = _dataset(self.path, group, f"obs/{k}")
                    lazy = not images_in_memory and is_image(list(dataset.shape[1:]))
                    obs[k].append(dataset.shape if lazy else _read(self.path, group, f"obs/{k}"))
        _check_actions(self.path, demos, actions, action_dim, key)
        for k in obs_keys:
            for name, a, o in zip(demos, actions, obs[k]):
                steps = o[0] if isinstance(o, tuple) else len(o)
                if steps != len(a):
                    raise UditError(f"{self.path}: data/{name}/obs/{k} has {steps} steps, {key} have {len(a)}")
        self.lengths = np.array([len(a) for a in actions])
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.actions = actions_lib.from_dataset(np.concatenate(actions), action_space, reference)
        self.obs = {
            k: LazyFrames(self.path, k, demos, v) if isinstance(v[0], tuple) else _obs_array(np.concatenate(v))
            for k, v in obs.items()
        }

    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Min and max of actions and every low-dim observation key."""
        arrays = {"action": self.actions, **{k: v for k, v in self.obs.items() if not is_image(list(v.shape[1:]))}}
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


def _obs_array(x: np.ndarray) -> np.ndarray:
    """Images stay uint8 [N, H, W, 3]; low-dim keys become float32 [N, D]."""
    return x if is_image(list(x.shape[1:])) else x.astype(np.float32).reshape(len(x), -1)


def open_robomimic(path: Path) -> h5py.File:
    """Open ``path`` read-only, with a one-line error for a missing, unreadable or non-robomimic file."""
    if not path.is_file():
        raise UditError(f"{path}: no such file (expected a robomimic HDF5 dataset)")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise UditError(f"{path}: not a readable HDF5 file ({str(e).splitlines()[0]})") from None
    if "data" not in f or not any(_demo_index(n) >= 0 for n in f["data"]):
        f.close()
        raise UditError(f"{path}: not a robomimic dataset (expected groups data/demo_<i>)")
    return f


def _dataset(path: Path, group: h5py.Group, key: str) -> h5py.Dataset:
    if key not in group:
        available = ", ".join(sorted(group["obs"])) if key.startswith("obs/") and "obs" in group else ""
        hint = f" (available: {available})" if available else ""
        if key == "actions_abs":
            hint = " (absolute action spaces need it; `udit collect` records it beside the delta `actions`)"
        raise UditError(f"{path}: {group.name.lstrip('/')} has no key '{key}'{hint}")
    return group[key]


def _read(path: Path, group: h5py.Group, key: str) -> np.ndarray:
    dataset = _dataset(path, group, key)
    try:
        return dataset[()]
    except OSError as e:
        raise UditError(f"{path}: {group.name.lstrip('/')}/{key} cannot be read ({str(e).splitlines()[0]})") from None


def _check_actions(path: Path, demos: list[str], actions: list[np.ndarray], width: int | None,
                   key: str = "actions") -> None:
    """Every demo's actions are finite and ``width`` wide (default: as wide as the first demo's)."""
    width = width or (actions[0].shape[-1] if actions[0].ndim == 2 else None)
    for name, a in zip(demos, actions):
        if a.ndim != 2 or a.shape[1] != width:
            got = a.shape[1] if a.ndim == 2 else f"shape {a.shape}"
            raise UditError(f"{path}: data/{name}/{key} has width {got}, expected {width} like the other demos")
        if not np.isfinite(a).all():
            raise UditError(f"{path}: data/{name}/{key} contains NaN or inf")


class WindowDataset(Dataset):
    """Fixed-length windows over the demonstrations, with edge padding."""

    def __init__(self, demos: Demos, horizon: int, n_obs_steps: int, n_action_steps: int) -> None:
        self.demos, self.horizon, self.n_obs_steps = demos, horizon, n_obs_steps
        first, last = -(n_obs_steps - 1), n_action_steps - 1 - horizon
        self.windows = np.array(
            [(e, s) for e, length in enumerate(demos.lengths) for s in range(first, length + last + 1)]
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


def _wait_for(path: Path, timeout_s: float = 1800.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise UditError(f"{path}: rank 0 did not finish collecting it in {timeout_s:.0f} s (is the disk shared?)")
        time.sleep(2.0)


def _identity_collate(batch: dict[str, Any]) -> dict[str, Any]:
    return batch


class RobomimicDataModule(L.LightningDataModule):
    """Robomimic HDF5 demonstrations; with no ``path``, scripted demonstrations udit makes itself.

    Args:
        path: a robomimic HDF5 file. None: ``{demo_dir}/{demo_task}_scripted_{demo_episodes}.hdf5``
            (``..._{image_size}px.hdf5`` with cameras), collected with udit's scripted expert the
            first time it is needed, recording ``demo_cameras`` if given.
        obs_keys: low-dim observation keys under ``data/demo_<i>/obs``.
        n_demos: use only the first N training demonstrations (the data-scaling study).
        train_filter, valid_filter: ``mask/<name>`` filter keys; without ``mask/<train_filter>`` every
            demo trains, and without ``mask/<valid_filter>`` there is no validation set.
        action_space: ``delta`` (the file's ``actions``), ``absolute`` or ``absolute_6d`` (its
            ``actions_abs``); see :mod:`udit.data.actions`. Rollouts get env_args whose controller
            takes that space's actions.
        images_in_memory_gb: camera data up to this size (decoded) is loaded into memory once;
            larger datasets are read from the file a batch at a time, in each loader worker.
    """

    def __init__(
        self,
        path: str | None = None,
        obs_keys: list[str] = LOWDIM_KEYS,
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        n_demos: int | None = None,
        batch_size: int = 256,
        num_workers: int = 0,
        train_filter: str = "train",
        valid_filter: str | None = "valid",
        demo_task: str = "Lift",
        demo_episodes: int = 100,
        demo_dir: str = "data",
        demo_seed: int = 0,
        demo_cameras: list[str] | None = None,
        demo_image_size: int = 84,
        action_space: actions_lib.ActionSpace = "delta",
        images_in_memory_gb: float = 8.0,
    ) -> None:
        super().__init__()
        name = f"{demo_task.lower()}_scripted_{demo_episodes}" + (f"_{demo_image_size}px" if demo_cameras else "")
        self.path = Path(path) if path else Path(demo_dir) / f"{name}.hdf5"
        self.demo_cameras, self.demo_image_size = demo_cameras, demo_image_size
        self.scripted = path is None
        self.obs_keys = list(obs_keys)
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.n_demos, self.batch_size, self.num_workers = n_demos, batch_size, num_workers
        self.train_filter, self.valid_filter = train_filter, valid_filter
        self.demo_task, self.demo_episodes, self.demo_seed = demo_task, demo_episodes, demo_seed
        self.action_space, self.images_in_memory_gb = action_space, images_in_memory_gb
        self._meta: dict[str, Any] | None = None
        self.train_demos: Demos | None = None
        self.valid_demos: Demos | None = None

    def prepare_data(self) -> None:
        """Collect the default scripted dataset when it is missing (a user's path must exist)."""
        if not self.scripted or self.path.exists():
            return
        if rank_zero_only.rank != 0:
            _wait_for(self.path)  # another process of this run is collecting it
            return
        from udit.data.collect import collect

        collect(self.demo_task, self.demo_episodes, self.path, seed=self.demo_seed, cameras=self.demo_cameras,
                image_size=self.demo_image_size)

    def _read_meta(self) -> dict[str, Any]:
        if self._meta is None:
            self.prepare_data()
            with open_robomimic(self.path) as f:
                demos = sorted((n for n in f["data"] if _demo_index(n) >= 0), key=_demo_index)
                first = f["data"][demos[0]]
                obs_shapes = {k: list(_dataset(self.path, first, f"obs/{k}").shape[1:]) for k in self.obs_keys}
                action = _read(self.path, first, actions_lib.dataset_key(self.action_space))
                env_args = f["data"].attrs.get("env_args")
                image_bytes = sum(
                    np.prod(f["data"][name]["obs"][k].shape, dtype=np.int64)
                    for name in demos for k in self.obs_keys if is_image(obs_shapes[k])
                )
                train, valid = demos, []
                if "mask" in f and self.train_filter in f["mask"]:
                    train = sorted((n.decode() for n in f["mask"][self.train_filter][()]), key=_demo_index)
                if self.valid_filter and "mask" in f and self.valid_filter in f["mask"]:
                    valid = sorted((n.decode() for n in f["mask"][self.valid_filter][()]), key=_demo_index)
            if self.n_demos is not None:
                if not 0 < self.n_demos <= len(train):
                    raise UditError(f"--data.n_demos={self.n_demos}: {self.path} has {len(train)} training demos")
                train = train[: self.n_demos]
            if env_args is not None:
                env_args = actions_lib.with_input_type(json.loads(env_args), self.action_space)
            stored_dim = int(action.shape[-1]) if action.ndim == 2 else 0
            self._meta = {
                "obs_shapes": obs_shapes,
                "stored_action_dim": stored_dim,
                "action_dim": actions_lib.action_dim(self.action_space, stored_dim),
                # One rotation-vector reference for every split, so train and valid targets agree.
                "reference": action[0, 3:6].astype(np.float64) if stored_dim >= 6 else None,
                "env_args": env_args,
                "images_in_memory": image_bytes <= self.images_in_memory_gb * 2**30,
                "train": train,
                "valid": valid,
            }
        return self._meta

    # Read when the CLI links data shapes into the model, so they never have to be typed twice.
    @property
    def obs_shapes(self) -> dict[str, list[int]]:
        return self._read_meta()["obs_shapes"]

    @property
    def action_dim(self) -> int:
        return self._read_meta()["action_dim"]

    @property
    def env_args(self) -> dict[str, Any] | None:
        return self._read_meta()["env_args"]

    def setup(self, stage: str) -> None:
        meta = self._read_meta()
        kwargs = {"action_dim": meta["stored_action_dim"], "action_space": self.action_space,
                  "reference": meta["reference"], "images_in_memory": meta["images_in_memory"]}
        if self.train_demos is None:
            self.train_demos = Demos(self.path, self.obs_keys, meta["train"], **kwargs)
        if self.valid_demos is None and meta["valid"]:
            self.valid_demos = Demos(self.path, self.obs_keys, meta["valid"], **kwargs)

    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Normalisation statistics of the training set."""
        self.setup("fit")
        return self.train_demos.stats()

    def _loader(self, demos: Demos, shuffle: bool) -> DataLoader:
        dataset = WindowDataset(demos, self.horizon, self.n_obs_steps, self.n_action_steps)
        return DataLoader(
            dataset, batch_size=self.batch_size, shuffle=shuffle, num_workers=self.num_workers,
            collate_fn=_identity_collate, persistent_workers=self.num_workers > 0, drop_last=False,
            pin_memory=torch.cuda.is_available(),
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_demos, shuffle=True)

    def val_dataloader(self) -> DataLoader | list:
        return self._loader(self.valid_demos, shuffle=False) if self.valid_demos else []

    def test_dataloader(self) -> DataLoader | list:
        """The validation demos: ``udit test`` reports their loss, and rollouts if enabled."""
        return self.val_dataloader()
