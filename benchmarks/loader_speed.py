"""Samples per second of the image data loader alone (no model), in memory and read lazily from HDF5.

Each setting iterates shuffled training batches exactly as ``udit fit`` does; the ratio is against
the first setting (images in memory, no workers), measured in the same run.

    python benchmarks/loader_speed.py --path data/lift_scripted_100_84px.hdf5
    python benchmarks/loader_speed.py --path my_image_data.hdf5 --num_workers 0 2 4 --batch_size 256
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

from udit.training.datamodule import RobomimicDataModule

CAMERA_KEYS = ["agentview_image", "robot0_eye_in_hand_image", "robot0_eef_pos", "robot0_eef_quat",
               "robot0_gripper_qpos"]


def samples_per_second(path: str, obs_keys: list[str], in_memory: bool, num_workers: int, batch_size: int,
                       n_batches: int) -> float:
    dm = RobomimicDataModule(path=path, obs_keys=obs_keys, batch_size=batch_size, num_workers=num_workers,
                             images_in_memory_gb=1e9 if in_memory else 0.0)
    dm.setup("fit")
    batches = iter(dm.train_dataloader())
    next(batches)  # worker start-up and file opening are not throughput
    start, n = time.perf_counter(), 0
    for batch in itertools.islice(itertools.chain(batches, iter(dm.train_dataloader())), n_batches):
        n += len(batch["action"])
    return n / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--path", required=True, help="a robomimic HDF5 file with camera observations")
    p.add_argument("--obs_keys", nargs="+", default=CAMERA_KEYS)
    p.add_argument("--batch_size", type=int, default=64)
    p.add_argument("--num_workers", type=int, nargs="+", default=[0, 2])
    p.add_argument("--n_batches", type=int, default=40)
    a = p.parse_args()

    rows = []
    for in_memory, workers in itertools.product([True, False], a.num_workers):
        rate = samples_per_second(a.path, a.obs_keys, in_memory, workers, a.batch_size, a.n_batches)
        rows.append({"images": "memory" if in_memory else "lazy", "num_workers": workers, "samples_per_s": rate})
    base = rows[0]["samples_per_s"]
    for row in rows:
        row["ratio"] = row["samples_per_s"] / base
        print(f"images {row['images']:<6} workers {row['num_workers']}: {row['samples_per_s']:8.0f} samples/s "
              f"({row['ratio']:.2f}x)")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
