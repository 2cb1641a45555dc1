"""What udit loads is what it says it loaded, and what it refuses it leaves as it was: the sha256 of
every file a policy is loaded from is printed and recorded; a user's HDF5 file is self-contained and
its declared shapes are backed by stored data, or it is refused in one line, byte for byte unchanged."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from test_export import POLICIES, fitted, save

from udit.errors import UditError


def test_udit_eval_prints_and_records_the_sha256_of_what_it_loaded(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture) -> None:
    from udit.evaluation import EvalSpec, evaluate_checkpoint
    from udit.policy import DiffusionPolicy
    from udit.serve.export import export_checkpoint
    from udit.sim.env import default_env_args

    policy = fitted(DiffusionPolicy(obs_shapes={"object": [10], "robot0_eef_pos": [3]}, width=16, head_dim=8,
                                    env_args=default_env_args("Lift")))
    ckpt = save(policy, tmp_path / "p.ckpt")
    folder = export_checkpoint(ckpt, tmp_path / "exported")
    for source, files in ((ckpt, [ckpt]), (folder, [folder / n for n in ("config.json", "model.safetensors",
                                                                        "normalizer.safetensors")])):
        digests = {str(f): hashlib.sha256(f.read_bytes()).hexdigest() for f in files}
        out = tmp_path / f"{source.name}.json"
        capsys.readouterr()
        evaluate_checkpoint(str(source), EvalSpec(n_episodes=1, max_steps=2, out=str(out)))
        printed = capsys.readouterr().out.splitlines()
        assert printed[0] == "loaded " + ", ".join(f"{f} (sha256 {d})" for f, d in digests.items())
        assert json.loads(out.read_text())["sha256"] == digests


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def hostile_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Each file a prober made from a valid robomimic file, and what its refusal must say."""
    import shutil

    import h5py
    from robomimic_layout import published_file

    base = published_file(tmp_path / "base.hdf5", "lift", images=False)
    other = published_file(tmp_path / "other.hdf5", "lift", images=False, seed=1)
    notes = tmp_path / "passwd"
    notes.write_text("root:x:0:0:root:/root:/bin/bash\n" * 40)  # stands in for /etc/passwd
    made: dict[str, tuple[Path, str]] = {}

    def variant(name: str, message: str) -> h5py.File:
        path = tmp_path / f"{name}.hdf5"
        shutil.copyfile(base, path)
        made[name] = (path, message)
        return h5py.File(path, "a")

    with variant("sparse", "data/demo_0/actions declares shape [10000000000, 7] but stores 1 of the 10000000 "
                           "chunks it spans (the rest would read as zeros)") as f:
        del f["data/demo_0/actions"]
        d = f["data/demo_0"].create_dataset("actions", shape=(10**10, 7), chunks=(1000, 7), dtype="f8")
        d[:3] = 1.0
    with variant("external_storage", f"data/demo_0/actions keeps its data outside the file (in {notes})") as f:
        del f["data/demo_0/actions"]
        f["data/demo_0"].create_dataset("actions", shape=(24, 7), dtype="f8", external=[(str(notes), 0, 24 * 56)])
    with variant("external_text", f"data/demo_0/actions is an external link to /x in {notes}") as f:
        del f["data/demo_0/actions"]
        f["data/demo_0/actions"] = h5py.ExternalLink(str(notes), "/x")
    with variant("external_hdf5", f"data/demo_1 is an external link to /data/demo_0 in {other}") as f:
        del f["data/demo_1"]
        f["data/demo_1"] = h5py.ExternalLink(str(other), "/data/demo_0")
    with variant("virtual", "data/demo_0/actions is a virtual dataset") as f:
        del f["data/demo_0/actions"]
        layout = h5py.VirtualLayout(shape=(24, 7), dtype="f8")
        layout[:] = h5py.VirtualSource(str(other), "data/demo_0/actions", shape=(24, 7))
        f["data/demo_0"].create_virtual_dataset("actions", layout)
    with variant("dangling_soft", "data/demo_0/obs/object is a soft link to /nowhere, which is not in the file") as f:
        del f["data/demo_0/obs/object"]
        f["data/demo_0/obs/object"] = h5py.SoftLink("/nowhere")
    with variant("bigger_than_memory", "data/demo_0/actions declares shape [24, 100000000000]") as f:
        del f["data/demo_0/actions"]
        f["data/demo_0"].create_dataset("actions", shape=(24, 10**11), dtype="f8", chunks=(1, 1))
    return made


def test_hdf5_files_that_are_not_self_contained_or_declare_unstored_data_are_refused_unchanged(
        tmp_path: Path) -> None:
    """Every place udit opens a user's HDF5 file (udit data info, the data module's layout and demos,
    udit data play) refuses each prober's file in one line naming the file and the dataset, before
    following a link or allocating for a declared shape, and leaves every file byte for byte as it was."""
    from udit.data.info import dataset_info
    from udit.data.robomimic import LOWDIM_KEYS, Demos, read_layout
    from udit.sim.replay import replay

    made = hostile_files(tmp_path)
    readers = {
        "udit data info": dataset_info,
        "layout": lambda p: read_layout(p, LOWDIM_KEYS, "delta"),
        "demos": lambda p: Demos(p, ["object"], ["demo_0", "demo_1"]),
        "udit data play": lambda p: replay(p, 0, tmp_path / f"{p.stem}.mp4"),
    }
    before = {p: sha(p) for p in tmp_path.iterdir()}
    for name, (path, message) in made.items():
        for reader_name, read in readers.items():
            with pytest.raises(UditError) as refused:
                read(path)
            text = str(refused.value)
            assert text.startswith(f"{path}: {message}") and "\n" not in text, (name, reader_name, text)
    assert {p: sha(p) for p in tmp_path.iterdir()} == before


def test_real_files_pass_the_checks_compressed_chunks_included(tmp_path: Path) -> None:
    """The published layout (contiguous) and udit collect's writer (one gzip chunk per camera frame, a
    black frame compressing ~500 to 1) are read as before."""
    import h5py
    import numpy as np
    from robomimic_layout import published_file

    from udit.data.info import dataset_info
    from udit.data.robomimic import Demos, create_obs_dataset

    path = published_file(tmp_path / "image_v15.hdf5", "lift", images=True, size=84)
    with h5py.File(path, "a") as f:
        for demo in ("demo_0", "demo_1"):
            group = f[f"data/{demo}/obs"]
            frames = np.zeros_like(group["agentview_image"][()])
            del group["agentview_image"]
            create_obs_dataset(group, "agentview_image", frames)
            assert group["agentview_image"].id.get_storage_size() * 100 < frames.nbytes  # far below nbytes
    info = dataset_info(path)
    assert info["n_demos"] == 3 and info["obs"]["agentview_image"]["shape"] == [84, 84, 3]
    demos = Demos(path, ["agentview_image", "object"], ["demo_0", "demo_1"])
    assert demos.obs["agentview_image"].shape[1:] == (84, 84, 3)


def test_a_refused_policy_folder_is_left_byte_for_byte_as_it_was(tmp_path: Path) -> None:
    """Each refusal of an exported folder (a changed weight, sizes that do not fit, a garbled hash
    record) reads its files and writes none of them."""
    from test_export import changed_weight

    from udit.checkpoints import load_policy
    from udit.serve.export import export_checkpoint

    folder = export_checkpoint(save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt"), tmp_path / "x")
    config = json.loads((folder / "config.json").read_text())
    edits = {
        "changed weight": changed_weight,
        "width": lambda d: (d / "config.json").write_text(json.dumps(
            {**config, "hyper_parameters": {**config["hyper_parameters"], "width": 4096}})),
        "hash record": lambda d: (d / "config.json").write_text(json.dumps({**config, "sha256": "x"})),
    }
    for name, edit in edits.items():
        copy = tmp_path / name.replace(" ", "_")
        copy.mkdir()
        for f in folder.iterdir():
            (copy / f.name).write_bytes(f.read_bytes())
        edit(copy)
        before = {f.name: sha(f) for f in copy.iterdir()}
        with pytest.raises(UditError):
            load_policy(copy)
        assert {f.name: sha(f) for f in copy.iterdir()} == before, name
