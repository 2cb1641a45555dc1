"""Where a training run's files go: versioned run directories, atomic checkpoints, the wandb logger."""

from __future__ import annotations

import contextlib
import json
import logging
import netrc
import os
import re
import signal
import socket
import uuid
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import yaml
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities.exceptions import SIGTERMException
from lightning.pytorch.utilities.rank_zero import rank_zero_info, rank_zero_only, rank_zero_warn

from udit.errors import UditError
from udit.files import atomic_path, handling, link_over, remove_stale_tmps, write_text

WANDB_ID_FILE = "wandb_run_id"
ROLLOUTS = "rollouts.jsonl"  # one line per in-training rollout (udit.training.callback)
VAL_ACTION = "val_action.jsonl"  # one line per sampled-action error (udit.training.metrics)


def read_run_config(run_dir: Path | None) -> dict[str, Any] | None:
    """The config.yaml ``udit fit`` wrote in a run directory (what the run trained with), or None where
    there is none to read."""
    path = Path(run_dir) / "config.yaml" if run_dir else None
    try:
        config = yaml.safe_load(path.read_text()) if path is not None and path.is_file() else None
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    return config if isinstance(config, dict) else None


def read_rollouts(run_dir: Path | None, name: str = ROLLOUTS) -> list[dict[str, Any]]:
    """The records of a run directory's rollouts.jsonl (or another of its JSONL records, ``name``),
    oldest first (a line torn by a kill counts for none)."""
    path = Path(run_dir) / name if run_dir else None
    if path is None or not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and isinstance(record.get("step"), int):
            records.append(record)
    return records


class AtomicCheckpointIO(TorchCheckpointIO):
    """Writes each checkpoint to a temporary file and renames it, so a kill never leaves a torn one;
    reads them with ``weights_only=True``, so resuming from a checkpoint never runs code from it."""

    def load_checkpoint(self, path: str | Path, map_location: Any = None, weights_only: bool | None = None) -> Any:
        return super().load_checkpoint(path, map_location=map_location, weights_only=True)

    def __init__(self) -> None:
        super().__init__()
        # global step -> (path, inode, the checkpoint's top-level keys) of each checkpoint written at it
        self._saved: dict[Any, list[tuple[Path, int, frozenset[str]]]] = {}

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None) -> None:
        path = Path(path)
        remove_stale_tmps(path.parent)  # a killed save's partial checkpoint, which no one will finish
        step, keys = checkpoint.get("global_step"), frozenset(checkpoint)
        try:
            with atomic_path(path) as tmp:
                super().save_checkpoint(checkpoint, tmp, storage_options)
        except (OSError, RuntimeError) as e:  # torch reports a failed zip write as RuntimeError
            reason = e.strerror if isinstance(e, OSError) and e.strerror else " ".join(str(e).split())[:200]
            saved = any(path.parent.glob("*.ckpt"))
            kept = "the checkpoints saved before it are intact" if saved else "no checkpoint was saved"
            raise CheckpointNotWritten(f"{path}: cannot be written ({reason}) at step {checkpoint.get('global_step')}; "
                                       f"training stopped and {kept}") from None
        self._share_step(path, step, keys)

    def _share_step(self, path: Path, step: Any, keys: frozenset[str]) -> None:
        """Make the checkpoints of one training step one file. The periodic checkpoint, a best one and
        last.ckpt saved at the same step hold the same weights, optimizer and loop state; they differ
        only in the checkpoint callbacks' bookkeeping, which the newest save has complete (best is
        saved before last, so that last records it). Each earlier name of the step becomes a hard link
        to the newest file, unless it was replaced since or holds other parts (weights only)."""
        newest = path.stat().st_ino
        kept = []
        for earlier, inode, their_keys in self._saved.get(step, []):
            try:
                unchanged = earlier != path and earlier.stat().st_ino == inode
            except FileNotFoundError:
                continue
            if unchanged and their_keys == keys:
                link_over(path, earlier)
                inode = earlier.stat().st_ino  # the newest file's, where the link was made
            if earlier != path:
                kept.append((earlier, inode, their_keys))
        self._saved[step] = [*kept, (path, newest, keys)]


class CheckpointNotWritten(UditError):
    """AtomicCheckpointIO's refusal, raised on rank 0 within the strategy's save: before the barrier in
    which every other rank then waits for it (``saved_together``)."""


def saved_together(trainer: Any, save: Callable[[], Any]) -> None:
    """Run a checkpoint ``save`` on every rank; where rank 0's write fails, it first meets the others in
    the barrier its failure skipped, and then every rank stops with its own line (the others would
    otherwise wait there: a collective's traceback under gloo, a hang under NCCL)."""
    error = None
    try:
        save()
    except CheckpointNotWritten as e:
        error = e
        trainer.strategy.barrier("Trainer.save_checkpoint")
    stop_together(trainer, error, "writing a checkpoint")


def stop_together(trainer: Any, error: BaseException | None, what: str) -> None:
    """Called on every rank at the same point: when any rank has an ``error``, each raises its own, or a
    line naming ``what`` where it had none. A rank that stopped alone would leave the others waiting
    in their next collective for a peer that left."""
    if trainer.strategy.reduce_boolean_decision(error is not None, all=False):
        raise error or UditError(f"{what} failed in another process, whose line says why: every process stopped")


def final_epoch(trainer: Any) -> bool:
    """Whether training stops after the epoch now ending (``max_steps`` or ``max_epochs`` reached)."""
    last = trainer.max_steps > 0 and trainer.global_step >= trainer.max_steps
    return last or ((trainer.max_epochs or -1) > 0 and trainer.current_epoch + 1 >= trainer.max_epochs)


class Checkpoints(ModelCheckpoint):
    """ModelCheckpoint whose schedule ends with the end of training: the final epoch is saved too, so
    ``last.ckpt`` is the final model whether or not ``max_steps`` falls on a checkpoint interval.
    A SIGTERM (SLURM preemption, ``timeout``) or Ctrl+C saves ``last.ckpt`` at the step reached, which
    ``--ckpt_path last`` continues."""

    _resumed_at_epoch_end = False  # this fit resumed from a checkpoint its epoch's end hooks wrote

    def on_train_epoch_end(self, trainer: Any, pl_module: Any) -> None:
        super().on_train_epoch_end(trainer, pl_module)
        # ModelCheckpoint has no public "save now" nor "saved at this step": its own private steps and
        # record are used here, and only here.
        if final_epoch(trainer) and self._last_global_step_saved != trainer.global_step:
            candidates = self._monitor_candidates(trainer)
            self._save_topk_checkpoint(trainer, candidates)
            if self.save_last:
                self._save_last_checkpoint(trainer, candidates)

    def on_train_start(self, trainer: Any, pl_module: Any) -> None:
        super().on_train_start(trainer, pl_module)
        # A checkpoint written by the hooks that end an epoch (this callback's save, a rollout that
        # SIGTERM cut short) resumes at that epoch's end, where Lightning (2.6, its issue #19403)
        # waits for the epoch's validation before it ends the epoch: where the epoch had none, it
        # trains one batch more than the epoch holds, and every later step, rollout and checkpoint
        # of the run is one off. Those hooks run after the epoch's last batch and its validation, so
        # the resumed epoch is marked as validated, and ends at once. (Lightning's private loop
        # state, read and set here alone.)
        loop = trainer.fit_loop
        self._resumed_at_epoch_end = loop.restarted_on_epoch_end and loop.epoch_loop.restarted_on_last
        if self._resumed_at_epoch_end:
            loop.epoch_loop.val_loop._has_run = True

    def on_train_epoch_start(self, trainer: Any, pl_module: Any) -> None:
        super().on_train_epoch_start(trainer, pl_module)
        if self._resumed_at_epoch_end:
            # The resumed epoch ended without a batch, so its loop never finished an iteration, which is
            # where Lightning ends a restart: ended here, or the next epoch would "resume" at its end too.
            epoch_loop = trainer.fit_loop.epoch_loop
            epoch_loop.restarting = False
            epoch_loop.on_iteration_done()
            self._resumed_at_epoch_end = False

    def _save_checkpoint(self, trainer: Any, filepath: str) -> None:
        saved_together(trainer, partial(super()._save_checkpoint, trainer, filepath))

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        # A kill during a save leaves its temporary file: remove those of earlier runs of this folder.
        if trainer.is_global_zero and self.dirpath is not None and Path(self.dirpath).is_dir():
            for stale in Path(self.dirpath).glob(".*.ckpt.tmp"):
                stale.unlink(missing_ok=True)

    def on_exception(self, trainer: Any, pl_module: Any, exception: BaseException) -> None:
        # Only a SIGTERM (or what it caused first, e.g. its DataLoader workers' death): after any other
        # exception the state may be what went wrong (a NaN loss).
        stopped = isinstance(exception, SIGTERMException) or trainer.received_sigterm
        if not stopped or trainer.sanity_checking or self.dirpath is None:
            return
        path = Path(self.dirpath) / f"{self.CHECKPOINT_NAME_LAST}{self.FILE_EXTENSION}"
        if self._last_global_step_saved != trainer.global_step or not path.is_file():
            self.last_model_path = str(path)  # recorded in the checkpoint's own callback state
            trainer.save_checkpoint(path, weights_only=False)  # all of it: optimizer and loops too
        rank_zero_info(f"{stop_name()} at step {trainer.global_step}: saved {path}; the same command with "
                       f"--ckpt_path last continues the run")


_ctrl_c: list[int] = []  # the SIGINTs this process has handled as SIGTERMs (ctrl_c_as_sigterm)


@contextlib.contextmanager
def ctrl_c_as_sigterm() -> Iterator[None]:
    """Within the block, Ctrl+C (SIGINT) stops a fit, validate or test as SIGTERM does: at the next
    batch, with ``last.ckpt`` saved at the step reached (:class:`Checkpoints`), the run folder kept and
    the rollout and DataLoader workers ended by their pools. Lightning would take the KeyboardInterrupt
    as a crash: exit 1, nothing saved, and ``discard_unused_runs`` then removed a run folder whose first
    checkpoint was not written yet. SIGINT is handed to whatever handles SIGTERM at that moment:
    Lightning's flag once the Trainer's loops run; before them (parsing, reading the data), nothing is
    trained to save, and it stays a KeyboardInterrupt. :func:`stop_name` says which signal it was."""
    def handler(signum: int, frame: Any) -> None:
        _ctrl_c.append(signum)
        on_sigterm = signal.getsignal(signal.SIGTERM)
        if not callable(on_sigterm):  # SIG_DFL: no Trainer is running
            raise KeyboardInterrupt
        # Lightning's handler logs "Received SIGTERM", which the user who pressed Ctrl+C did not send.
        said = logging.getLogger(on_sigterm.__module__ or "")
        disabled, said.disabled = said.disabled, True
        try:
            on_sigterm(signal.SIGTERM, frame)
        finally:
            said.disabled = disabled

    _ctrl_c.clear()  # a fit stopped earlier in this process (a notebook) says nothing of this one
    with handling(signal.SIGINT, handler):
        yield


def stop_name() -> str:
    """What stopped training: Ctrl+C (a SIGINT, :func:`ctrl_c_as_sigterm`) or a SIGTERM."""
    return "Ctrl+C (SIGINT)" if _ctrl_c else "SIGTERM"


def stop_code() -> int:
    """The exit code of a run stopped by a signal, as a shell reports a process the signal ended."""
    return 128 + (signal.SIGINT if _ctrl_c else signal.SIGTERM)


def _version(path: Path) -> int:
    match = re.fullmatch(r"version_(\d+)", path.name)
    return int(match.group(1)) if match else -1


def new_run_dir(root: str | Path) -> Path:
    """A fresh directory under ``root``: one per SLURM job (so requeues share it), else ``version_N``."""
    root = Path(root)
    if os.environ.get("SLURM_JOB_ID"):
        run = root / f"slurm_{os.environ['SLURM_JOB_ID']}"
    else:
        taken = [_version(p) for p in root.glob("version_*")] if root.is_dir() else []
        run = root / f"version_{max(taken, default=-1) + 1}"
    # Outermost first, so discarding removes a root folder this run brought into being too.
    _created.extend(p for p in reversed([run, *run.parents]) if not p.exists())
    run.mkdir(parents=True, exist_ok=True)
    return run


_created: list[Path] = []  # run directories this process made, for discard_unused_runs


def discard_unused_runs() -> None:
    """Remove the run directories this process made that hold no checkpoint and no rollout results,
    so a fit that failed before producing either leaves nothing behind."""
    import shutil

    while _created:
        folder = _created.pop()
        if folder.is_dir() and not any(folder.rglob("*.ckpt")) and not any(folder.rglob("rollouts.jsonl")):
            shutil.rmtree(folder, ignore_errors=True)


def latest_run_dir(root: str | Path) -> Path | None:
    """The most recently written run under ``root`` that has a ``checkpoints/last.ckpt``."""
    runs = [p.parent.parent for p in Path(root).glob("*/checkpoints/last.ckpt")]
    return max(runs, key=lambda p: (p / "checkpoints" / "last.ckpt").stat().st_mtime, default=None)


def resolve_run_dir(root: Path, ckpt_path: str | None) -> tuple[Path, str | None]:
    """The run directory of a fit, and the checkpoint it resumes from (``last``: the newest run's).

    A resumed run continues in its own directory; a DDP worker process joins the run its launcher
    made (``UDIT_RUN_DIR``); anything else gets a new one.
    """
    joined = os.environ.get("UDIT_RUN_DIR") if os.environ.get("LOCAL_RANK", "0") != "0" else None
    if ckpt_path == "last":
        run = Path(joined) if joined else latest_run_dir(root)
        last = run / "checkpoints" / "last.ckpt" if run is not None else None
        if last is None or not last.is_file():
            rank_zero_warn(f"--ckpt_path last: no {root}/*/checkpoints/last.ckpt yet, training from scratch")
            ckpt_path = None
        else:
            ckpt_path = str(last)
    elif ckpt_path and not Path(ckpt_path).is_file():
        raise UditError(f"--ckpt_path {ckpt_path}: no such checkpoint")
    if joined:
        return Path(joined), ckpt_path
    if ckpt_path and Path(ckpt_path).parent.name == "checkpoints":
        run = Path(ckpt_path).parent.parent
    else:
        run = new_run_dir(root)
    os.environ["UDIT_RUN_DIR"] = str(run)
    return run, ckpt_path


def wandb_mode(requested: str = "auto") -> str:
    """``online`` only when logged in and the server answers; never a prompt or a 90-second hang."""
    if requested != "auto":
        return requested
    if os.environ.get("WANDB_MODE"):
        return os.environ["WANDB_MODE"]
    url = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai"))
    host = url.hostname or "api.wandb.ai"
    if not (os.environ.get("WANDB_API_KEY") or _netrc_has(host)):
        return "offline"
    try:  # a self-hosted server's own port (http://wandb.lab:8080), else the scheme's
        port = url.port or (80 if url.scheme == "http" else 443)
    except ValueError:
        raise UditError(f"WANDB_BASE_URL={os.environ['WANDB_BASE_URL']}: not a URL with a valid port") from None
    try:
        socket.create_connection((host, port), timeout=3).close()
    except OSError:
        return "offline"
    return "online"


def _netrc_has(host: str) -> bool:
    try:
        return netrc.netrc(os.environ.get("NETRC")).authenticators(host) is not None
    except (FileNotFoundError, netrc.NetrcParseError, OSError):
        return False


def wandb_logger(run_dir: Path, project: str, name: str | None, mode: str, group: str | None, tags: list[str],
                 resume: bool) -> Any:
    """A WandbLogger writing under ``run_dir``; a resumed run continues the same wandb run id."""
    from lightning.pytorch.loggers import WandbLogger

    id_file = run_dir / WANDB_ID_FILE
    if rank_zero_only.rank != 0 or (resume and id_file.is_file()):
        # Only rank 0 logs; the other ranks must not replace the id it wrote.
        run_id = id_file.read_text().strip() if id_file.is_file() else None
    else:
        run_id = uuid.uuid4().hex[:8]
        write_text(id_file, run_id)
    # The mode goes to wandb.init itself: Lightning's offline flag only sets WANDB_MODE, which wandb
    # reads once per process, so after a disabled run a later offline one would try to log in.
    # silent: wandb's own banner and run summary stay off the terminal; udit says where the run is
    # (finish_wandb), and a wandb error still raises.
    import wandb

    kwargs = {"mode": mode, "settings": wandb.Settings(silent=True)}
    # Unnamed, a run is called after its folder (udit_lift/version_3), so two runs of a config differ.
    name = name or f"{run_dir.parent.name}/{run_dir.name}"
    logger = WandbLogger(project=project, name=name, save_dir=str(run_dir), group=group,
                         tags=list(tags) or None, offline=mode == "offline", id=run_id, resume="allow", **kwargs)
    # WandbLogger passes anonymous=None, which wandb warns "has no effect" on every run: its init
    # arguments are private, and this is the one place udit edits them.
    logger._wandb_init.pop("anonymous", None)
    return logger


def finish_wandb(trainer: Any) -> str | None:
    """Finish the wandb run of every WandbLogger that started one, so a later fit in the same process
    (a notebook) starts its own, and say where its data went (an offline run: how to upload it).
    WandbLogger has no public "has started" check: ``experiment`` would start a run, so its private
    ``_experiment`` is read here, and only here."""
    from lightning.pytorch.loggers import WandbLogger

    said = None
    for logger in trainer.loggers:
        if isinstance(logger, WandbLogger) and getattr(logger, "_experiment", None) is not None:
            run = logger.experiment
            if getattr(run, "disabled", False):
                pass
            elif run.offline:
                folder = Path(run.dir).parent
                said = f"wandb: offline run {run.name} in {folder} (wandb sync {folder} uploads it)"
            else:
                said = f"wandb: {run.url}"
            run.finish()
    return said
