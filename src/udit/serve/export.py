"""``udit export``: a checkpoint's policy as a folder anyone can load without trusting a pickle.

    DIR/
      config.json             the format, the policy class and its arguments, how it was trained, its evaluations
      model.safetensors       the EMA weights of every network
      normalizer.safetensors  the normaliser's ranges (env units <-> [-1, 1])
      README.md               the model card

:func:`udit.checkpoints.load_policy` reads the folder (or its Hub copy) with ``json`` and
``safetensors`` only. A Lightning checkpoint also holds the optimiser state, the raw (non-EMA) weights
and the loops' state; none of it acts, so none of it is exported.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import safetensors.torch
import torch
import yaml

from udit.actions import env_action_dim
from udit.checkpoints import (
    CARD,
    CONFIG,
    FORMAT,
    FORMAT_VERSION,
    NORMALIZER,
    WEIGHTS,
    checked_policy,
    load_policy,
    policy_class_of,
    read_checkpoint,
    with_sampling,
)
from udit.errors import UditError
from udit.evaluation import file_stamp, refused_by_an_older_check, run_folder
from udit.files import read_json, sync
from udit.sim.perturb import condition_name
from udit.training.runs import read_rollouts, read_run_config

NORMALIZER_PREFIX = "normalizer."


def export_checkpoint(ckpt_path: str | Path, out: str | Path, evaluations: list[str] | None = None) -> Path:
    """Write ``ckpt_path``'s policy to the new folder ``out`` (never over an existing one) and return it.

    The folder is written beside ``out`` and renamed into place, so a kill leaves no half folder under
    its name; it is loaded back and must act exactly as the checkpoint does before it is kept.
    ``evaluations``: ``udit eval --out`` files of this checkpoint, for the model card.
    """
    ckpt, out = Path(ckpt_path), Path(out)
    if out.exists():
        raise UditError(f"--out {out}: already exists; choose a new folder")
    if not out.parent.is_dir():
        raise UditError(f"--out {out}: its folder {out.parent} does not exist")
    checkpoint = read_checkpoint(ckpt)
    policy_class = policy_class_of(ckpt, checkpoint)
    hparams = {k: v for k, v in checkpoint["hyper_parameters"].items() if not k.startswith("_")}
    state = checkpoint["state_dict"]
    original = checked_policy(policy_class, hparams, state, str(ckpt), "cpu")  # refuses NaN weights and misfits
    config = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "policy_class": f"{policy_class.__module__}.{policy_class.__qualname__}",
        "hyper_parameters": hparams,
        "training": training_record(ckpt, checkpoint),
        "evaluations": evaluation_records(ckpt, checkpoint, evaluations or [], with_sampling(original, None, None)),
        "parameters": original.parameter_counts(),
    }
    # safetensors refuses tensors that share memory or are not contiguous: the saved copies are plain.
    meta = {"format": FORMAT, "version": str(FORMAT_VERSION)}
    weights = {name: safetensors.torch.save({k: v.contiguous().clone() for k, v in state.items()
                                             if k.startswith(NORMALIZER_PREFIX) == (name == NORMALIZER)},
                                            metadata=meta)
               for name in (WEIGHTS, NORMALIZER)}
    # Loading verifies them: a changed byte in the weights (a damaged copy, an edit) is refused, not acted on.
    config["sha256"] = {name: hashlib.sha256(data).hexdigest() for name, data in weights.items()}
    try:
        text = json.dumps(config, indent=2, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise UditError(f"{ckpt}: its hyperparameters are not plain JSON data ({e}); it cannot be exported") from None

    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))  # its own, whatever else is there
    try:
        (tmp / CONFIG).write_text(text + "\n")
        for name, data in weights.items():
            # As bytes written by Python, so the files get the user's usual permissions (save_file makes them 0600).
            (tmp / name).write_bytes(data)
        (tmp / CARD).write_text(model_card(config, out.name))
        _check_round_trip(original, tmp)
        tmp.chmod(0o777 & ~_umask())  # mkdtemp makes it private; the folder is meant to be shared
        for f in [*tmp.iterdir(), tmp]:
            sync(f)  # on the disk before the folder has its name, as atomic_path does for one file
        try:
            os.rename(tmp, out)
        except OSError:
            raise UditError(f"--out {out}: appeared while the export was written (another export?); "
                            "nothing of this one was kept") from None
        sync(out.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _check_round_trip(original: Any, folder: Path) -> None:
    """The folder, loaded as a user would load it, holds exactly the checkpoint's weights and ranges."""
    exported = load_policy(folder, acting="eager")  # as the checkpoint's policy here acts: the same arithmetic
    mine, theirs = original.state_dict(), exported.state_dict()
    differ = [k for k in mine if k not in theirs or not bool((mine[k] == theirs[k]).all())]
    if differ or mine.keys() != theirs.keys():
        raise UditError(f"the exported policy differs from its checkpoint in {differ[:3]}; nothing was written")
    # Equal weights act alike only if the arguments read back from JSON (lists for tuples) build the same
    # policy: one chunk from the same observation and noise must be identical.
    obs = original.zero_window(1)
    a, b = (p.predict_action(obs, torch.Generator().manual_seed(0)) for p in (original, exported))
    if not torch.equal(a, b):
        raise UditError("the exported policy acts differently from its checkpoint; nothing was written")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def training_record(ckpt: Path, checkpoint: dict[str, Any]) -> dict[str, Any]:
    """How the policy was trained, from the checkpoint and the run's config.yaml where it is beside it."""
    record: dict[str, Any] = {"checkpoint": ckpt.name, "step": checkpoint.get("global_step"),
                              "epoch": checkpoint.get("epoch"),
                              "lightning_version": checkpoint.get("pytorch-lightning_version")}
    run = read_run_config(run_folder(ckpt))  # none to read loses the card a paragraph, not the export
    if run is not None:
        data, trainer = run.get("data") or {}, run.get("trainer") or {}
        kept = {k: data.get(k) for k in ("path", "obs_keys", "n_demos", "train_filter", "demo_task", "demo_episodes",
                                        "demo_seed", "demo_cameras", "action_space") if k in data}
        if kept.get("path"):
            kept["path"] = Path(str(kept["path"])).name  # the file's name: a shared card shows no local folders
        record.update({"seed": run.get("seed_everything"), "max_steps": trainer.get("max_steps"), "data": kept})
    return record


def evaluation_records(ckpt: Path, checkpoint: dict[str, Any], files: list[str],
                       sampling: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Every evaluation known to be of this checkpoint's weights, without its per-episode lists: the
    in-training rollout at its step (the last one, should a resumed run have recorded the step twice),
    ``udit grid report``'s cached protocol evaluations of this very file, and the ``udit eval --out``
    files given (each must be of this file as it is now, sampled as the policy samples: ``sampling``).
    Each names the robustness condition it ran under (``none``: the unperturbed scene), so a score in
    the dark is never shown as the policy's score."""
    summary = ("task", "success_rate", "mean_return", "n_episodes", "n_errors", "max_steps")
    found: list[dict[str, Any]] = []
    step, folder = checkpoint.get("global_step"), run_folder(ckpt)
    at_step = [r for r in read_rollouts(folder) if r.get("step") == step]
    if at_step:
        seeds = [e.get("seed") for e in at_step[-1].get("episodes", [])]
        found.append({"kind": "in-training rollout", "step": step, "first_seed": min(seeds, default=None),
                      "condition": "none", **{k: at_step[-1].get(k) for k in summary}})
        for name, under in (at_step[-1].get("conditions") or {}).items():  # --rollout.perturb's, same seeds
            found.append({"kind": "in-training rollout", "step": step, "first_seed": min(seeds, default=None),
                          "condition": name, **{k: under.get(k) for k in summary}})
    stamp = file_stamp(ckpt)
    for cached in sorted((folder / "eval").glob(f"{ckpt.stem}-seed*.json")):
        record = read_json(cached)
        # of this file, not an older one, and not one the grid's report would score again
        if isinstance(record, dict) and record.get("checkpoint") == stamp and not refused_by_an_older_check(record):
            first = cached.stem.removeprefix(f"{ckpt.stem}-seed").split("-")[0]
            found.append({"kind": "udit grid report", "step": step, "first_seed": int(first),
                          "condition": condition_name(record), **{k: record.get(k) for k in summary}})
    for name in files:
        path = Path(name)
        record = read_json(path)
        if not isinstance(record, dict) or "success_rate" not in record:
            raise UditError(f"--evaluation {path}: not a udit eval --out result file")
        named = Path(str(record.get("ckpt_path", "")))
        if not (named.is_file() and named.resolve() == ckpt.resolve()):
            raise UditError(f"--evaluation {path}: evaluates {record.get('ckpt_path')!r}, not {ckpt}")
        if record.get("checkpoint") != stamp:  # last.ckpt is rewritten as training goes on
            raise UditError(f"--evaluation {path}: evaluates an earlier version of {ckpt} (its size and time "
                            "differ from the file's now, or it does not record them); evaluate it again")
        if record.get("sampling") != sampling:
            raise UditError(f"--evaluation {path}: sampled with {record.get('sampling')}, the exported policy "
                            f"samples with {sampling}")
        found.append({"kind": "udit eval", "step": step, "first_seed": record.get("seed"),
                      "condition": condition_name(record), **{k: record.get(k) for k in summary}})
    return found


def model_card(config: dict[str, Any], name: str) -> str:
    """The folder's README.md: what the policy is, what it was trained on, how well it did, how to load it."""
    hp, training = config["hyper_parameters"], config["training"]
    env = (hp.get("env_args") or {}).get("env_name")
    space = hp.get("action_space", "delta")
    width = env_action_dim(space, hp.get("action_dim") or 7)
    hz = hp.get("control_hz")
    data = training.get("data") or {}
    kind = config["policy_class"].rsplit(".", 1)[-1]
    backbone = hp.get("backbone", "act" if kind == "ACTPolicy" else "")
    n_params = config["parameters"]["total"]
    if data.get("path"):
        source = f"the demonstrations in `{data['path']}`"
    elif data:
        source = (f"{data.get('demo_episodes')} scripted {data.get('demo_task')} demonstrations collected by udit "
                  f"(`udit collect`, seed {data.get('demo_seed')})")
    else:
        source = "demonstrations not recorded beside the checkpoint (no run config.yaml was found)"
    demos = f", {data['n_demos']} of them used for training" if data.get("n_demos") else ""
    # The Hub reads the front matter as YAML: a quote, bracket or newline in a name read from the checkpoint
    # stays inside its value (double-quoted and escaped, on one line), never ends it or adds a key or a '---'.
    tags = ["robotics", "diffusion-policy", *(["robosuite", str(env)] if env else []),
            *([str(backbone)] if backbone else [])]
    # A robot's own data (no env_args) names no simulator: its actions are the data's, as stored.
    target = (f"robosuite {' '.join(str(env).split())}" if env
              else f"a robot's own data ({width}-D actions, no simulator)")
    quoted = yaml.safe_dump(tags, default_style='"', default_flow_style=True, allow_unicode=True, width=math.inf)
    lines = [
        "---", "library_name: udit", "pipeline_tag: robotics", f"tags: {quoted.rstrip()}", "---", "",
        f"# {name}", "",
        f"A {kind} ({'backbone ' + backbone + ', ' if backbone else ''}{n_params / 1e6:.2f}M parameters) for "
        f"{target}, exported by udit (`udit export`): EMA weights in "
        f"`{WEIGHTS}`, the normaliser in `{NORMALIZER}`, every argument in `{CONFIG}`.", "",
        "## Training", "",
        f"- data: {source}{demos}; observations {', '.join(data.get('obs_keys') or hp.get('obs_shapes') or [])}",
        f"- chunk: horizon {hp.get('horizon')}, {hp.get('n_obs_steps')} observation steps, "
        f"{hp.get('n_action_steps')} actions executed per chunk; action space {space}, {width}-D actions; "
        f"control rate {f'{hz:g} Hz' if hz else 'not recorded'}",
        f"- steps: {training.get('step')} (epoch {training.get('epoch')}) of max_steps {training.get('max_steps')}, "
        f"seed {training.get('seed')}, lr {hp.get('lr')}",
        f"- source checkpoint: `{training.get('checkpoint')}`", "",
        "## Evaluation", "",
    ]
    evaluations = config["evaluations"]
    if evaluations:
        lines += ["| by | condition | episodes | first seed | steps per episode | success rate |",
                  "|---|---|---|---|---|---|"]
        for e in evaluations:
            rate = e.get("success_rate")
            shown = f"{rate:.3f}" if isinstance(rate, (int, float)) and math.isfinite(rate) else "?"
            lines.append(f"| {e['kind']} | {e.get('condition', 'none')} | {e.get('n_episodes')} | "
                         f"{e.get('first_seed')} | {e.get('max_steps')} | {shown} |")
    else:
        lines.append(f"None recorded with the checkpoint: `udit eval --ckpt_path {name} --n_episodes 50`.")
    lines += [
        "", "## Use", "", "```python", "import udit", "",
        f'policy = udit.load_policy("{name}")  # this folder; from the Hub: "hf://<owner>/<name>"',
        "policy.reset(seed=0)",
        "action = policy.act(obs)  # obs[key]: one step's array, env units", "```", "",
        (f"`udit eval --ckpt_path {name}` runs it in robosuite. " if env else "")
        + "Loading reads JSON and safetensors only.", "",
    ]
    return "\n".join(lines)


def push_to_hub(folder: Path, repo_id: str, private: bool) -> str:
    """Upload an exported folder to the Hub model repo ``repo_id`` (created if new); its URL."""
    from huggingface_hub import HfApi
    try:
        api = HfApi()
        api.create_repo(repo_id, private=private, exist_ok=True)
        commit = api.upload_folder(folder_path=folder, repo_id=repo_id, commit_message=f"udit export {folder.name}")
    except Exception as e:  # noqa: BLE001 - HTTP, proxy, auth and offline errors alike: the folder is complete
        raise UditError(f"--push_to_hub {repo_id}: the upload failed ({str(e).splitlines()[0]}); the exported "
                        f"folder {folder} is complete, push it later with: hf upload {repo_id} {folder}") from None
    return str(getattr(commit, "commit_url", "") or f"https://huggingface.co/{repo_id}")
