"""Simulation rollouts during training: task success of the EMA policy, logged every N epochs."""

from __future__ import annotations

import json
import logging
import time
from functools import partial
from pathlib import Path
from typing import Any

import lightning as L
import torch
from jsonargparse.typing import NonNegativeInt, PositiveInt
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import WandbLogger
from lightning.pytorch.utilities import rank_zero_info
from lightning.pytorch.utilities.exceptions import SIGTERMException

from udit.checkpoints import load_policy, read_checkpoint
from udit.errors import UditError
from udit.files import atomic_path, link_or_copy
from udit.sim.env import check_env
from udit.sim.episode import EpisodeResult, VideoSpec
from udit.sim.perturb import check_applies, perturbed
from udit.sim.perturb import parse as parse_perturbations
from udit.sim.preview import check_builds
from udit.sim.rollouts import Evaluation, EvaluationStopped, check_video_size, roll_out, video_spec, write_video
from udit.training.ema import EMA
from udit.training.metrics import merged
from udit.training.runs import ROLLOUTS, Checkpoints, final_epoch, read_rollouts, saved_together, stop_together

log = logging.getLogger(__name__)


class RolloutCallback(L.Callback):
    """Runs ``n_episodes`` seeded episodes every ``every_n_epochs`` epochs and at the end of training.

    Episodes use the EMA weights when an :class:`~udit.training.ema.EMA` callback is present, seeds
    ``seed, seed + 1, ...`` (fixed, so checkpoints compare), and are split over DDP ranks, whose
    episodes torchmetrics gathers (:class:`~udit.training.metrics.EpisodeOutcomes`): the logged
    ``rollout/success_rate``, ``rollout/mean_return`` and ``rollout/mean_length`` (and each under
    ``rollout/<task>/``) count every episode of every rank once. Each evaluation is appended to
    ``rollouts.jsonl`` in the run directory, in the schema of ``udit eval``'s result file, with step,
    epoch and minutes added. The first ``n_videos`` episodes are filmed from ``video_camera`` at
    ``video_fps`` (real time, a frame
    every 2 steps of a 20 Hz task at the default 10): mp4 files in ``<run>/videos`` and,
    with a wandb logger, ``rollout/video`` there. ``n_episodes=0`` turns rollouts off;
    ``n_workers >= 1`` runs the episodes in that many processes, ``n_envs >= 2`` that many
    environments in lockstep in this one, acting for all in one call; ``max_steps`` None is the task's
    step budget. A SIGTERM stops a rollout within one episode and ends the run (the checkpoint
    callback saves ``last.ckpt``); resumed from it, the run runs the rollout it cut short again (the
    final one on the checkpoint's own weights, first thing), so a stop loses no evaluation.

    ``perturb`` adds robustness conditions (:mod:`udit.sim.perturb`; ``+`` joins perturbations into
    one): each rollout then also runs the same seeds under each, logged as
    ``rollout/<condition>/success_rate`` and kept in the record under ``conditions``. Checkpoints are
    ranked by the unperturbed success alone, so adding conditions never changes which are kept.
    """

    def __init__(
        self, every_n_epochs: NonNegativeInt = 50, n_episodes: NonNegativeInt = 10, seed: NonNegativeInt = 100000,
        max_steps: PositiveInt | None = None, n_workers: NonNegativeInt = 0, n_envs: PositiveInt = 1,
        n_videos: NonNegativeInt = 2, video_camera: str = "agentview", video_size: PositiveInt = 128,
        video_fps: PositiveInt = 10, perturb: list[str] | None = None,
    ) -> None:
        self.check_arguments(n_workers, n_envs, video_size if n_videos else None)
        # Canonical text of each condition; a bad one is refused here, before any data is read.
        self.perturb = ["+".join(p.spec for p in parse_perturbations(c, "--rollout.perturb")) for c in (perturb or [])]
        if n_episodes == 0 and self.perturb:
            raise UditError("--rollout.perturb adds conditions to rollouts, and --rollout.n_episodes 0 turns "
                            "rollouts off: give episodes or drop the conditions")
        self.every_n_epochs, self.n_episodes, self.seed, self.max_steps = every_n_epochs, n_episodes, seed, max_steps
        self.n_workers, self.n_envs = n_workers, n_envs
        self._checked_env: dict[str, Any] | None = None
        self.n_videos, self.video_camera = n_videos, video_camera
        self.video_size, self.video_fps = video_size, video_fps
        self._fit_start = time.perf_counter()
        self._last_step = -1
        self.evaluated_step = -1  # the global step of the last finished rollout, for BestCheckpoints
        self.best_success_rate: float | None = None  # over the whole run, resumes included

    @staticmethod
    def check_arguments(n_workers: int, n_envs: int, video_size: int | None = None) -> None:
        """Refuse settings that cannot take effect together, or a video size that cannot be encoded;
        the CLI calls it before reading any data."""
        if video_size is not None:
            check_video_size(video_size, "--rollout.video_size")
        if n_envs > 1 and n_workers > 0:
            raise UditError(f"--rollout.n_envs {n_envs} steps its environments in the trainer's process: it does "
                            f"not combine with --rollout.n_workers {n_workers}; choose one of the two")

    def state_dict(self) -> dict[str, Any]:
        return {"best_success_rate": self.best_success_rate}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.best_success_rate = state_dict.get("best_success_rate")

    def check_environment(self, env_args: dict[str, Any] | None, dataset: Any, camera_keys: list[str]) -> None:
        """With rollouts on, the dataset's env_args must build an environment: checked once, before the
        first training step (the CLI calls it before the Trainer is even made), not at the first rollout."""
        if self.n_episodes <= 0 or (env_args and self._checked_env == env_args):
            return
        need = "rollouts need it: fix it, or train without them (--rollout.n_episodes 0)"
        if not env_args:
            raise UditError(f"{dataset}: it has no data.attrs['env_args'] to build its environment; {need}")
        try:
            cameras = check_env(env_args, f"{dataset}: data.attrs['env_args']")
        except UditError as e:
            raise UditError(f"{e}; {need}") from None
        for condition in self.perturb:
            check_applies(perturbed(env_args, condition), f"the policy of {dataset}", camera_keys, "--rollout.perturb")
            check_builds(perturbed(env_args, condition), self.seed, "--rollout.perturb")
        if self.n_videos and self.video_camera not in cameras:
            raise UditError(f"--rollout.video_camera: {self.video_camera!r} is not a camera of "
                            f"{env_args['env_name']}; choose from {', '.join(cameras)}")
        self._video(env_args, ())  # refuses a frame rate the task's control frequency cannot keep
        self._checked_env = env_args

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._fit_start = time.perf_counter()
        self.check_environment(pl_module.hparams.get("env_args"), getattr(trainer.datamodule, "path", "the dataset"),
                               getattr(pl_module, "camera_keys", []))
        self._rerun_cut_short(trainer, pl_module)

    def _rerun_cut_short(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Resumed from a checkpoint saved at the final epoch's end whose rollout never reached
        rollouts.jsonl (a stop cut it short), run that rollout now: at max_steps the trainer trains no
        further and calls no epoch-end hook, so it would be lost. (A rollout cut short earlier is run
        again by the trainer itself, which repeats the end of that epoch one batch later.)"""
        if self.n_episodes <= 0 or not trainer.ckpt_path or not trainer.log_dir:
            return
        ckpt = Path(trainer.ckpt_path)
        # The trainer's step and epoch are restored after this hook; the checkpoint says what they will be.
        saved = read_checkpoint(ckpt, mmap=True)
        step, epoch = int(saved.get("global_step", 0)), int(saved.get("epoch", 0))
        progress = saved.get("loops", {}).get("fit_loop", {}).get("epoch_progress", {}).get("current", {})
        at_epoch_end = progress.get("processed", 0) == progress.get("started", -1)  # all the epoch's batches ran
        final = (trainer.max_steps > 0 and step >= trainer.max_steps) or (
            (trainer.max_epochs or -1) > 0 and epoch + 1 >= trainer.max_epochs)
        recorded = {r["step"] for r in read_rollouts(Path(trainer.log_dir))}
        if step == 0 or not at_epoch_end or not final or step in recorded:
            return
        rank_zero_info(f"rollout at step {step} was cut short before this resume: running it first")
        # Eager, as the rollouts of the live EMA weights it stands in for act.
        policy = load_policy(ckpt, str(pl_module.device), acting="eager")
        record = self.run_rollout(trainer, pl_module, policy, step, epoch)
        for best in trainer.callbacks:
            if isinstance(best, BestCheckpoints):
                best.adopt(trainer, ckpt, record["success_rate"], step, epoch)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.n_episodes <= 0 or trainer.sanity_checking:
            return
        if final_epoch(trainer) or (self.every_n_epochs > 0 and (trainer.current_epoch + 1) % self.every_n_epochs == 0):
            self.run_rollout(trainer, pl_module)

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.n_episodes > 0:
            self.run_rollout(trainer, pl_module)

    def run_rollout(self, trainer: L.Trainer, pl_module: L.LightningModule, policy: Any = None, step: int | None = None,
                 epoch: int | None = None) -> dict[str, Any] | None:
        """Roll out, log and record one evaluation; returns the record on every rank. ``policy``,
        ``step`` and ``epoch``: a checkpoint's, for a rollout run before the trainer has restored its own."""
        resumed = step is not None
        step = trainer.global_step if step is None else step
        epoch = trainer.current_epoch if epoch is None else epoch
        if step == self._last_step:
            return None
        self._last_step = step
        env_args = pl_module.hparams.get("env_args")
        if not env_args:  # a test run of a policy from elsewhere: refused when fitting (check_environment)
            raise UditError("rollouts need the policy's env_args, and it has none: run with --rollout.n_episodes 0")
        policy = policy or _averaged_policy(trainer) or pl_module
        seeds = [self.seed + i for i in range(self.n_episodes)][trainer.global_rank :: trainer.world_size]
        # Only rank 0 films, so the videos land in the one process that holds the logger.
        video = self._video(env_args, tuple(seeds[: self.n_videos]) if trainer.is_global_zero else ())
        rank_zero_info(f"rollout at step {step}: {self.n_episodes} episodes of {env_args.get('env_name', 'env')}")
        mine = self._rollout(trainer, policy, env_args, seeds, video)
        conditions = {c: self._rollout(trainer, policy, perturbed(env_args, c), seeds, VideoSpec())
                      for c in self.perturb}
        for e in mine.errors:  # on the rank that ran it
            log.warning(f"rollout seed {e.seed} counts as a failure: {e.error}")
        filmed = [e for e in mine.episodes if e.frames is not None]
        device = trainer.strategy.root_device
        result = merged(mine, device)
        under = {c: merged(e, device) for c, e in conditions.items()}
        record = {"step": step, "epoch": epoch, "minutes": (time.perf_counter() - self._fit_start) / 60,
                  **result.to_dict()}
        if under:
            record["conditions"] = {c: e.to_dict() for c, e in under.items()}
        # Every rank holds the same synced episodes, so logging them needs no further reduction.
        self.best_success_rate = max(result.success_rate, self.best_success_rate or 0.0)
        summary = {"success_rate": result.success_rate, "mean_return": result.mean_return,
                   "mean_length": result.mean_length}
        metrics = {**{f"rollout/{k}": v for k, v in summary.items()},
                   **{f"rollout/{result.task}/{k}": v for k, v in summary.items()},
                   "rollout/best_success_rate": self.best_success_rate}  # so the wandb summary keeps it
        metrics.update({f"rollout/{c}/success_rate": e.success_rate for c, e in under.items()})
        if resumed:  # before training starts, where LightningModule.log is not allowed: straight to the loggers
            for logger in trainer.loggers:
                logger.log_metrics(metrics, step=step)
        else:
            pl_module.log_dict(metrics, on_epoch=True)
        rank_zero_info(f"rollout at step {step}: {result.task} success {result.success_rate:.2f} "
                       f"over {len(result.episodes)} episodes"
                       + "".join(f", {e.success_rate:.2f} under {c}" for c, e in under.items()))
        self.evaluated_step = step
        log_dir = trainer.log_dir  # on every rank: it is a collective broadcast under DDP
        error = None
        if trainer.is_global_zero and log_dir:
            try:
                self._save_videos(trainer, Path(log_dir) / "videos", filmed, step, video.fps)
                if trainer.state.fn == "fit":
                    with open(Path(log_dir) / ROLLOUTS, "a") as f:
                        f.write(json.dumps(record) + "\n")
            except OSError as e:
                error = UditError(f"{log_dir}: the rollout at step {step} cannot be recorded ({e.strerror or e}); "
                                  "training stopped")
            except UditError as e:  # a video that cannot be written
                error = e
        stop_together(trainer, error, "recording a rollout")
        return record

    def _rollout(self, trainer: L.Trainer, policy: Any, env_args: dict[str, Any], seeds: list[int],
                 video: VideoSpec) -> Evaluation:
        """This rank's episodes; a stop (a SIGTERM) or a failure on any rank ends the run on every rank."""
        was_training = policy.training
        policy.eval()
        mine, error = None, None
        try:
            # Rank 0 draws a bar with the running success rate, where the trainer draws its own.
            progress = trainer.is_global_zero and trainer.progress_bar_callback is not None
            mine = roll_out(policy, env_args, seeds, self.max_steps, n_workers=self.n_workers, video=video,
                            progress=progress, stop=lambda: trainer.received_sigterm, n_envs=self.n_envs)
        except EvaluationStopped:
            pass
        except Exception as e:  # a non-finite action, or out of memory: on this rank alone
            error = e
        finally:
            policy.train(was_training)
        # Every rank stops if any failed or was told to, before the gather that would wait for that one.
        stop_together(trainer, error, "a rollout")
        stopped = mine is None or trainer.received_sigterm
        if trainer.strategy.reduce_boolean_decision(stopped, all=False) or mine is None:
            raise SIGTERMException
        return mine

    def _video(self, env_args: dict[str, Any], seeds: tuple[int, ...]) -> VideoSpec:
        return video_spec(seeds, self.video_camera, self.video_size, self.video_fps, env_args, "--rollout.video_fps")

    def _save_videos(self, trainer: L.Trainer, folder: Path, episodes: list[EpisodeResult], step: int,
                     fps: int) -> None:
        if not episodes:
            return
        paths = [write_video(folder / f"step{step:07d}_seed{e.seed}.mp4", e.frames, fps) for e in episodes]
        captions = [f"seed {e.seed}: {'success' if e.success else 'failure'}" for e in episodes]
        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger):
                logger.log_video("rollout/video", [str(p) for p in paths], step=step, caption=captions,
                                 format=["mp4"] * len(paths))


class BestCheckpoints(ModelCheckpoint):
    """The ``save_top_k`` checkpoints with the highest ``rollout/success_rate``, saved after each
    rollout beside the Checkpoints ones (``best-...-success0.90.ckpt``; on a tie the earlier one is
    kept). ``save_top_k=0`` keeps none; without rollouts there are none."""

    def __init__(self, save_top_k: int = 3) -> None:
        super().__init__(filename="best-epoch{epoch:04d}-step{step:06d}-success{rollout/success_rate:.2f}",
                         monitor="rollout/success_rate", mode="max", save_top_k=save_top_k,
                         auto_insert_metric_name=False, save_on_train_epoch_end=True, enable_version_counter=False)

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        # The run's checkpoints folder, wherever the Checkpoints callback was told to write.
        self.dirpath = next((c.dirpath for c in trainer.callbacks if isinstance(c, Checkpoints)), self.dirpath)
        super().setup(trainer, pl_module, stage)

    def on_train_batch_end(self, *args: Any, **kwargs: Any) -> None:
        pass  # saved only when a rollout has just measured success

    def on_validation_end(self, *args: Any, **kwargs: Any) -> None:
        pass

    def on_train_epoch_end(self, trainer: Any, pl_module: Any) -> None:
        rollouts = [c for c in trainer.callbacks if isinstance(c, RolloutCallback)]
        fresh = any(c.evaluated_step == trainer.global_step for c in rollouts)
        if fresh and self.save_top_k != 0 and not self._should_skip_saving_checkpoint(trainer):
            self._save_topk_checkpoint(trainer, self._monitor_candidates(trainer))

    def adopt(self, trainer: Any, ckpt: Path, success: float, step: int, epoch: int) -> None:
        """Rank the checkpoint file ``ckpt`` (saved at ``step``, scored ``success`` by a rollout run on
        resume) among the best, as if saved after its rollout: a copy of it, since its weights are the
        ones the rollout ran and the trainer's own state is not restored yet."""
        if self.save_top_k == 0:
            return
        candidates = {self.monitor: torch.tensor(success), "epoch": torch.tensor(epoch), "step": torch.tensor(step)}
        self._copy_of = ckpt
        try:
            self._save_topk_checkpoint(trainer, candidates)
        finally:
            self._copy_of = None

    def _save_checkpoint(self, trainer: Any, filepath: str) -> None:
        source = getattr(self, "_copy_of", None)
        if source is None:
            return saved_together(trainer, partial(super()._save_checkpoint, trainer, filepath))
        if trainer.is_global_zero:
            with atomic_path(filepath) as tmp:
                link_or_copy(source, tmp)  # the same bytes: one file with two names, where hard links exist
        trainer.strategy.barrier("BestCheckpoints.adopt")
        self._last_checkpoint_saved = filepath


def _averaged_policy(trainer: L.Trainer) -> torch.nn.Module | None:
    for callback in trainer.callbacks:
        if isinstance(callback, EMA):
            return callback.averaged_module()
    return None
