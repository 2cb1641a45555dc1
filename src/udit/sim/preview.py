"""Building and picturing robustness conditions: the build check that refuses a condition before
any episode, and the contact sheet a person looks at before trusting a robustness number. They build
environments, so they live above :mod:`udit.sim.env` and :mod:`udit.sim.perturb`, which
:mod:`udit.sim.env` imports to build a perturbed scene."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from udit.errors import UditError
from udit.files import atomic_path
from udit.sim.env import build_env, make_env, render, reset, with_renderer
from udit.sim.perturb import condition_name, parse, perturbed


def check_builds(env_args: dict[str, Any], seed: int, flag: str = "--perturb") -> None:
    """Build env_args' perturbed scene once, without cameras, and reset it at ``seed``: a condition the
    task's model cannot take (no table material, no room) is one line now, not at the first rollout."""
    quiet = {**env_args, "env_kwargs": {**env_args["env_kwargs"], "has_renderer": False,
                                        "has_offscreen_renderer": False, "use_camera_obs": False}}
    env = build_env(quiet, f"{flag} {condition_name(env_args)}")
    try:
        reset(env, seed)
    finally:
        env.close()


def contact_sheet(env_args: dict[str, Any], conditions: Sequence[Sequence[str]], seed: int, size: int = 160,
                  cameras: Sequence[str] | None = None) -> np.ndarray:
    """uint8 [H, W, 3]: a row per condition (the unperturbed scene first), a column per camera, each
    tile the first frame of ``seed`` under that condition, labelled; what a person looks at before
    trusting a robustness number. ``cameras``: default the env's observed ones, else agentview."""
    kwargs = env_args["env_kwargs"]
    observed = kwargs.get("camera_names") if kwargs.get("use_camera_obs") else None
    observed = [observed] if isinstance(observed, str) else observed  # robosuite takes one name as a str
    cameras = list(cameras or observed or ["agentview"])
    rows = [[], *[list(c) for c in conditions if list(c)]]
    tiles = []
    for condition in rows:
        env = make_env(with_renderer(perturbed(env_args, condition)))
        try:
            reset(env, seed)
            tiles.append([render(env, camera, size) for camera in cameras])
        finally:
            env.close()
    label = _label_height(size)
    sheet = np.full((label + len(rows) * (size + label), len(cameras) * size, 3), 255, np.uint8)
    for c, camera in enumerate(cameras):
        _write(sheet, camera, 0, c * size, label)
    for r, (condition, row) in enumerate(zip(rows, tiles, strict=True)):
        top = label + r * (size + label)
        _write(sheet, "+".join(p.spec for p in parse(condition)) or "none (unperturbed)", top, 0, label)
        sheet[top + label: top + label + size] = np.concatenate(row, axis=1)
    return sheet


def _label_height(size: int) -> int:
    return max(14, size // 10)


def _write(sheet: np.ndarray, text: str, top: int, left: int, height: int) -> None:
    """Draw text in black at (top, left) of sheet, in place (Pillow's built-in bitmap font); the
    label strips are white, so it reads on any scene."""
    from PIL import Image, ImageDraw

    strip = Image.fromarray(sheet[top: top + height])
    ImageDraw.Draw(strip).text((left + 3, 1), text, fill=(0, 0, 0))
    sheet[top: top + height] = np.asarray(strip)


def write_contact_sheet(path: Path, env_args: dict[str, Any], seed: int, size: int = 160) -> Path:
    """The contact sheet of env_args' condition, and of each of its parts when it has several, as a
    PNG at path (whose folder exists and where no file is: the caller checked)."""
    import imageio.v3 as iio

    parts = list(env_args.get("perturb") or [])
    rows = [[p] for p in parts] + ([parts] if len(parts) > 1 else [])
    sheet = contact_sheet(perturbed(env_args, None), rows, seed, size)
    try:
        with atomic_path(path) as tmp:
            iio.imwrite(tmp, sheet, extension=".png")
    except OSError as e:
        raise UditError(f"--contact_sheet {path}: cannot be written ({e.strerror or e})") from None
    print(f"contact sheet: {path} ({len(rows) + 1} conditions x {sheet.shape[1] // size} cameras, seed {seed})")
    return path
