"""Writes tests/data/lerobot_arm: a small LeRobot v3.0 dataset made by LeRobot's own writer
(LeRobotDataset.create, add_frame, save_episode), for udit's tests of what it reads. Not run by CI.

udit does not depend on lerobot (its pins conflict with udit's torch), so this runs in a throwaway
venv that reuses udit's packages and adds lerobot's light dependencies:

    /work/main/.venv/bin/python -m venv /tmp/lrvenv
    echo "$(/work/main/.venv/bin/python -c 'import site; print(site.getsitepackages()[0])')" \
        > /tmp/lrvenv/lib/python3.11/site-packages/udit_base.pth
    /tmp/lrvenv/bin/pip install lerobot==0.4.4 --no-deps
    /tmp/lrvenv/bin/pip install "datasets>=4,<5" pandas jsonlines draccus==0.10.0 deepdiff einops \
        "huggingface_hub<0.36" "av>=15,<16" "accelerate>=1.10,<2"
    /tmp/lrvenv/bin/python tests/data/make_lerobot_fixture.py

What it holds: three episodes (24, 28 and 30 frames at 10 fps) of a made-up 6-joint arm whose
state drifts toward a per-episode goal; the action is the next joint target (6 wide), and one
64 x 64 camera (``observation.images.front``, AV1 video as LeRobot encodes by default) sees a square
whose place and colour follow the state, so frames differ from step to step.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "lerobot_arm"
SIZE, FPS, JOINTS = 64, 10, 6
LENGTHS = (24, 28, 30)
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (JOINTS,), "names": [f"joint{i}" for i in range(JOINTS)]},
    "observation.images.front": {"dtype": "video", "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
    "action": {"dtype": "float32", "shape": (JOINTS,), "names": [f"joint{i}" for i in range(JOINTS)]},
}


def frame(state: np.ndarray) -> np.ndarray:
    """A grey scene with a square placed by the first two joints and coloured by the next three."""
    image = np.full((SIZE, SIZE, 3), 60, dtype=np.uint8)
    row, col = (np.clip((state[:2] + 1) / 2, 0, 1) * (SIZE - 16)).astype(int)
    image[row:row + 16, col:col + 16] = (np.clip((state[2:5] + 1) / 2, 0, 1) * 255).astype(np.uint8)
    return image


def main() -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # here: udit's tests import frame() without lerobot

    if OUT.exists():
        shutil.rmtree(OUT)
    dataset = LeRobotDataset.create("udit/lerobot_arm", fps=FPS, features=FEATURES, root=OUT, robot_type="toy_arm",
                                    use_videos=True)
    rng = np.random.default_rng(0)
    for length in LENGTHS:
        state = rng.uniform(-0.8, 0.8, JOINTS).astype(np.float32)
        goal = rng.uniform(-0.8, 0.8, JOINTS).astype(np.float32)
        for _ in range(length):
            target = (state + 0.15 * (goal - state)).astype(np.float32)
            dataset.add_frame({"observation.state": state, "observation.images.front": frame(state),
                               "action": target, "task": "move the square to its goal"})
            state = (target + rng.normal(0, 0.005, JOINTS)).astype(np.float32)
        dataset.save_episode()
    dataset.finalize()
    size = sum(p.stat().st_size for p in OUT.rglob("*") if p.is_file())
    print(f"wrote {OUT}: {len(LENGTHS)} episodes, {sum(LENGTHS)} frames, {size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
