"""Demonstrations as a Lightning datamodule: robomimic HDF5 files, LeRobot v3.0 dataset folders, and
scripted demonstrations made on first use."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import lightning as L
import torch
from jsonargparse.typing import NonNegativeFloat, NonNegativeInt, PositiveFloat, PositiveInt
from lightning.pytorch.utilities.rank_zero import rank_zero_only
from torch.utils.data import DataLoader

from udit import actions as actions_lib
from udit.chunking import ChunkGeometry, PadAfter
from udit.data.lerobot import read_layout as lerobot_layout
from udit.data.robomimic import LOWDIM_KEYS, Demos, WindowDataset, published_source, read_layout
from udit.errors import UditError
from udit.shapes import is_image
from udit.sim.env import default_env_args, with_input_type
from udit.sim.tasks import TaskName


def _wait_for(path: Path, timeout_s: float = 1800.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise UditError(f"{path}: rank 0 did not finish collecting it in {timeout_s:.0f} s (is the disk shared?)")
        time.sleep(2.0)


def _identity_collate(batch: dict[str, Any]) -> dict[str, Any]:
    return batch


class RobomimicDataModule(L.LightningDataModule):
    """Robomimic HDF5 demonstrations or a LeRobot v3.0 dataset; with no ``path``, scripted
    demonstrations udit makes itself.

    Args:
        path: a robomimic HDF5 file, or a LeRobot v3.0 dataset folder (one holding meta/info.json; see
            :mod:`udit.data.lerobot`: its episodes are the demos, its splits the filter keys). None:
            ``{demo_dir}/{demo_task}_scripted_{demo_episodes}.hdf5``
            (``..._{image_size}px.hdf5`` with cameras), collected with udit's scripted expert the
            first time it is needed, recording ``demo_cameras`` if given, in ``demo_workers``
            processes (0: this one; the file is the same for any number).
        obs_keys: observation keys under ``data/demo_<i>/obs`` (cameras are the ``<camera>_image``
            keys); of a LeRobot dataset, its features without the ``observation.`` prefix
            (``state``) and its cameras ``observation.images.<camera>`` as ``<camera>_image``.
        n_demos: use only the first N training demonstrations (the data-scaling study).
        train_filter, valid_filter: ``mask/<name>`` filter keys; without ``mask/<train_filter>`` every
            demo trains, and without ``mask/<valid_filter>`` there is no validation set. Of a LeRobot
            dataset, its ``splits``; without a ``valid_filter`` split a seeded tenth of the training
            episodes validates (null: none).
        action_space: ``delta`` (the file's ``actions``), ``absolute`` or ``absolute_6d`` (its
            ``actions_abs``); see :mod:`udit.actions`. Rollouts get env_args whose controller
            takes that space's actions.
        images_in_memory_gb: camera data up to this size (decoded) is loaded into memory once;
            larger datasets are read from the file a batch at a time, in each loader worker.
        pad_after: how far a training window may run past a demo's end
            (:meth:`udit.chunking.ChunkGeometry.window_starts`): ``action_steps`` (Diffusion
            Policy's) or ``horizon`` (every step of a demo is the present of one window).
        control_hz: the rate the demonstrations were recorded at (control steps per second), for data
            without env_args (a robot's own); saved with the policy and reported by ``udit serve``. A
            file with env_args has its ``control_freq``, and another value is refused.
        env_task: a task of udit's task table whose robosuite environment the data was recorded in,
            for data that does not say (a LeRobot dataset): rollouts get that task's env_args, with
            the cameras of ``obs_keys``. Data whose env_args name another task is refused.
    """

    def __init__(
        self,
        path: str | None = None,
        obs_keys: list[str] = LOWDIM_KEYS,
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        n_demos: PositiveInt | None = None,
        batch_size: PositiveInt = 256,
        num_workers: NonNegativeInt = 0,
        train_filter: str = "train",
        valid_filter: str | None = "valid",
        demo_task: TaskName = "Lift",
        demo_episodes: PositiveInt = 100,
        demo_dir: str = "data",
        demo_seed: NonNegativeInt = 0,
        demo_cameras: list[str] | None = None,
        demo_image_size: PositiveInt = 84,
        demo_workers: NonNegativeInt = 2,
        action_space: actions_lib.ActionSpace = "delta",
        images_in_memory_gb: NonNegativeFloat = 8.0,
        pad_after: PadAfter = "action_steps",
        control_hz: PositiveFloat | None = None,
        env_task: TaskName | None = None,
    ) -> None:
        super().__init__()
        name = f"{demo_task.lower()}_scripted_{demo_episodes}" + (f"_{demo_image_size}px" if demo_cameras else "")
        # Configs name a dataset's usual place under ~ (configs/robomimic/); the shell expands only flags.
        self.path = Path(path).expanduser() if path else Path(demo_dir) / f"{name}.hdf5"
        self.demo_cameras, self.demo_image_size, self.demo_workers = demo_cameras, demo_image_size, demo_workers
        self.scripted = path is None
        self.obs_keys = list(obs_keys)
        if not self.obs_keys:
            raise UditError("--data.obs_keys=[]: name at least one observation key")
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.n_demos, self.batch_size, self.num_workers = n_demos, batch_size, num_workers
        self.train_filter, self.valid_filter = train_filter, valid_filter
        self.demo_task, self.demo_episodes, self.demo_seed = demo_task, demo_episodes, demo_seed
        self.action_space, self.images_in_memory_gb = action_space, images_in_memory_gb
        self.pad_after, self.given_control_hz = pad_after, control_hz
        self.env_task = env_task
        self._meta: dict[str, Any] | None = None
        self.train_demos: Demos | None = None
        self.valid_demos: Demos | None = None

    # What a run trains on, saved in its checkpoints (Lightning's datamodule state) so that a resume on
    # other data is refused (``check_resume``) rather than recorded as one training: the arguments that
    # apply to this run, and what the file gave it (its training demos and their steps), which tells
    # another file at the same path from the same file moved to a cluster's scratch. Left out: where
    # the file lives and how it is read, and the chunk, which the model's arguments fix.
    TRAINING = ("obs_keys", "n_demos", "batch_size", "train_filter", "valid_filter", "action_space", "pad_after")
    SCRIPTED = ("demo_task", "demo_episodes", "demo_seed", "demo_cameras", "demo_image_size")  # without a path

    def state_dict(self) -> dict[str, Any]:
        record = {k: getattr(self, k) for k in self.TRAINING + (self.SCRIPTED if self.scripted else ())}
        if self.scripted and not self.demo_cameras:  # low-dim: [] is no camera, and no image has a size
            record["demo_cameras"] = None
            del record["demo_image_size"]
        if self.env_task:  # recorded only when given: runs from before it existed resume as they were
            record["env_task"] = self.env_task
        meta = self._read_meta()
        record |= {"training demos": len(meta["train"]), "training steps": meta["train_steps"]}
        # Plain JSON values: jsonargparse's PositiveInt is an int subclass, which a safe load refuses.
        return json.loads(json.dumps(record))

    def prepare_data(self) -> None:
        """Collect the default scripted dataset when it is missing (a user's path must exist)."""
        if self.path.exists():
            return
        if not self.scripted:
            source = published_source(self.path)
            raise UditError(f"--data.path {self.path}: no such file (expected a robomimic HDF5 dataset"
                            + (f"; {source})" if source else ")"))
        if rank_zero_only.rank != 0:
            _wait_for(self.path)  # another process of this run is collecting it
            return
        from udit.sim.collect import collect_once

        collect_once(self.demo_task, self.demo_episodes, self.path, seed=self.demo_seed, cameras=self.demo_cameras,
                     image_size=self.demo_image_size, n_workers=self.demo_workers)

    def _read_meta(self) -> dict[str, Any]:
        if self._meta is None:
            self.prepare_data()
            reader = lerobot_layout if self.lerobot else read_layout
            layout = reader(self.path, self.obs_keys, self.action_space, self.train_filter, self.valid_filter,
                            self.n_demos)
            env_args = self._task_env_args(layout.env_args, layout.obs_shapes)
            env_args = None if env_args is None else with_input_type(env_args, self.action_space)
            self._meta = {
                "obs_shapes": layout.obs_shapes,
                "stored_action_dim": layout.stored_action_dim,
                "action_dim": actions_lib.action_dim(self.action_space, layout.stored_action_dim),
                "reference": layout.reference,
                "env_args": env_args,
                "control_hz": self._control_hz(env_args, layout.control_hz),
                "images_in_memory": layout.image_bytes <= self.images_in_memory_gb * 2**30,
                "train": layout.train,
                "train_steps": layout.train_steps,
                "valid": layout.valid,
            }
        return self._meta

    @property
    def lerobot(self) -> bool:
        """Whether ``path`` is a LeRobot dataset (a folder) rather than a robomimic file."""
        return self.path.is_dir()

    def _task_env_args(self, env_args: dict[str, Any] | None,
                       obs_shapes: dict[str, list[int]]) -> dict[str, Any] | None:
        """The data's env_args, or with ``env_task`` those udit collect writes for that task (same cameras)."""
        if self.env_task is None:
            return env_args
        if env_args is not None:
            if env_args["env_name"] != self.env_task:
                raise UditError(f"--data.env_task {self.env_task}: {self.path} was recorded in "
                                f"{env_args['env_name']} (its env_args say so)")
            return env_args
        cameras = {k.removesuffix("_image"): s for k, s in obs_shapes.items() if is_image(s)}
        sizes = {s[0] for s in cameras.values()} | {s[1] for s in cameras.values()}
        if len(sizes) > 1:
            raise UditError(f"--data.env_task {self.env_task}: rollouts render every camera at one square size; "
                            f"{self.path}'s cameras are " + ", ".join(f"{k} {s[0]}x{s[1]}" for k, s in cameras.items()))
        return default_env_args(self.env_task, cameras=list(cameras) or None, image_size=sizes.pop() if sizes else 84)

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

    @property
    def control_hz(self) -> float | None:
        return self._read_meta()["control_hz"]

    def _control_hz(self, env_args: dict[str, Any] | None, data_hz: float | None) -> float | None:
        """The data's control rate: its env_args' ``control_freq``, else the rate the data itself records
        (a LeRobot dataset's fps), else ``--data.control_hz`` (or None)."""
        recorded = ((env_args or {}).get("env_kwargs") or {}).get("control_freq")
        source = "its env_args' control_freq"
        if recorded is None and data_hz is not None:
            recorded, source = data_hz, "its fps"
        if recorded is None:
            return None if self.given_control_hz is None else float(self.given_control_hz)
        if self.given_control_hz is not None and float(self.given_control_hz) != float(recorded):
            raise UditError(f"--data.control_hz {self.given_control_hz}: {self.path} was recorded at "
                            f"{recorded:g} Hz ({source}); leave the flag out")
        return float(recorded)

    def setup(self, stage: str) -> None:
        meta = self._read_meta()
        kwargs = {"action_dim": meta["stored_action_dim"], "action_space": self.action_space,
                  "reference": meta["reference"], "images_in_memory": meta["images_in_memory"]}
        if self.lerobot:
            from udit.data.lerobot import Episodes

            if not meta["images_in_memory"]:
                raise UditError(f"{self.path}: its camera frames take more than --data.images_in_memory_gb="
                                f"{self.images_in_memory_gb:g} decoded, and udit decodes a LeRobot dataset's videos "
                                "into memory: raise the limit, or convert it (udit data convert) to read frames lazily")
            load = Episodes
            del kwargs["images_in_memory"]
        else:
            load = Demos
        if self.train_demos is None:
            self.train_demos = load(self.path, self.obs_keys, meta["train"], **kwargs)
            self._windows(self.train_demos)  # refuse demos too short for one window now, not at the first batch
        if self.valid_demos is None and meta["valid"]:
            self.valid_demos = load(self.path, self.obs_keys, meta["valid"], **kwargs)

    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Normalisation statistics of the training set."""
        self.setup("fit")
        return self.train_demos.stats()

    def _windows(self, demos: Demos) -> WindowDataset:
        geometry = ChunkGeometry(self.horizon, self.n_obs_steps, self.n_action_steps)
        windows = WindowDataset(demos, geometry, self.pad_after)
        if len(windows) == 0:
            shortest = geometry.horizon - geometry.n_action_steps - geometry.now + 1
            names = ", ".join(demos.names[:3]) + ("..." if len(demos.names) > 3 else "")
            raise UditError(f"{self.path}: no demo of {names} is long enough for one window: a window of "
                            f"horizon {geometry.horizon} needs "
                            f"{shortest} steps (the longest has {int(demos.lengths.max())})")
        return windows

    def _loader(self, demos: Demos, shuffle: bool) -> DataLoader:
        return DataLoader(
            self._windows(demos), batch_size=self.batch_size, shuffle=shuffle, num_workers=self.num_workers,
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
