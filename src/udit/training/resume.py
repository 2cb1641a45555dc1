"""Resuming a run: the checkpoint ``--ckpt_path`` names must hold the policy, model arguments and
data this run is configured with, or the resume is refused before anything is written."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import lightning as L

from udit.checkpoints import policy_class_of, read_checkpoint
from udit.errors import UditError
from udit.policy import Policy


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
