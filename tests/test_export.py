"""Shareable checkpoints: ``udit export`` writes a folder that loads and acts with no pickle, as the
checkpoint does, from disk or from the Hub's cache."""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import safetensors.torch
import torch

from udit.checkpoints import load_policy
from udit.errors import UditError
from udit.policy import ACTPolicy, DiffusionPolicy, Policy
from udit.serve.export import export_checkpoint

OBS = {"object": [10], "robot0_eef_pos": [3]}


def fitted(policy: Policy) -> Policy:
    """A policy whose normaliser holds ranges, as training leaves it (distinct per dimension)."""
    dims = {k: r.scale.numel() for k, r in policy.normalizer.ranges.items()}
    policy.normalizer.fit({k: {"min": -torch.arange(1.0, d + 1), "max": torch.arange(1.0, d + 1) * 2}
                           for k, d in dims.items()})
    return policy


def save(policy: Policy, path: Path, **extra: Any) -> Path:
    """The parts of a Lightning checkpoint that load_policy reads, plus optimiser-like bulk it must not export."""
    torch.save({"state_dict": policy.state_dict(), "hyper_parameters": dict(policy.hparams), "global_step": 7,
                "epoch": 3, "policy_class": f"{type(policy).__module__}.{type(policy).__qualname__}",
                "optimizer_states": [{"state": {0: torch.randn(1000)}}], **extra}, path)
    return path


POLICIES = {
    "udit": lambda: DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8),
    "unet": lambda: DiffusionPolicy(obs_shapes=OBS, backbone="unet", width=16),
    "flow": lambda: DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, objective="flow", sampler="euler"),
    "act": lambda: ACTPolicy(obs_shapes=OBS, width=32, n_heads=2, ff_dim=64, enc_layers=1, dec_layers=1),
    "act_ensemble": lambda: ACTPolicy(obs_shapes=OBS, width=32, n_heads=2, ff_dim=64, enc_layers=1, dec_layers=1,
                                      n_action_steps=1, temporal_ensemble=0.01),
    "image": lambda: DiffusionPolicy(obs_shapes={"agentview_image": [32, 32, 3], "robot0_eef_pos": [3]},
                                     obs_encoder="small_cnn", obs_encoder_kwargs={"crop": 28}, width=16, head_dim=8),
}


def observations(policy: Policy, n: int, seed: int) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    shapes = policy.hparams.obs_shapes
    return [{k: (rng.integers(0, 255, s, dtype=np.uint8) if len(s) == 3 else rng.normal(size=s).astype(np.float32))
             for k, s in shapes.items()} for _ in range(n)]


def episode(policy: Policy, obs: list[dict[str, np.ndarray]], seed: int) -> np.ndarray:
    policy.reset(seed=seed)
    return np.stack([policy.act(o) for o in obs])


@pytest.mark.parametrize("kind", list(POLICIES))
def test_an_exported_folder_acts_as_its_checkpoint_and_never_calls_torch_load(
        kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    ckpt = save(fitted(POLICIES[kind]()), tmp_path / "p.ckpt")
    folder = export_checkpoint(ckpt, tmp_path / "exported")
    from_ckpt = load_policy(ckpt)

    def no_torch_load(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("torch.load was called on an exported folder")

    monkeypatch.setattr(torch, "load", no_torch_load)
    from_folder = load_policy(folder)
    assert type(from_folder) is type(from_ckpt) and not from_folder.training
    # Twenty steps of one episode: several chunks (and ACT's ensemble), the same noise from the same seed.
    obs = observations(from_ckpt, 20, seed=1)
    np.testing.assert_array_equal(episode(from_folder, obs, seed=5), episode(from_ckpt, obs, seed=5))
    assert not np.array_equal(episode(from_folder, obs, seed=6), episode(from_folder, obs, seed=5)) or kind.startswith(
        "act"), "another seed samples other noise (ACT does not sample)"


def test_the_folder_holds_the_policy_and_nothing_else_of_the_checkpoint(tmp_path: Path) -> None:
    policy = fitted(POLICIES["udit"]())
    ckpt = save(policy, tmp_path / "p.ckpt")
    folder = export_checkpoint(ckpt, tmp_path / "exported")
    assert sorted(p.name for p in folder.iterdir()) == [
        "README.md", "config.json", "model.safetensors", "normalizer.safetensors"]
    config = json.loads((folder / "config.json").read_text())
    assert config["format"] == "udit-policy" and config["version"] == 1
    assert config["policy_class"] == "udit.policy.DiffusionPolicy"
    assert config["hyper_parameters"]["width"] == 16 and config["hyper_parameters"]["obs_shapes"] == OBS
    assert config["training"]["step"] == 7 and config["training"]["epoch"] == 3
    networks = safetensors.torch.load_file(folder / "model.safetensors")
    ranges = safetensors.torch.load_file(folder / "normalizer.safetensors")
    state = policy.state_dict()
    assert set(networks) | set(ranges) == set(state) and not set(networks) & set(ranges)
    assert all(k.startswith("normalizer.") for k in ranges) and "normalizer.fitted" in ranges
    assert all(torch.equal(state[k], v) for k, v in {**networks, **ranges}.items())
    assert config["parameters"]["total"] == sum(p.numel() for p in policy.parameters())
    # The optimiser state stays behind, and the files are as readable as any other the user writes.
    umask = os.umask(0)
    os.umask(umask)
    for f in folder.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~umask, f.name
    assert (folder / "model.safetensors").stat().st_size < ckpt.stat().st_size


def test_the_model_card_names_the_data_steps_and_evaluations_of_a_real_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    ckpt = save(fitted(POLICIES["udit"]()), run / "checkpoints" / "last.ckpt")
    (run / "config.yaml").write_text("seed_everything: 3\ntrainer:\n  max_steps: 7\ndata:\n  path: null\n"
                                     "  n_demos: 10\n  demo_task: Lift\n  demo_episodes: 100\n  demo_seed: 0\n"
                                     "  obs_keys: [object, robot0_eef_pos]\n")
    episodes = [{"seed": 100000 + i, "success": i < 3} for i in range(4)]
    (run / "rollouts.jsonl").write_text(
        json.dumps({"step": 4, "success_rate": 0.25, "n_episodes": 4, "episodes": episodes}) + "\n"
        + json.dumps({"step": 7, "success_rate": 0.75, "n_episodes": 4, "task": "Lift", "episodes": episodes}) + "\n")
    stamp = {"size": ckpt.stat().st_size, "mtime_ns": ckpt.stat().st_mtime_ns}
    (run / "eval").mkdir()
    (run / "eval" / "last-seed200000-n50-stepsNone.json").write_text(
        json.dumps({"checkpoint": stamp, "step": 7, "success_rate": 0.62, "n_episodes": 50, "max_steps": 400}))
    (run / "eval" / "last-seed200000-n50-stepsNone-lighting=dark.json").write_text(  # a robustness condition
        json.dumps({"checkpoint": stamp, "step": 7, "success_rate": 0.2, "n_episodes": 50, "max_steps": 400,
                    "perturb": ["lighting=dark"]}))
    (run / "eval" / "last-seed300000-n50-stepsNone.json").write_text(  # of an older last.ckpt: left out
        json.dumps({"checkpoint": {**stamp, "size": 1}, "step": 5, "success_rate": 0.1, "n_episodes": 50}))
    refused = {"seed": 400000, "success": False, "error": "the policy refused to act at step 9: observation ..."}
    (run / "eval" / "last-seed400000-n50-stepsNone.json").write_text(  # refused under an older check: left out
        json.dumps({"checkpoint": stamp, "step": 7, "success_rate": 0.3, "n_episodes": 50, "episodes": [refused]}))
    sampling = {"objective": "epsilon", "sampler": "ddim", "num_inference_steps": 10, "timestep_spacing": "leading"}
    mine = tmp_path / "eval.json"
    mine.write_text(json.dumps({"ckpt_path": str(ckpt), "checkpoint": stamp, "seed": 500, "sampling": sampling,
                                "success_rate": 0.9, "n_episodes": 10, "max_steps": 400}))
    # Of an earlier last.ckpt, or sampled otherwise than the exported policy samples: refused, naming why.
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({**json.loads(mine.read_text()), "checkpoint": {**stamp, "mtime_ns": 1}}))
    with pytest.raises(UditError, match=r"^--evaluation .*earlier.json: evaluates an earlier version of .*last.ckpt"):
        export_checkpoint(ckpt, tmp_path / "refused", [str(earlier)])
    fewer = tmp_path / "fewer.json"
    fewer.write_text(json.dumps({**json.loads(mine.read_text()), "sampling": {**sampling, "num_inference_steps": 2}}))
    with pytest.raises(UditError, match=r"^--evaluation .*fewer.json: sampled with .*'num_inference_steps': 2"):
        export_checkpoint(ckpt, tmp_path / "refused", [str(fewer)])
    assert not (tmp_path / "refused").exists()
    folder = export_checkpoint(ckpt, tmp_path / "lift_udit", [str(mine)])
    config = json.loads((folder / "config.json").read_text())
    assert config["training"]["seed"] == 3 and config["training"]["data"]["n_demos"] == 10
    assert [(e["kind"], e["condition"], e["first_seed"], e["success_rate"]) for e in config["evaluations"]] == [
        ("in-training rollout", "none", 100000, 0.75), ("udit grid report", "lighting=dark", 200000, 0.2),
        ("udit grid report", "none", 200000, 0.62), ("udit eval", "none", 500, 0.9)]
    card = (folder / "README.md").read_text()
    assert card.startswith("---\nlibrary_name: udit\n")
    assert "100 scripted Lift demonstrations collected by udit (`udit collect`, seed 0), 10 of them" in card
    assert "steps: 7 (epoch 3) of max_steps 7, seed 3" in card
    assert "| udit grid report | none | 50 | 200000 | 400 | 0.620 |" in card
    assert "| udit grid report | lighting=dark | 50 | 200000 | 400 | 0.200 |" in card
    assert "| udit eval | none | 10 | 500 | 400 | 0.900 |" in card
    assert 'udit.load_policy("lift_udit")' in card


def test_an_export_that_cannot_be_made_writes_nothing(tmp_path: Path) -> None:
    policy = fitted(POLICIES["udit"]())
    ckpt = save(policy, tmp_path / "p.ckpt")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "mine.txt").write_text("keep")
    with pytest.raises(UditError, match=r"^--out .*taken: already exists; choose a new folder$"):
        export_checkpoint(ckpt, tmp_path / "taken")
    assert (tmp_path / "taken" / "mine.txt").read_text() == "keep"
    with pytest.raises(UditError, match=r"--out .*: its folder .*nowhere does not exist"):
        export_checkpoint(ckpt, tmp_path / "nowhere" / "x")
    state = policy.state_dict()
    state["noise_net.head.weight"][0, 0] = float("nan")
    nan = tmp_path / "nan.ckpt"
    torch.save({"state_dict": state, "hyper_parameters": dict(policy.hparams)}, nan)
    with pytest.raises(UditError, match=r"nan.ckpt: its state_dict\['noise_net.head.weight'\] holds NaN or inf"):
        export_checkpoint(nan, tmp_path / "out")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"ckpt_path": str(nan), "success_rate": 1.0}))
    with pytest.raises(UditError, match=r"^--evaluation .*other.json: evaluates .*nan.ckpt.*, not .*p.ckpt$"):
        export_checkpoint(ckpt, tmp_path / "out", [str(other)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nan.ckpt", "other.json", "p.ckpt", "taken"]


def changed_weight(folder: Path) -> None:
    """One finite weight of model.safetensors changed in its lowest mantissa bit: a damaged or edited
    copy that loads and acts, slightly otherwise, unless its bytes are checked."""
    data = bytearray((folder / "model.safetensors").read_bytes())
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + size])
    name = next(k for k, v in header.items() if k != "__metadata__" and v["dtype"] == "F32")
    data[8 + size + header[name]["data_offsets"][0]] ^= 0x01
    (folder / "model.safetensors").write_bytes(bytes(data))
    assert torch.isfinite(safetensors.torch.load_file(folder / "model.safetensors")[name]).all()


def test_an_export_records_the_sha256_of_its_weights_and_loading_checks_them(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import hashlib

    folder = export_checkpoint(save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt"), tmp_path / "x")
    config = json.loads((folder / "config.json").read_text())
    digest = {name: hashlib.sha256((folder / name).read_bytes()).hexdigest()
              for name in ("config.json", "model.safetensors", "normalizer.safetensors")}
    assert config["sha256"] == {k: v for k, v in digest.items() if k != "config.json"}
    assert load_policy(folder).loaded_files == {f"{folder}/{name}": d for name, d in digest.items()}
    changed_weight(folder)
    with pytest.raises(UditError, match=rf"^{folder}/model.safetensors: its sha256 is [0-9a-f]{{64}}, config.json "
                                        rf"records {digest['model.safetensors']}: the file changed after udit export"):
        load_policy(folder)
    # An export from before hashes were recorded loads, with a one-line note saying it is unverified.
    (folder / "config.json").write_text(json.dumps({k: v for k, v in config.items() if k != "sha256"}))
    capsys.readouterr()
    assert isinstance(load_policy(folder), DiffusionPolicy)
    note = capsys.readouterr().err
    assert note.startswith(f"udit: note: {folder}/config.json records no sha256 of model.safetensors and "
                           "normalizer.safetensors (exported by an older udit): they are loaded unverified")
    assert note.count("\n") == 1


def test_a_checkpoint_loads_with_its_sha256(tmp_path: Path) -> None:
    import hashlib

    ckpt = save(fitted(POLICIES["act"]()), tmp_path / "p.ckpt")
    assert load_policy(ckpt).loaded_files == {str(ckpt): hashlib.sha256(ckpt.read_bytes()).hexdigest()}


def test_sizes_in_a_config_are_checked_against_the_weights_before_anything_is_allocated(tmp_path: Path) -> None:
    """width 65536 would build a 17 GB network before load_state_dict compared it with the weights: under
    a 2 GiB address-space limit the load is still the one-line refusal naming the key."""
    import subprocess
    import sys

    folder = export_checkpoint(save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt"), tmp_path / "x")
    config = json.loads((folder / "config.json").read_text())
    config["hyper_parameters"]["width"] = 65536
    (folder / "config.json").write_text(json.dumps(config))
    script = f"""
import re, resource
from udit.checkpoints import load_policy
from udit.errors import UditError
used = int(re.search(r"VmSize:\\s+(\\d+) kB", open("/proc/self/status").read())[1]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (used + 2 * 2**30, resource.RLIM_INFINITY))
try:
    load_policy({str(folder)!r})
except UditError as e:
    print(e)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.count("\n") == 1, done.stderr[-2000:]
    assert done.stdout.startswith(f"{folder}: its weights do not fit a DiffusionPolicy built from its own "
                                  "hyperparameters (state_dict['"), done.stdout
    assert "from the hyperparameters, which set width 65536); checked before any of it was allocated" in done.stdout


def test_the_model_card_front_matter_holds_any_name_as_one_value(tmp_path: Path) -> None:
    """A newline, quote or '---' in the checkpoint's env_name must not end the Hub's YAML front matter
    or add keys to it."""
    import yaml

    from udit.serve.export import model_card

    folder = export_checkpoint(save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt"), tmp_path / "x")
    config = json.loads((folder / "config.json").read_text())
    hostile = 'Lift"]\n---\nlicense: evil\npipeline_tag: "x'
    config["hyper_parameters"]["env_args"] = {"env_name": hostile}
    card = model_card(config, "x")
    assert card.startswith("---\n") and card.count("\n---\n") == 1  # the front matter's end, and no other
    front = yaml.safe_load(card.split("\n---\n")[0].removeprefix("---\n"))
    assert front == {"library_name": "udit", "pipeline_tag": "robotics",
                     "tags": ["robotics", "diffusion-policy", "robosuite", hostile, "udit"]}


def test_a_damaged_folder_is_a_one_line_error_naming_the_file(tmp_path: Path) -> None:
    folder = export_checkpoint(save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt"), tmp_path / "x")
    config = json.loads((folder / "config.json").read_text())

    def broken(edit: Any) -> Path:
        copy = tmp_path / f"copy{len(list(tmp_path.iterdir()))}"
        copy.mkdir()
        for f in folder.iterdir():
            (copy / f.name).write_bytes(f.read_bytes())
        edit(copy)
        return copy

    cases = {
        "not valid JSON": lambda d: (d / "config.json").write_text("{"),
        "its \"format\" is not 'udit-policy'": lambda d: (d / "config.json").write_text(json.dumps({"a": 1})),
        "format version 99; this udit reads versions 1 to 1": lambda d: (d / "config.json").write_text(
            json.dumps({**config, "version": 99})),
        "its policy_class 'os.system' is not one of udit's policies": lambda d: (d / "config.json").write_text(
            json.dumps({**config, "policy_class": "os.system"})),
        "normalizer.safetensors is missing": lambda d: (d / "normalizer.safetensors").unlink(),
        "model.safetensors: not a readable safetensors file": lambda d: (  # an older export: no hashes to check
            (d / "model.safetensors").write_bytes(b"\x80\x04garbage"),
            (d / "config.json").write_text(json.dumps({k: v for k, v in config.items() if k != "sha256"}))),
        "model.safetensors: its sha256 is ": changed_weight,
        "config.json: \"sha256\" must map model.safetensors and normalizer.safetensors": lambda d: (
            d / "config.json").write_text(json.dumps({**config, "sha256": {"model.safetensors": "abc"}})),
        "its weights do not fit a DiffusionPolicy": lambda d: (d / "config.json").write_text(
            json.dumps({**config, "hyper_parameters": {**config["hyper_parameters"], "width": 32}})),
        "not an exported udit policy (no config.json)": lambda d: (d / "config.json").unlink(),
    }
    for message, edit in cases.items():
        with pytest.raises(UditError) as e:
            load_policy(broken(edit))
        assert message in str(e.value) and "\n" not in str(e.value), str(e.value)


def hub_cache(cache: Path, repo: str, folder: Path, revision: str = "main") -> None:
    """``folder`` as huggingface_hub keeps a downloaded snapshot of model repo ``repo``."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    root = cache / f"models--{repo.replace('/', '--')}"
    (root / "refs").mkdir(parents=True)
    (root / "refs" / revision).write_text(commit)
    (root / "snapshots" / commit).mkdir(parents=True)
    for f in folder.iterdir():
        (root / "snapshots" / commit / f.name).write_bytes(f.read_bytes())


def test_a_hub_id_loads_the_same_policy_from_the_hub_cache_offline(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import huggingface_hub.constants

    ckpt = save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt")
    folder = export_checkpoint(ckpt, tmp_path / "exported")
    cache = tmp_path / "hub"
    hub_cache(cache, "someone/lift-udit", folder)
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.chdir(tmp_path)
    obs = observations(load_policy(ckpt), 9, seed=2)
    np.testing.assert_array_equal(episode(load_policy("hf://someone/lift-udit"), obs, 3),
                                  episode(load_policy(ckpt), obs, 3))
    for missing in ("hf://someone/other", "hf://someone/lift-udit@v2"):
        with pytest.raises(UditError, match=rf"^{missing}: not found on the Hub or in its cache \(.*\)$"):
            load_policy(missing)
    # Without the prefix, a name is a path: a missing one (a typo, a dangling link) is never looked up.
    for path in ("someone/lift-udit", "runs/nonexistent", "lift.ckpt"):
        hint = f" (a Hub model is named hf://{path})" if path != "lift.ckpt" else ""
        with pytest.raises(UditError, match=rf"^{re.escape(path)}: no such checkpoint or folder{re.escape(hint)}$"):
            load_policy(path)
    (tmp_path / "dangling").symlink_to(tmp_path / "gone.ckpt")
    with pytest.raises(UditError, match=r"dangling: no such checkpoint or folder$"):
        load_policy(tmp_path / "dangling")
    with pytest.raises(UditError, match=r"^hf://nope: a Hub model is named hf://owner/name"):
        load_policy("hf://nope")


def test_udit_export_on_the_command_line(tmp_path: Path, udit_here: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    ckpt = save(fitted(POLICIES["udit"]()), tmp_path / "p.ckpt")
    done = udit_here("export", "--ckpt_path", str(ckpt), "--out", "mine", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"exported {ckpt} -> mine (model.safetensors ")
    assert isinstance(load_policy(tmp_path / "mine"), DiffusionPolicy)
    done = udit_here("export", "--ckpt_path", str(ckpt), "--out", "mine", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr == "udit: error: --out mine: already exists; choose a new folder\n"
    done = udit_here("export", "--ckpt_path", str(ckpt), "--out", "x", "--private", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "--private applies to the Hub repo" in done.stderr
    # Offline, the push fails in one line that says the folder is complete, and the folder stays.
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    done = udit_here("export", "--ckpt_path", str(ckpt), "--out", "pushed", "--push_to_hub", "me/lift", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith("udit: error: --push_to_hub me/lift: the upload failed (")
    assert "the exported folder pushed is complete, push it later with: hf upload me/lift pushed" in done.stderr
    assert isinstance(load_policy(tmp_path / "pushed"), DiffusionPolicy)


@pytest.mark.slow
def test_udit_eval_of_an_exported_run_gives_the_checkpoints_episodes(lift_hdf5: Path, tmp_path: Path,
                                                                       udit_here: Any) -> None:
    from udit.training.cli import UditCLI

    runs = tmp_path / "runs"
    # Two sampling steps: each eval below traces its frozen graph, which unrolls every sampling step.
    UditCLI(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(runs), "--model.width", "16",
             "--model.head_dim", "8", "--model.num_inference_steps", "2", "--data.batch_size", "32",
             "--trainer.max_steps", "4",
             "--rollout.n_episodes", "1", "--rollout.max_steps", "8", "--rollout.n_videos", "0",
             "--wandb.mode", "disabled", "--trainer.enable_progress_bar", "false",
             "--trainer.enable_model_summary", "false"])
    ckpt = runs / "version_0" / "checkpoints" / "last.ckpt"
    done = udit_here("export", "--ckpt_path", str(ckpt), "--out", "lift", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    card = (tmp_path / "lift" / "README.md").read_text()
    assert "steps: 4 (epoch" in card and f"the demonstrations in `{lift_hdf5.name}`" in card
    assert "| in-training rollout | none | 1 | 100000 |" in card
    results = {}
    for source in (str(ckpt), "lift"):
        out = tmp_path / f"{Path(source).stem}.json"
        done = udit_here("eval", "--ckpt_path", source, "--n_episodes", "3", "--max_steps", "30", "--out", str(out),
                         cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        results[source] = json.loads(out.read_text())["episodes"]
    strip = [[{k: e[k] for k in ("seed", "success", "return", "length")} for e in r] for r in results.values()]
    assert strip[0] == strip[1]
