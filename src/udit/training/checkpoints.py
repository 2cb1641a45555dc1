"""Checkpoints: loading a udit checkpoint's policy, and evaluating it (``udit eval``).

A policy loads from any of three sources, none of which can run code:

- a Lightning checkpoint (``.ckpt``), read with ``torch.load(weights_only=True)``;
- an exported folder (``udit export``, :mod:`udit.training.export`): ``config.json`` and safetensors
  files, read with ``json`` and ``safetensors``, never ``torch.load``;
- a Hugging Face Hub id (``owner/name``, optionally ``@revision``): the same folder, downloaded (or
  found in the local cache) with ``huggingface_hub``, its other files never fetched.
"""

from __future__ import annotations

import inspect
import json
import os
import pickle
import pickletools
import re
import warnings
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import safetensors.torch
import torch

from udit.errors import UditError
from udit.policy import DiffusionPolicy, Policy, policy_classes
from udit.sim.collect import check_writable
from udit.sim.env import check_env
from udit.sim.evaluate import Evaluation, check_video_size, evaluate, video_spec, write_video
from udit.sim.perturb import check_applies, check_builds, condition_name, perturbed, write_contact_sheet
from udit.sim.perturb import parse as parse_perturbations

if TYPE_CHECKING:
    import lightning as L


def load_policy(ckpt_path: str | Path, device: str = "cpu") -> Policy:
    """The policy of a udit checkpoint, exported folder or Hub id, of whichever class trained it, in eval
    mode with its EMA weights.

    A checkpoint is read with ``weights_only=True`` (tensors and plain data only: a pickled payload is
    refused, never run), a folder with ``json`` and ``safetensors``; the policy class is looked up among
    udit's policies, never imported by name.
    """
    path = Path(ckpt_path)
    if path.is_dir():
        return _from_folder(path, str(path), device)
    if not path.exists() and hub_id(str(ckpt_path)):
        return _from_folder(download(str(ckpt_path)), str(ckpt_path), device)
    checkpoint = read_checkpoint(path, device)
    policy_class = policy_class_of(path, checkpoint)
    return checked_policy(policy_class, checkpoint["hyper_parameters"], checkpoint["state_dict"], str(path), device)


def checked_policy(policy_class: type[Policy], hparams: dict[str, Any], state: dict[str, torch.Tensor], where: str,
                   device: str) -> Policy:
    """``policy_class`` rebuilt from ``hparams`` and ``state`` (read from ``where``), refused in one line
    when a weight is not finite or the weights do not fit the arguments."""
    # A NaN or inf weight or normaliser range would act as a policy that fails every episode, not as an error.
    broken = next((k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())), None)
    if broken is not None:
        raise UditError(f"{where}: its state_dict['{broken}'] holds NaN or inf; the policy cannot act from it")
    try:
        # The state dict holds the EMA weights: Lightning's WeightAveraging swaps them in when saving.
        policy = policy_class.rebuild(hparams, state)
    except (RuntimeError, TypeError, KeyError, ValueError) as e:
        raise UditError(f"{where}: its weights do not fit a {policy_class.__name__} built from its own "
                        f"hyperparameters ({str(e).splitlines()[0]})") from None
    return policy.to(device).eval()


# ---- exported folders (written by udit.training.export) --------------------------------------------

FORMAT = "udit-policy"  # config.json's "format"; "version" counts changes a reader must know about
FORMAT_VERSION = 1
CONFIG, WEIGHTS, NORMALIZER, CARD = "config.json", "model.safetensors", "normalizer.safetensors", "README.md"
HUB_FILES = [CONFIG, WEIGHTS, NORMALIZER, CARD]  # all a Hub download fetches, whatever else the repo holds


def read_folder(folder: Path, where: str | None = None) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """An exported folder's config.json and its state dict (networks and normaliser), each checked;
    anything else is a one-line error naming the file."""
    where = where or str(folder)
    config_path = folder / CONFIG
    if not config_path.is_file():
        raise UditError(f"{where}: not an exported udit policy (no {CONFIG}); export one with udit export")
    try:
        config = json.loads(config_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UditError(f"{where}/{CONFIG}: not valid JSON ({e})") from None
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise UditError(f"{where}/{CONFIG}: not an exported udit policy (its \"format\" is not {FORMAT!r})")
    version = config.get("version")
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise UditError(f"{where}/{CONFIG}: format version {version!r}; this udit reads versions 1 to "
                        f"{FORMAT_VERSION} (a newer udit exported it: upgrade udit)")
    for key, kind in (("policy_class", str), ("hyper_parameters", dict)):
        if not isinstance(config.get(key), kind):
            raise UditError(f"{where}/{CONFIG}: \"{key}\" must be {_a(kind())}, got {_a(config.get(key))}")
    state: dict[str, torch.Tensor] = {}
    for name in (WEIGHTS, NORMALIZER):
        if not (folder / name).is_file():
            raise UditError(f"{where}: {name} is missing; an exported policy holds {CONFIG}, {WEIGHTS} and "
                            f"{NORMALIZER}")
        try:
            state.update(safetensors.torch.load_file(folder / name, device="cpu"))
        except Exception as e:  # noqa: BLE001 - safetensors raises SafetensorError, OSError or ValueError by damage
            raise UditError(f"{where}/{name}: not a readable safetensors file ({str(e).splitlines()[0]})") from None
    return config, state


def _from_folder(folder: Path, where: str, device: str) -> Policy:
    config, state = read_folder(folder, where)
    known = policy_classes()
    name = config["policy_class"]
    if name not in known:
        raise UditError(f"{where}/{CONFIG}: its policy_class {name!r} is not one of udit's policies "
                        f"({', '.join(sorted(c for c in known if c.count('.') > 1))})")
    return checked_policy(known[name], config["hyper_parameters"], state, where, device)


def hub_id(text: str) -> bool:
    """Whether ``text`` reads as a Hub model id, ``owner/name`` or ``owner/name@revision`` (asked only
    when no such local path exists)."""
    return re.fullmatch(r"[A-Za-z0-9][\w.-]*/[\w.-]+(@[\w./-]+)?", text) is not None and not text.endswith(".ckpt")


def download(repo: str) -> Path:
    """The folder of Hub id ``repo`` (``owner/name[@revision]``): from the local cache when it is there
    (and always with ``HF_HUB_OFFLINE=1``), else from the Hub; only the exported files are fetched."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError

    repo_id, _, revision = repo.partition("@")
    try:
        return Path(snapshot_download(repo_id, revision=revision or None, allow_patterns=HUB_FILES))
    except (HfHubHTTPError, OSError, ValueError) as e:  # offline and not cached, no such repo, no network
        raise UditError(f"{repo}: no such local checkpoint or folder, and not found on the Hub or in its cache "
                        f"({str(e).splitlines()[0]})") from None


def read_checkpoint(path: Path, device: str = "cpu", mmap: bool = False) -> dict[str, Any]:
    """A udit checkpoint's contents, read with ``weights_only=True``; anything else is a one-line error."""
    if not path.is_file():
        raise UditError(f"--ckpt_path {path}: no such checkpoint")
    try:
        with warnings.catch_warnings():
            # torch warns about pickle protocols it did not write; the refusal below says what matters.
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            checkpoint = torch.load(path, map_location=device, weights_only=True, mmap=mmap)
    except Exception as e:  # noqa: BLE001 - on bytes that are no checkpoint the unpickler fails with whatever it meets
        raise UditError(f"{path}: {_unreadable(path, e)}") from None
    if not isinstance(checkpoint, dict) or not {"state_dict", "hyper_parameters"} <= set(checkpoint):
        raise UditError(f"{path}: not a udit checkpoint (no state_dict and hyper_parameters)")
    hparams, state = checkpoint["hyper_parameters"], checkpoint["state_dict"]
    if not isinstance(hparams, dict):
        raise UditError(f"{path}: its hyper_parameters must be a dict of the policy's arguments, "
                        f"got {_a(hparams)}")
    if not isinstance(state, dict):
        raise UditError(f"{path}: its state_dict must be a dict of tensors, got {_a(state)}")
    odd = next((k for k, v in state.items() if not isinstance(v, torch.Tensor)), None)
    if odd is not None:
        raise UditError(f"{path}: its state_dict['{odd}'] must be a tensor, got {_a(state[odd])}")
    return checkpoint


def _a(value: Any) -> str:
    name = type(value).__name__
    return f"{'an' if name[0] in 'aeiouAEIOU' else 'a'} {name}"


def _unreadable(path: Path, e: Exception) -> str:
    """Why torch.load refused ``path``, in words that hold whatever bytes it holds."""
    if isinstance(e, pickle.UnpicklingError) and _archive_or_pickle(path):
        return ("not a udit checkpoint (it holds objects other than tensors and plain data, which udit does not "
                "load; nothing in it was run)")
    if path.stat().st_size == 0:
        return "not a readable checkpoint (the file is empty)"
    lines = str(e).splitlines()
    if isinstance(e, (RuntimeError, OSError, ValueError)) and lines:  # a torn zip archive, an unreadable file
        return f"not a readable checkpoint ({lines[0]})"
    return "not a readable checkpoint (neither a zip archive of torch.save nor a pickle)"


def _archive_or_pickle(path: Path) -> bool:
    """Whether ``path`` is a zip archive or starts with a well-formed pickle (decoded, never run)."""
    if zipfile.is_zipfile(path):
        return True
    try:
        with open(path, "rb") as f:
            for _ in pickletools.genops(f):
                pass
    except Exception:  # noqa: BLE001 - genops fails on garbage with ValueError, IndexError, UnicodeDecodeError...
        return False
    return True


def check_resume(ckpt_path: str | Path, policy: Policy, datamodule: L.LightningDataModule | None = None) -> None:
    """Refuse to resume from a checkpoint whose policy class or model arguments differ from ``policy``'s,
    or whose data (``datamodule``'s state, where the checkpoint holds one) differs.

    Called before anything of the run is written: a resume that would fail (a size mismatch), silently
    keep the checkpoint's values (its optimizer state holds the old ``lr``) or record other data than
    half the run trained on (config.yaml is rewritten) changes nothing.
    """
    path = Path(ckpt_path)
    checkpoint = read_checkpoint(path)  # whole, so a file that is no archive is named as such
    saved_class = policy_class_of(path, checkpoint)
    if saved_class is not type(policy):
        built = type(policy).__name__
        raise UditError(f"--ckpt_path {path}: it holds a {saved_class.__name__}, this config builds "
                        f"{'an' if built[0] in 'AEIOU' else 'a'} {built}; resume with the checkpoint's config or "
                        "start a new run")
    defaults = {k: p.default for cls in reversed(type(policy).__mro__) if issubclass(cls, Policy)
                for k, p in inspect.signature(cls.__init__).parameters.items()}
    differ = _differing(checkpoint["hyper_parameters"], dict(policy.hparams), defaults)
    if differ:
        shown = "; ".join(f"model.{k} {there!r} there, {here!r} here" for k, there, here in differ[:4])
        more = f" and {len(differ) - 4} more" if len(differ) > 4 else ""
        raise UditError(f"--ckpt_path {path}: it was trained with other model arguments ({shown}{more}); resume "
                        "with the same ones, or start a new run without --ckpt_path")
    if datamodule is not None:
        _check_same_data(path, checkpoint, datamodule)


def _check_same_data(path: Path, checkpoint: dict[str, Any], datamodule: L.LightningDataModule) -> None:
    """Refuse a resume whose data record (the datamodule's state) differs from the checkpoint's. Only
    what this run records is compared, a key the checkpoint lacks at its default, so a record that
    gains or loses a key in a later udit still resumes the checkpoints written before."""
    name = type(datamodule).__qualname__
    saved = checkpoint.get(name)
    if saved is None:  # saved before the data was recorded: nothing to compare
        return
    if not isinstance(saved, dict):
        raise UditError(f"--ckpt_path {path}: its '{name}' entry is {type(saved).__name__}, not the data record "
                        "a udit checkpoint holds")
    defaults = {k: p.default for k, p in inspect.signature(type(datamodule).__init__).parameters.items()
                if p.default is not inspect.Parameter.empty}
    given = datamodule.state_dict()
    differ = _differing(saved, given, defaults, keys=[k for k in given if k in saved or k in defaults])
    if differ:
        shown = "; ".join(f"{'data.' if k in defaults else ''}{k} {there!r} there, {here!r} here"
                          for k, there, here in differ)
        raise UditError(f"--ckpt_path {path}: it was trained on other data ({shown}); resume with the same "
                        "data, or start a new run without --ckpt_path")


def _differing(saved: dict[str, Any], given: dict[str, Any], defaults: dict[str, Any] | None = None,
               keys: list[str] | None = None) -> list[tuple[str, Any, Any]]:
    """(key, saved value, given value) for each key (of ``keys``, or of either) whose values differ, an
    absent key at its default."""
    defaults = defaults or {}
    pairs = {k: (_plain(saved.get(k, defaults.get(k))), _plain(given.get(k, defaults.get(k))))
             for k in sorted(set(saved) | set(given) if keys is None else keys)}
    return [(k, there, here) for k, (there, here) in pairs.items() if there != here]


def _plain(value: Any) -> Any:
    """Tuples as lists, so values compare as the YAML they were written as."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def policy_class_of(path: Path, checkpoint: dict[str, Any]) -> type[Policy]:
    """The Policy subclass a checkpoint was saved from, among those this process knows (udit's own and
    any a plugin defined); DiffusionPolicy for checkpoints from before ACT existed."""
    name = checkpoint.get("policy_class") or f"{DiffusionPolicy.__module__}.{DiffusionPolicy.__name__}"
    known = policy_classes()
    if name not in known:
        raise UditError(f"{path}: saved from {name!r}, which is not one of udit's policies "
                        f"({', '.join(sorted(c for c in known if c.count('.') > 1))})")
    return known[name]


def evaluate_checkpoint(
    ckpt_path: str, n_episodes: int, seed: int, max_steps: int | None, n_workers: int, device: str,
    out: str | None, n_videos: int, video_dir: str | None, video_camera: str, video_size: int,
    sampler: str | None = None, num_inference_steps: int | None = None, n_envs: int = 1,
    timestep_spacing: str | None = None, perturb: list[str] | None = None, contact_sheet: str | None = None,
    video_fps: int = 10,
) -> Evaluation | None:
    """``udit eval``: the checkpoint's policy over seeds ``seed .. seed + n_episodes - 1``; prints the
    result and writes it to ``out`` (never over an existing file) in the rollout callback's schema,
    plus the sampling it used. ``sampler``, ``num_inference_steps`` and ``timestep_spacing`` override
    the checkpoint's. ``perturb``: the robustness condition to evaluate under (:mod:`udit.sim.perturb`);
    ``contact_sheet``: a PNG of its first frames, written before the episodes (``n_episodes`` 0: that
    alone, and None is returned)."""
    check_evaluation(n_episodes, seed, n_workers, n_envs, n_videos, video_size, perturb, contact_sheet, out)
    check_device(device)
    policy = load_policy(ckpt_path, device)
    sampling = with_sampling(policy, sampler, num_inference_steps, timestep_spacing)
    if out:
        check_writable(Path(out), "--out")
    env_args = policy.hparams.get("env_args")
    if not env_args:
        raise UditError(f"{ckpt_path}: the checkpoint has no env_args to build its environment")
    ckpt = Path(ckpt_path)
    local = ckpt.exists()  # else a Hub id: its videos and a rescued result go to the working folder
    return evaluate_agent(policy, env_args, str(ckpt_path), ckpt.stem, run_folder(ckpt) if local else Path("."),
                          ckpt.parent if local else Path("."), n_episodes, seed, max_steps, n_workers, out, n_videos,
                          video_dir, video_camera, video_size, n_envs,
                          {"ckpt_path": str(ckpt_path), "checkpoint": file_stamp(ckpt), "seed": seed,
                           "sampling": sampling}, perturb, contact_sheet, video_fps)


def file_stamp(path: Path) -> dict[str, int] | None:
    """Which version of a checkpoint file a result is of (last.ckpt is rewritten as training goes on):
    its size and modification time; None for a folder or a Hub id."""
    if not path.is_file():
        return None
    stat = path.stat()
    return {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def check_evaluation(n_episodes: int, seed: int, n_workers: int, n_envs: int, n_videos: int, video_size: int,
                     perturb: list[str] | None = None, contact_sheet: str | None = None,
                     out: str | None = None) -> None:
    """Refuse ``udit eval`` flags that cannot run, before a policy is loaded or a server asked."""
    parse_perturbations(perturb)
    if contact_sheet is not None:
        if not perturb:
            raise UditError("--contact_sheet shows the --perturb condition beside the unperturbed scene: "
                            "give --perturb too")
        check_writable(Path(contact_sheet), "--contact_sheet")
    if n_episodes < 1 and not (n_episodes == 0 and contact_sheet):
        raise UditError(f"--n_episodes {n_episodes}: must be at least 1 (0 only with --contact_sheet: the "
                        "picture alone)")
    if n_episodes == 0 and (out or n_videos):
        raise UditError(f"{'--out' if out else '--video'}: --n_episodes 0 runs no episode, so there is nothing "
                        f"to {'write' if out else 'film'}")
    if n_workers < 0:
        raise UditError(f"--n_workers {n_workers}: must be 0 (this process) or more")
    if n_envs < 1:
        raise UditError(f"--n_envs {n_envs}: must be at least 1")
    if n_envs > 1 and n_workers > 0:
        raise UditError(f"--n_envs {n_envs} steps its environments in this process: it does not combine with "
                        f"--n_workers {n_workers}; choose one of the two")
    if seed < 0 or seed + n_episodes > 2**64:
        raise UditError(f"--seed {seed}: episode i is seeded with seed + i, which numpy and torch take in "
                        "0..2**64-1 only")
    if n_videos < 0:
        raise UditError(f"--video {n_videos}: must be 0 (no videos) or more")
    check_video_size(video_size, "--video_size")


def evaluate_agent(
    agent: Any, env_args: dict[str, Any], source: str, stem: str, folder: Path, rescue_folder: Path,
    n_episodes: int, seed: int,
    max_steps: int | None, n_workers: int, out: str | None, n_videos: int, video_dir: str | None,
    video_camera: str, video_size: int, n_envs: int = 1, record: dict[str, Any] | None = None,
    perturb: list[str] | None = None, contact_sheet: str | None = None, video_fps: int = 10,
) -> Evaluation | None:
    """The episodes of ``udit eval`` for ``agent`` (a policy, or a client of a served one, named
    ``source``): printed, written to ``out`` (else rescued to ``rescue_folder``) after ``record``, and
    filmed to ``video_dir`` (default ``folder/videos``), files named after ``stem``; the caller has
    checked that ``out`` can be written. ``perturb``: evaluate under that robustness condition, which
    the record names; ``contact_sheet``: first write a PNG of it (and of each of its parts) beside the
    unperturbed scene."""
    out_path = Path(out) if out else None
    cameras = check_env(env_args, f"{source}: its env_args")
    if n_videos > 0 and video_camera not in cameras:
        raise UditError(f"--video_camera: {video_camera!r} is not a camera of the checkpoint's "
                        f"{env_args['env_name']}; choose from {', '.join(cameras)}")
    video = video_spec((), video_camera, video_size, video_fps, env_args, "--video_fps")  # before any file is written
    env_args = perturbed(env_args, perturb)
    check_applies(env_args, source, getattr(agent, "camera_keys", []))
    if perturb:
        check_builds(env_args, seed)
    record = {**(record or {}), "perturb": env_args.get("perturb", [])}
    seeds = [seed + i for i in range(n_episodes)]
    if contact_sheet:
        write_contact_sheet(Path(contact_sheet), env_args, seed)
        if not seeds:
            return None
    video = replace(video, seeds=tuple(seeds[:n_videos]))
    result = evaluate(agent, env_args, seeds, max_steps, n_workers=n_workers, video=video, progress=True,
                      n_envs=n_envs)
    videos = Path(video_dir) if video_dir else folder / "videos"
    sampling = (record or {}).get("sampling")
    sampled = f", {sampling['sampler']} {sampling['num_inference_steps']} steps" if sampling else ""
    condition = f", under {condition_name(env_args)}" if env_args.get("perturb") else ""
    print(f"success rate {result.success_rate:.3f} over {len(result.episodes)} episodes in {result.seconds:.1f} s "
          f"({source}{sampled}{condition})")
    if result.errors:
        print(f"{len(result.errors)} episodes crashed and count as failures: seeds {[e.seed for e in result.errors]}")
    if out_path is not None:
        written = {**(record or {}), **result.to_dict()}
        try:
            write_json(out_path, written)
        except OSError as e:
            # The episodes are done: keep their results beside the checkpoint rather than lose them.
            rescue = rescue_folder / f"{stem}_eval_seed{seed}_n{n_episodes}.json"
            write_json(rescue, written)
            raise UditError(f"--out {out_path}: cannot be written ({e.strerror or e}); "
                            f"the results were saved to {rescue}") from None
    # After the results are kept, so a video that cannot be written loses no episode.
    for e in result.episodes:
        if e.frames is not None:
            print(f"video: {write_video(videos / f'eval_{stem}_seed{e.seed}.mp4', e.frames, video.fps)}")
    return result


def run_folder(ckpt: Path) -> Path:
    """The run directory a checkpoint was saved in (``<run>/checkpoints/x.ckpt``), else its own folder."""
    return ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent


def check_device(device: str) -> None:
    """Refuse a --device this machine does not have (naming those it has) before a checkpoint is read onto it."""
    try:
        torch.empty(0, device=device)
    except Exception:  # noqa: BLE001 - torch raises RuntimeError, ValueError or AssertionError by device kind
        have = ["cpu", *(f"cuda:{i}" for i in range(torch.cuda.device_count()))]
        if torch.backends.mps.is_available():
            have.append("mps")
        raise UditError(f"--device {device}: not a device of this machine (it has {', '.join(have)})") from None


def with_sampling(policy: Policy, sampler: str | None, num_inference_steps: int | None,
                  timestep_spacing: str | None = None) -> dict[str, Any] | None:
    """Set a diffusion policy's sampler, step count and timestep spacing where given, and return what
    it samples with (None for a policy that does not sample); the flags are refused for one that does not."""
    if not isinstance(policy, DiffusionPolicy):
        flags = (("--sampler", sampler), ("--num_inference_steps", num_inference_steps),
                 ("--timestep_spacing", timestep_spacing))
        given = [flag for flag, value in flags if value is not None]
        if given:
            raise UditError(f"{given[0]} does not apply to {type(policy).__name__}, which predicts its action "
                            "chunk in one pass, without sampling")
        return None
    if num_inference_steps is not None and num_inference_steps < 1:
        raise UditError(f"--num_inference_steps {num_inference_steps}: must be at least 1")
    policy.set_sampling(sampler, num_inference_steps, timestep_spacing)
    hp = policy.hparams
    return {"objective": hp.objective, "sampler": hp.sampler, "num_inference_steps": hp.num_inference_steps,
            "timestep_spacing": hp.timestep_spacing or getattr(policy.sampler, "config", {}).get("timestep_spacing")}


def read_json(path: Path) -> Any:
    """A JSON file's content, or None where it is missing, unreadable or not JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON through a temporary file, so a kill never leaves a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)
