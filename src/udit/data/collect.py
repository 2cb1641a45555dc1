"""Collect scripted-expert demonstrations into a robomimic-layout HDF5 file."""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from udit.data.experts import EXPERTS
from udit.errors import UditError
from udit.sim.env import (
    DEFAULT_IMAGE_SIZE,
    absolute_action,
    default_env_args,
    is_success,
    make_env,
    observation,
    reset,
)

# Steps recorded after the first success, so the last frames show the solved scene.
STEPS_AFTER_SUCCESS = 8
VALID_FRACTION = 0.1


@dataclass
class Episode:
    """One rollout's per-step records, each list with one entry per action."""

    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    # The same steps as absolute controller goals (udit.data.actions), for absolute action spaces.
    actions_abs: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    next_obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    success: bool = False
    # MJCF of the episode's model, taken after reset: some tasks (Door) move bodies in the
    # model itself, which the flattened sim state does not record.
    model_file: str = ""
    seed: int = 0

    def __len__(self) -> int:
        """Number of recorded steps."""
        return len(self.actions)


def run_episode(env: Any, expert: Any, seed: int, max_steps: int) -> Episode:
    """Roll the expert out from the initial state of seed, recording every step."""
    episode = Episode(seed=seed)
    obs = reset(env, seed)
    episode.model_file = env.sim.model.get_xml()
    expert.reset()
    # Experts that read privileged simulator state get the env of this episode.
    if hasattr(expert, "bind"):
        expert.bind(env)
    first_success: int | None = None
    for step in range(max_steps):
        # The state is taken before the action, so states[i] pairs with obs[i].
        state = np.array(env.sim.get_state().flatten())
        action = expert.act(obs)
        raw, reward, _, _ = env.step(action)
        next_obs = observation(raw)
        episode.states.append(state)
        episode.actions.append(action)
        episode.actions_abs.append(absolute_action(env, action))
        episode.rewards.append(float(reward))
        episode.obs.append(obs)
        episode.next_obs.append(next_obs)
        obs = next_obs
        if first_success is None and is_success(env):
            first_success = step
        if first_success is not None and step - first_success >= STEPS_AFTER_SUCCESS:
            break
    # Judged at the end, so an episode that drops the cube again is not kept.
    episode.success = is_success(env)
    return episode


def _stack_obs(frames: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """List of per-step observation dicts -> dict of (N, ...) arrays."""
    return {key: np.stack([frame[key] for frame in frames]) for key in frames[0]}


def _create_obs_dataset(group: h5py.Group, key: str, value: np.ndarray) -> None:
    """Store one observation key; images are gzip-compressed (they dominate the file size)."""
    if value.dtype == np.uint8 and value.ndim == 4:
        # One chunk per frame keeps random access to single frames cheap for data loaders.
        chunks = (1, *value.shape[1:])
        group.create_dataset(key, data=value, chunks=chunks, compression="gzip", compression_opts=4)
    else:
        group.create_dataset(key, data=value)


def write_demo(data: h5py.Group, name: str, episode: Episode, model_file: str | None = None) -> None:
    """Write one episode as data/<name> in the robomimic layout."""
    demo = data.create_group(name)
    n = len(episode)
    demo.attrs["num_samples"] = n
    demo.attrs["model_file"] = model_file if model_file is not None else episode.model_file
    # Not part of robomimic's layout (readers ignore it): reset(env, seed) rebuilds the
    # episode's initial scene, model-side placements included.
    demo.attrs["seed"] = episode.seed
    demo.create_dataset("states", data=np.stack(episode.states))
    demo.create_dataset("actions", data=np.stack(episode.actions).astype(np.float32))
    demo.create_dataset("actions_abs", data=np.stack(episode.actions_abs).astype(np.float32))
    demo.create_dataset("rewards", data=np.asarray(episode.rewards, dtype=np.float64))
    dones = np.zeros(n, dtype=np.int64)
    dones[-1] = 1
    demo.create_dataset("dones", data=dones)
    for group_name, frames in (("obs", episode.obs), ("next_obs", episode.next_obs)):
        group = demo.create_group(group_name)
        for key, value in _stack_obs(frames).items():
            _create_obs_dataset(group, key, value)


def split_masks(names: list[str], seed: int) -> dict[str, list[str]]:
    """90/10 train/valid split of demo names, with a valid demo whenever there are two."""
    n_valid = max(1, round(VALID_FRACTION * len(names))) if len(names) >= 2 else 0
    order = np.random.default_rng(seed).permutation(len(names))
    valid = {names[i] for i in order[:n_valid]}
    return {
        "train": [name for name in names if name not in valid],
        "valid": [name for name in names if name in valid],
    }


def _write_masks(file: h5py.File, masks: dict[str, list[str]]) -> None:
    """Store each mask as a bytes-string array under mask/<name>."""
    group = file.create_group("mask")
    for key, names in masks.items():
        group.create_dataset(key, data=np.array(names, dtype="S"))


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse to replace an existing output file unless asked to."""
    if out.exists() and not overwrite:
        raise UditError(f"{out} already exists; pass --overwrite (overwrite=True) to replace it")


def _record(
    file: h5py.File,
    env: Any,
    task: str,
    seeds: range,
    max_steps: int,
    progress: bool,
) -> list[int]:
    """Run the expert on every seed, writing the kept demos; return their lengths."""
    expert = EXPERTS[task]()
    data = file["data"]
    lengths: list[int] = []
    with tqdm(seeds, desc=f"collect {task}", unit="ep", disable=not progress) as bar:
        for attempted, seed in enumerate(bar, start=1):
            episode = run_episode(env, expert, seed, max_steps)
            if episode.success:
                write_demo(data, f"demo_{len(lengths)}", episode)
                lengths.append(len(episode))
            bar.set_postfix(success=f"{len(lengths) / attempted:.2f}")
    return lengths


def collect(
    task: str,
    n_episodes: int,
    out: str | Path,
    seed: int = 0,
    max_steps: int = 400,
    progress: bool = True,
    overwrite: bool = False,
    cameras: Sequence[str] | None = None,
    image_size: int = DEFAULT_IMAGE_SIZE,
) -> dict[str, Any]:
    """Run the task's expert on seeds seed.. seed+n_episodes-1 and save the successes to out.

    cameras (e.g. ["agentview", "robot0_eye_in_hand"]) also records upright uint8
    obs/<camera>_image frames of image_size x image_size pixels.
    """
    start = time.perf_counter()
    out = Path(out)
    _check_out(out, overwrite)
    if task not in EXPERTS:
        raise UditError(f"no expert for task {task!r}; experts exist for: {', '.join(EXPERTS)}")
    if n_episodes < 1:
        raise UditError(f"n_episodes must be at least 1, got {n_episodes}")
    env_args = default_env_args(task, cameras=cameras, image_size=image_size)
    out.parent.mkdir(parents=True, exist_ok=True)
    env = make_env(env_args)
    # Beside out, so the final os.replace is a same-filesystem rename; not mkstemp, whose
    # 0600 mode the finished file would keep.
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex}.tmp")
    try:
        with h5py.File(tmp, "w") as file:
            data = file.create_group("data")
            data.attrs["env_args"] = json.dumps(env_args)
            seeds = range(seed, seed + n_episodes)
            lengths = _record(file, env, task, seeds, max_steps, progress)
            if not lengths:
                raise UditError(f"the {task} expert succeeded in none of {n_episodes} episodes")
            data.attrs["total"] = int(sum(lengths))
            _write_masks(file, split_masks([f"demo_{i}" for i in range(len(lengths))], seed))
        # Checked again: the file may have appeared while we were collecting.
        _check_out(out, overwrite)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
        env.close()
    return {
        "path": str(out),
        "n_attempted": n_episodes,
        "n_kept": len(lengths),
        "success_rate": len(lengths) / n_episodes,
        "mean_length": float(np.mean(lengths)),
        "seconds": time.perf_counter() - start,
    }
