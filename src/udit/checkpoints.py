"""Checkpoints: loading a udit checkpoint's policy, and setting how it samples.

A policy loads from any of three sources, none of which can run code:

- a Lightning checkpoint (``.ckpt``), read with ``torch.load(weights_only=True)``;
- an exported folder (``udit export``, :mod:`udit.serve.export`): ``config.json`` and safetensors
  files, read with ``json`` and ``safetensors``, never ``torch.load``;
- a Hugging Face Hub model, named ``hf://owner/name`` (optionally ``@revision``): the same folder,
  downloaded (or found in the local cache) with ``huggingface_hub``, its other files never fetched.
  Only that prefix goes to the Hub: a path that does not exist is an error, not a Hub id.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import pickletools
import re
import sys
import warnings
import zipfile
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

from udit.errors import UditError
from udit.files import sha256
from udit.policy import DiffusionPolicy, Policy, policy_classes


def load_policy(ckpt_path: str | Path, device: str = "cpu", acting: str = "frozen") -> Policy:
    """The policy of a udit checkpoint, exported folder or Hub model (``hf://owner/name[@revision]``),
    of whichever class trained it, in eval mode with its EMA weights, acting ``frozen`` (its chunks
    from one ONNX Runtime graph of these weights, :meth:`udit.policy.Policy.set_acting`) or ``eager``.
    A path that does not exist is an error, never a Hub lookup.

    A checkpoint is read with ``weights_only=True`` (tensors and plain data only: a pickled payload is
    refused, never run), a folder with ``json`` and ``safetensors``; the policy class is looked up among
    udit's policies, never imported by name.
    """
    return _load(ckpt_path, device).set_acting(acting)


def _load(ckpt_path: str | Path, device: str) -> Policy:
    text = str(ckpt_path)
    if text.startswith(HUB_PREFIX):  # the Hub only when asked for by name: never for a path that is missing
        repo = text.removeprefix(HUB_PREFIX)
        if not hub_id(repo):
            raise UditError(f"{text}: a Hub model is named {HUB_PREFIX}owner/name or {HUB_PREFIX}owner/name@revision")
        return _from_folder(download(repo), text, device)
    path = Path(ckpt_path)
    if path.is_dir():
        return _from_folder(path, str(path), device)
    if not path.exists():
        # A typo or a dangling link is not a Hub id: a squatted name would load a stranger's policy.
        hint = f" (a Hub model is named {HUB_PREFIX}{text})" if hub_id(text) else ""
        raise UditError(f"{text}: no such checkpoint or folder{hint}")
    digest = sha256(path)  # before the read: a file replaced while loading then fails the round trip, not silently
    checkpoint = read_checkpoint(path, device)
    policy_class = policy_class_of(path, checkpoint)
    policy = checked_policy(policy_class, checkpoint["hyper_parameters"], checkpoint["state_dict"], str(path), device)
    policy.loaded_files = {str(path): digest}
    return policy


def loaded_line(policy: Policy) -> str:
    """The one line ``udit eval`` and ``udit serve`` print of what they loaded: each file and its sha256,
    so a result or a robot's log says which bytes acted (a Hub model's revision can move, a last.ckpt
    is rewritten as training goes on)."""
    files = getattr(policy, "loaded_files", {})
    return "loaded " + ", ".join(f"{name} (sha256 {digest})" for name, digest in files.items())


def checked_policy(policy_class: type[Policy], hparams: dict[str, Any], state: dict[str, torch.Tensor], where: str,
                   device: str) -> Policy:
    """``policy_class`` rebuilt from ``hparams`` and ``state`` (read from ``where``), refused in one line
    when a weight is not finite or the weights do not fit the arguments."""
    # A NaN or inf weight or normaliser range would act as a policy that fails every episode, not as an error.
    broken = next((k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())), None)
    if broken is not None:
        raise UditError(f"{where}: its state_dict['{broken}'] holds NaN or inf; the policy cannot act from it")
    _check_sizes(policy_class, hparams, state, where)
    try:
        # The state dict holds the EMA weights: Lightning's WeightAveraging swaps them in when saving.
        policy = policy_class.rebuild(hparams, state)
    except (RuntimeError, TypeError, KeyError, ValueError) as e:
        raise UditError(f"{where}: its weights do not fit a {policy_class.__name__} built from its own "
                        f"hyperparameters ({_first_reason(e)})") from None
    return policy.to(device).eval()


def _check_sizes(policy_class: type[Policy], hparams: dict[str, Any], state: dict[str, torch.Tensor],
                 where: str) -> None:
    """Refuse hyperparameters whose networks do not have the weights' shapes before any is allocated:
    built on torch's meta device (shapes, no memory), a config.json with width 65536 asks for
    [65536, ...] tensors of 17 GB that the real build would fill before finding the mismatch."""
    try:
        with torch.device("meta"), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*copying from a non-meta parameter")  # the point
            policy_class.rebuild(hparams, state)
    except RuntimeError as e:
        mismatch = re.search(r"size mismatch for (\S+): copying a param with shape torch.Size\((\[.*?\])\) from "
                             r"checkpoint, the shape in current model is torch.Size\((\[.*?\])\)", str(e))
        if mismatch is None:
            return  # not a shape: the real build names it
        key, held, asked = mismatch[1], json.loads(mismatch[2]), json.loads(mismatch[3])
        named = [f"{k} {v}" for k, v in hparams.items() if type(v) is int and v in asked and v not in held]
        because = f", which set {', '.join(named)}" if named else ""
        raise UditError(f"{where}: its weights do not fit a {policy_class.__name__} built from its own "
                        f"hyperparameters (state_dict['{key}'] is {held} in the weights, {asked} from the "
                        f"hyperparameters{because}); checked before any of it was allocated") from None
    except Exception:  # noqa: BLE001 - code that cannot run on the meta device: the real build decides
        return


def _first_reason(e: Exception) -> str:
    """load_state_dict's first error line under its 'Error(s) in loading state_dict' heading."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    return lines[1] if len(lines) > 1 and lines[0].startswith("Error(s) in loading") else (lines or [""])[0]


# ---- exported folders (written by udit.serve.export) --------------------------------------------

FORMAT = "udit-policy"  # config.json's "format"; "version" counts changes a reader must know about
FORMAT_VERSION = 1
CONFIG, WEIGHTS, NORMALIZER, CARD = "config.json", "model.safetensors", "normalizer.safetensors", "README.md"
HUB_FILES = [CONFIG, WEIGHTS, NORMALIZER, CARD]  # all a Hub download fetches, whatever else the repo holds


def read_folder(folder: Path, where: str | None = None
                ) -> tuple[dict[str, Any], dict[str, torch.Tensor], dict[str, str]]:
    """An exported folder's config.json, its state dict (networks and normaliser) and the sha256 of
    each of the three files (named as ``where``/file), each checked: the weights against the hashes
    config.json records; anything else is a one-line error naming the file."""
    where = where or str(folder)
    config_path = folder / CONFIG
    if not config_path.is_file():
        raise UditError(f"{where}: not an exported udit policy (no {CONFIG}); export one with udit export")
    raw = config_path.read_bytes()
    hashes = {f"{where}/{CONFIG}": hashlib.sha256(raw).hexdigest()}
    try:
        config = json.loads(raw)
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
    recorded = _recorded_hashes(config, where)
    state: dict[str, torch.Tensor] = {}
    for name in (WEIGHTS, NORMALIZER):
        if not (folder / name).is_file():
            raise UditError(f"{where}: {name} is missing; an exported policy holds {CONFIG}, {WEIGHTS} and "
                            f"{NORMALIZER}")
        data = (folder / name).read_bytes()  # hashed and parsed from one read: the bytes checked are the bytes loaded
        digest = hashlib.sha256(data).hexdigest()
        if recorded is not None and digest != recorded[name]:
            raise UditError(f"{where}/{name}: its sha256 is {digest}, {CONFIG} records {recorded[name]}: the file "
                            "changed after udit export (damaged, or edited); refused")
        hashes[f"{where}/{name}"] = digest
        try:
            state.update(safetensors.torch.load(data))
        except Exception as e:  # noqa: BLE001 - safetensors raises SafetensorError, OSError or ValueError by damage
            raise UditError(f"{where}/{name}: not a readable safetensors file ({str(e).splitlines()[0]})") from None
    return config, state, hashes


def _recorded_hashes(config: dict[str, Any], where: str) -> dict[str, str] | None:
    """config.json's sha256 of each safetensors file. An export by a udit from before they were recorded
    has none: it loads, unverified, with a note. Refusing it would gain nothing against an attacker,
    who can edit config.json's hashes as easily as remove them, and would break every such export;
    the note says how to get the check, and the hashes udit eval and udit serve print say which
    bytes were loaded either way."""
    recorded = config.get("sha256")
    if recorded is None:
        print(f"udit: note: {where}/{CONFIG} records no sha256 of {WEIGHTS} and {NORMALIZER} (exported by an "
              "older udit): they are loaded unverified; udit export the checkpoint again to record them",
              file=sys.stderr, flush=True)
        return None
    if not (isinstance(recorded, dict)
            and all(isinstance(recorded.get(n), str) and re.fullmatch(r"[0-9a-f]{64}", recorded[n])
                    for n in (WEIGHTS, NORMALIZER))):
        raise UditError(f"{where}/{CONFIG}: \"sha256\" must map {WEIGHTS} and {NORMALIZER} to their sha256 "
                        "(64 hexadecimal digits), as udit export writes it")
    return recorded


def _from_folder(folder: Path, where: str, device: str) -> Policy:
    config, state, hashes = read_folder(folder, where)
    known = policy_classes()
    name = config["policy_class"]
    if name not in known:
        raise UditError(f"{where}/{CONFIG}: its policy_class {name!r} is not one of udit's policies "
                        f"({', '.join(sorted(c for c in known if c.count('.') > 1))})")
    policy = checked_policy(known[name], config["hyper_parameters"], state, where, device)
    policy.loaded_files = hashes
    return policy


HUB_PREFIX = "hf://"  # hf://owner/name[@revision]: the one form load_policy fetches from the Hub


def hub_id(text: str) -> bool:
    """Whether ``text`` reads as a Hub model id, ``owner/name`` or ``owner/name@revision``."""
    return re.fullmatch(r"[A-Za-z0-9][\w.-]*/[\w.-]+(@[\w./-]+)?", text) is not None and not text.endswith(".ckpt")


def download(repo: str) -> Path:
    """The folder of Hub model ``repo`` (``owner/name[@revision]``): from the local cache when it is there
    (and always with ``HF_HUB_OFFLINE=1``), else from the Hub; only the exported files are fetched."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError

    repo_id, _, revision = repo.partition("@")
    try:
        return Path(snapshot_download(repo_id, revision=revision or None, allow_patterns=HUB_FILES))
    except (HfHubHTTPError, OSError, ValueError) as e:  # offline and not cached, no such repo, no network
        reason = str(e).splitlines()[0]
        raise UditError(f"{HUB_PREFIX}{repo}: not found on the Hub or in its cache ({reason})") from None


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


def policy_class_of(path: Path, checkpoint: dict[str, Any]) -> type[Policy]:
    """The Policy subclass a checkpoint was saved from, among those this process knows (udit's own and
    any a plugin defined); DiffusionPolicy for checkpoints from before ACT existed."""
    name = checkpoint.get("policy_class") or f"{DiffusionPolicy.__module__}.{DiffusionPolicy.__name__}"
    known = policy_classes()
    if name not in known:
        raise UditError(f"{path}: saved from {name!r}, which is not one of udit's policies "
                        f"({', '.join(sorted(c for c in known if c.count('.') > 1))})")
    return known[name]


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
