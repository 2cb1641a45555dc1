"""Collect scripted-expert demonstrations into a robomimic-layout HDF5 file."""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from udit.data.robomimic import split_masks, write_demo, write_masks
from udit.errors import UditError
from udit.files import atomic_path, check_folder, exclusive, remove_stale_tmps
from udit.sim.env import DEFAULT_IMAGE_SIZE, default_env_args, make_env
from udit.sim.episode import EpisodeResult, run_episode
from udit.sim.rollouts import episodes_in_workers
from udit.sim.tasks import get_task, step_budget

# Steps recorded after the first success, so the last frames show the solved scene.
STEPS_AFTER_SUCCESS = 8


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse to replace an existing output file unless asked to."""
    if out.exists() and not overwrite:
        raise UditError(f"{out} already exists; pass --overwrite (overwrite=True) to replace it")


def _check_cameras(task: str, cameras: Sequence[str]) -> None:
    """Refuse a camera the task's scene lacks before any episode (robosuite would fail at the first, in a traceback)."""
    env = make_env(default_env_args(task))
    try:
        names = list(env.sim.model.camera_names)
    finally:
        env.close()
    unknown = [c for c in cameras if c not in names]
    if unknown:
        raise UditError(f"--cameras: {', '.join(map(repr, unknown))} is not a camera of {task}; "
                        f"choose from {', '.join(names)}")


def _episodes(env_args: dict[str, Any], task: str, seeds: list[int], max_steps: int,
              n_workers: int) -> Iterator[EpisodeResult]:
    """The expert's recorded episodes, in seed order: here, or in ``n_workers`` processes."""
    expert = get_task(task).expert
    if n_workers > 0:
        yield from episodes_in_workers(expert, env_args, seeds, max_steps, n_workers, record=True,
                                       steps_after_success=STEPS_AFTER_SUCCESS)
        return
    env, agent = make_env(env_args), expert()
    try:
        for seed in seeds:
            yield run_episode(agent, env, task, seed, max_steps, record=True, steps_after_success=STEPS_AFTER_SUCCESS)
    finally:
        env.close()


def _record(file: h5py.File, task: str, episodes: Iterator[EpisodeResult], n_episodes: int,
            progress: bool) -> list[int]:
    """Write the successful episodes as demos; return their lengths."""
    data = file["data"]
    lengths: list[int] = []
    with tqdm(episodes, total=n_episodes, desc=f"collect {task}", unit="ep", disable=not progress) as bar:
        for attempted, episode in enumerate(bar, start=1):
            if episode.success:
                _check_space(Path(file.filename), episode.demo, len(lengths))
                write_demo(data, f"demo_{len(lengths)}", episode.demo)
                # On disk now: a full disk met later, inside HDF5's own cache flushes, crashes h5py.
                file.flush()
                lengths.append(episode.length)
            bar.set_postfix(success=f"{len(lengths) / attempted:.2f}")
    return lengths


# Room kept free beyond a demo's own bytes, for HDF5's metadata and the masks written at the end.
SPACE_MARGIN = 16 * 2**20


def _check_space(path: Path, demo: Any, n_written: int) -> None:
    """Refuse to write a demo the disk cannot hold: HDF5 meets a full disk with a segmentation fault."""
    arrays = [demo.states, demo.actions, demo.actions_abs, demo.rewards, *demo.obs.values(), *demo.next_obs.values()]
    needed = sum(a.nbytes for a in arrays) + len(demo.model_file) + SPACE_MARGIN
    free = shutil.disk_usage(path.parent).free
    if free < needed:
        raise UditError(f"{path.parent}: no room for demo {n_written} ({free / 2**20:.1f} MiB free, about "
                        f"{needed / 2**20:.1f} MiB needed); free some space and collect again (nothing was kept)")


def collect_once(task: str, n_episodes: int, out: Path, **kwargs: Any) -> bool:
    """:func:`collect` to ``out`` unless it exists, or another process is collecting it: then wait for
    that one. A scripted dataset is the same file whoever collects it, so the runs of a grid that
    start together on one file collect it once: the claim is an exclusive lock on a hidden
    ``.<file>.lock`` beside it (:func:`udit.files.exclusive`), which a killed collector releases.
    Returns whether this process collected the file."""
    check_folder(out, "--data.demo_dir")
    with exclusive(out.with_name(f".{out.name}.lock"), f"waiting for another process collecting {out}"):
        if out.exists():
            return False
        collect(task, n_episodes, out, **kwargs)
        return True


def collect(
    task: str,
    n_episodes: int,
    out: str | Path,
    seed: int = 0,
    max_steps: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    cameras: Sequence[str] | None = None,
    image_size: int = DEFAULT_IMAGE_SIZE,
    n_workers: int = 0,
) -> dict[str, Any]:
    """Run the task's expert on seeds seed.. seed+n_episodes-1 and save the successes to out.

    cameras (e.g. ["agentview", "robot0_eye_in_hand"]) also records upright uint8
    obs/<camera>_image frames of image_size x image_size pixels. max_steps None is the task's budget.
    n_workers >= 1 runs the episodes in that many processes (rendering is most of a camera
    demo's time); the file is the same, demo for demo, as one process writes.
    """
    start = time.perf_counter()
    out = Path(out)
    _check_out(out, overwrite)
    max_steps = step_budget(get_task(task).name, max_steps)
    if n_episodes < 1:
        raise UditError(f"--n_episodes {n_episodes}: must be at least 1")
    if n_workers < 0:
        raise UditError(f"--n_workers {n_workers}: must be 0 (this process) or more")
    env_args = default_env_args(task, cameras=cameras, image_size=image_size)
    if cameras:
        _check_cameras(task, cameras)
    check_folder(out, "--out")
    remove_stale_tmps(out.parent)
    try:
        with atomic_path(out) as tmp:
            with h5py.File(tmp, "w") as file:
                data = file.create_group("data")
                data.attrs["env_args"] = json.dumps(env_args)
                seeds = list(range(seed, seed + n_episodes))
                with contextlib.closing(_episodes(env_args, task, seeds, max_steps, n_workers)) as episodes:
                    lengths = _record(file, task, episodes, n_episodes, progress)
                if not lengths:
                    raise UditError(f"the {task} expert succeeded in none of {n_episodes} episodes")
                data.attrs["total"] = int(sum(lengths))
                write_masks(file, split_masks([f"demo_{i}" for i in range(len(lengths))], seed))
            # Checked again: the file may have appeared while we were collecting.
            _check_out(out, overwrite)
    except OSError as e:
        reason = e.strerror or " ".join(str(e).split())
        raise UditError(f"{out}: cannot be written ({reason}); nothing was kept") from None
    return {
        "path": str(out),
        "n_attempted": n_episodes,
        "n_kept": len(lengths),
        "success_rate": len(lengths) / n_episodes,
        "mean_length": float(np.mean(lengths)),
        "seconds": time.perf_counter() - start,
    }
