"""Rollouts: one agent over seeded episodes, in this process, in lockstep environments or in
worker processes.

:func:`roll_out` is the one path episodes of a policy take: the rollout callback, ``udit eval``
(:mod:`udit.evaluation`), the study's scoring and a served policy's evaluation call it and get an
:class:`Evaluation`, whose ``to_dict`` is the one result schema they all write.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import udit.sim.env as sim_env
from udit.errors import UditError
from udit.files import atomic_path
from udit.sim.env import make_env, renders, with_renderer
from udit.sim.episode import Agent, EpisodeResult, VideoSpec, run_episode, run_episodes
from udit.sim.perturb import check_applies
from udit.sim.tasks import step_budget


class EvaluationStopped(Exception):
    """The ``stop`` check of :func:`roll_out` said stop (a SIGTERM): the episodes run so far are dropped."""


@dataclass
class Evaluation:
    """Every episode of one evaluation, in seed order."""

    task: str
    max_steps: int
    episodes: list[EpisodeResult]
    seconds: float  # wall-clock of the rollouts, worker start-up included
    n_workers: int = 0
    n_envs: int = 1

    @property
    def success_rate(self) -> float:
        return sum(e.success for e in self.episodes) / max(1, len(self.episodes))

    @property
    def mean_return(self) -> float:
        return sum(e.total_reward for e in self.episodes) / max(1, len(self.episodes))

    @property
    def mean_length(self) -> float:
        """Steps per episode, on average: the episodes that succeed end early."""
        return sum(e.length for e in self.episodes) / max(1, len(self.episodes))

    @property
    def errors(self) -> list[EpisodeResult]:
        return [e for e in self.episodes if e.error]

    def to_dict(self) -> dict[str, Any]:
        """The summary and every episode's outcome, JSON-ready (frames left out)."""
        return {"task": self.task, "success_rate": self.success_rate, "mean_return": self.mean_return,
                "n_episodes": len(self.episodes), "n_errors": len(self.errors), "max_steps": self.max_steps,
                "n_workers": self.n_workers, "n_envs": self.n_envs, "seconds": self.seconds,
                "episodes": [e.to_dict() for e in self.episodes]}


def roll_out(
    agent: Agent, env_args: dict[str, Any], seeds: list[int], max_steps: int | None = None, n_workers: int = 0,
    video: VideoSpec = VideoSpec(), progress: bool = False, start_method: str | None = None,
    stop: Callable[[], bool] | None = None, n_envs: int = 1,
) -> Evaluation:
    """One episode per seed; an episode's outcome depends only on its seed.

    ``max_steps`` None is the task's step budget (:mod:`udit.sim.tasks`). ``n_workers=0`` runs the
    episodes here, in one environment, acting on one torch thread. ``n_workers >= 1`` runs them in
    that many processes, each with a single-threaded CPU copy of the agent (a ``udit.Policy``), so
    the outcomes are the same for any number of workers. Episodes whose seed is in ``video.seeds``
    carry their frames. ``progress`` draws a bar with the running success rate.
    ``n_envs >= 2`` (in this process) steps that many environments in lockstep, and the agent (a
    ``udit.Policy``) acts for all of them in one call per step (``act_envs``): the same episodes
    (each seed draws its own noise) at a fraction of the calls, which is what makes a GPU policy
    cheap to evaluate; the outcomes match one environment's up to batched floating-point arithmetic.
    ``start_method`` (fork, forkserver, spawn) overrides the choice made by :func:`_context`.
    ``stop`` is asked before each episode (with ``n_envs``: each step), and twice a second while
    workers run: when it says True, the evaluation ends at once (workers are terminated) with
    :class:`EvaluationStopped`. ``env_args["perturb"]`` (:mod:`udit.sim.perturb`) evaluates under
    that robustness condition, refused if the agent's ``camera_keys`` cannot see it.
    """
    task = env_args.get("env_name", "env")
    max_steps = step_budget(task, max_steps)
    if env_args.get("perturb"):  # whoever calls: a condition the agent cannot see is never scored
        check_applies(env_args, f"the {type(agent).__name__}", getattr(agent, "camera_keys", []))
    if n_envs < 1:
        raise UditError(f"n_envs {n_envs}: must be at least 1")
    if n_envs > 1 and n_workers > 0:
        raise UditError(f"{n_envs} lockstep environments run in this process: they do not combine with "
                        f"{n_workers} worker processes; choose one of the two")
    if video.seeds:
        env_args = with_renderer(env_args)
    stop = stop or (lambda: False)
    start = time.perf_counter()
    if n_workers > 0:
        episodes = _run_in_workers(agent, env_args, seeds, max_steps, progress, n_workers, video, start_method, stop)
    elif n_envs > 1:
        episodes = _run_in_lockstep(agent, env_args, seeds, max_steps, progress, min(n_envs, len(seeds)), video, stop)
    else:
        env = make_env(env_args)
        try:
            with _one_thread():
                episodes = _progress(progress, seeds, (run_episode(agent, env, task, s, max_steps, video)
                                                       for s in _until(stop, seeds)))
        finally:
            env.close()
    return Evaluation(task, max_steps, episodes, time.perf_counter() - start, n_workers, n_envs)


def check_video_size(size: int, flag: str) -> None:
    """Refuse a frame size :func:`write_video` cannot encode: H.264's 4:2:0 chroma needs even sides."""
    if size < 2 or size % 2:
        raise UditError(f"{flag} {size}: must be an even number of pixels, 2 or more (H.264 videos have even sides)")


def video_spec(seeds: tuple[int, ...], camera: str, size: int, fps: int, env_args: dict[str, Any],
               flag: str) -> VideoSpec:
    """The filming of ``seeds`` at ``fps``, refused in one line unless ``fps`` divides the task's control
    frequency (a frame every whole number of steps is what keeps the video in real time)."""
    hz = int(env_args.get("env_kwargs", {}).get("control_freq") or 20)
    if fps < 1 or hz % fps:
        rates = ", ".join(str(d) for d in range(1, hz + 1) if hz % d == 0)
        raise UditError(f"{flag} {fps}: must divide {env_args.get('env_name', 'the task')}'s control frequency, "
                        f"{hz} Hz ({rates})")
    return VideoSpec(seeds, camera, size, fps, hz)


def write_video(path: Path, frames: np.ndarray, fps: int = 20) -> Path:
    """Frames uint8 [T, H, W, 3] -> an H.264 mp4 that browsers and wandb play; its path only once it is written."""
    import imageio.v3 as iio

    try:
        with atomic_path(path, keep_suffix=True) as tmp:  # ffmpeg picks the container by the name
            # ffmpeg reports a failure only on its own stderr, and leaves an empty file or none.
            iio.imwrite(tmp, frames, fps=fps, codec="libx264", macro_block_size=1,
                        ffmpeg_log_level="quiet")
            if not tmp.is_file() or tmp.stat().st_size == 0:
                raise UditError(f"{path}: ffmpeg wrote no video of {frames.shape[0]} frames of {frames.shape[2]} x "
                                f"{frames.shape[1]} pixels")
    except UditError:
        raise
    except Exception as e:  # noqa: BLE001 - imageio raises OSError, RuntimeError or ffmpeg's own errors
        message = " ".join(str(e).split())
        raise UditError(f"{path}: the video cannot be written ({type(e).__name__}: {message})") from None
    return path


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """Act on one torch thread. A batch-1 action chunk is bound by per-call overhead, not arithmetic,
    so a second thread buys little on a quiet machine; when another process holds a core (a
    trainer's data workers, a second job), torch's threads wait on each other at every operator and
    one call can take seconds instead of milliseconds."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_in_lockstep(agent: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int, progress: bool,
                     n_envs: int, video: VideoSpec, stop: Callable[[], bool]) -> list[EpisodeResult]:
    if not hasattr(agent, "act_envs"):
        raise UditError(f"{type(agent).__name__} acts in one environment at a time: evaluate it without n_envs")

    def check() -> None:
        if stop():
            raise EvaluationStopped

    task = env_args.get("env_name", "env")
    envs = [make_env(env_args) for _ in range(n_envs)]
    batches = [seeds[i : i + n_envs] for i in range(0, len(seeds), n_envs)]
    try:
        with _one_thread():
            results = (e for batch in batches
                       for e in run_episodes(agent, envs[: len(batch)], task, batch, max_steps, video, check))
            return _progress(progress, seeds, results)
    finally:
        for env in envs:
            env.close()


def _until(stop: Callable[[], bool], seeds: list[int]) -> Iterator[int]:
    for seed in seeds:
        if stop():
            raise EvaluationStopped
        yield seed


def _progress(progress: bool, seeds: list[int], episodes: Any) -> list[EpisodeResult]:
    done: list[EpisodeResult] = []
    # disable=None: a bar on a terminal only, so a captured stderr holds nothing but errors.
    with tqdm(episodes, total=len(seeds), desc="rollout", unit="episode", disable=None if progress else True) as bar:
        for episode in bar:
            done.append(episode)
            bar.set_postfix(success=f"{sum(e.success for e in done) / len(done):.2f}")
    return done


# ---- worker processes ------------------------------------------------------------------------------

_worker: dict[str, Any] = {}


def _single_threaded() -> None:
    torch.set_num_threads(1)  # one core per worker, and the same arithmetic in every worker
    # Mesa's software rasteriser (llvmpipe, EGL on a CPU) too: by default it runs a thread per core
    # in every worker. One each renders the same pixels; beside the grid's two evaluation workers an
    # 84-px two-camera Lift step took 132-140 ms against 148-174 ms. Read when the worker's first GL
    # context is made, after this; a value the user exported is kept.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    # A forked worker inherits the trainer's SIGTERM handler, which only sets a flag: the pool's
    # terminate() (a SIGTERM) must end it, and a SIGTERM to every process (SLURM) must not hang it.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # Ctrl+C reaches every process of the terminal's group: the one that asked for the episodes
    # decides (udit fit saves last.ckpt, udit eval and udit collect stop) and its pool ends the
    # workers, each of which would otherwise print its own KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # And the death of the process that asked for the episodes (a kill of udit eval or udit grid
    # report, by any signal) ends the worker at once, instead of the worker finishing its episode
    # into a closed pipe and printing the pool's traceback. (Not the kernel's parent-death signal:
    # a forkserver's worker is the server's child, and the server outlives the parent by seconds.)
    parent = mp.parent_process()
    if parent is not None:
        threading.Thread(target=_end_with, args=(parent,), name="udit-end-with-parent", daemon=True).start()


def _end_with(parent: Any) -> None:
    parent.join()  # returns when the parent's end of the sentinel pipe closes: the parent is gone
    os.kill(os.getpid(), signal.SIGTERM)  # the default action: this worker ends, silently


def _init_worker(make_agent: Callable[[], Agent], env_args: dict[str, Any], run: dict[str, Any]) -> None:
    _single_threaded()
    try:
        _worker.update(agent=make_agent(), env=make_env(env_args), **run)
    except Exception as e:
        # A pool replaces a worker that dies in its initialiser, again and again, and its episodes
        # never arrive: the error is kept and raised by the first episode, which ends the pool.
        _worker["init_error"] = f"{type(e).__name__}: {' '.join(str(e).split())}"


def _worker_episode(seed: int) -> EpisodeResult:
    w = _worker
    if "init_error" in w:
        raise UditError(f"an evaluation worker could not build its policy and environment ({w['init_error']})")
    return run_episode(w["agent"], w["env"], w["task"], seed, w["max_steps"], w["video"], w["record"],
                       w["steps_after_success"])


def _rebuilt(policy_class: type, hparams: dict[str, Any], state: dict[str, torch.Tensor], acting: str) -> Agent:
    with torch.random.fork_rng(devices=[]):  # the random init it overwrites must not move a trainer's RNG
        return policy_class.rebuild(hparams, state).eval().set_acting(acting)


def _context(start_method: str | None = None) -> mp.context.BaseContext:
    """Process start method for workers: ``start_method``, or the fastest safe one.

    fork starts a pool in a fraction of a second, but a child may only inherit a process with one
    Python thread (a trainer has logger and loader threads), no CUDA context and no GL context.
    Otherwise forkserver: workers fork from a clean server that imports torch and robosuite once per
    process (a few seconds, paid by the first pool only). spawn where neither exists (Windows).
    """
    methods = mp.get_all_start_methods()
    if start_method is None:
        # tqdm's monitor thread only sleeps and checks progress bars, which workers never draw.
        threads = [t for t in threading.enumerate() if t.name != "tqdm_monitor"]
        clean = len(threads) == 1 and not torch.cuda.is_initialized() and not sim_env.RENDERER_CREATED
        start_method = "fork" if clean and "fork" in methods else "forkserver" if "forkserver" in methods else "spawn"
    context = mp.get_context(start_method)
    if start_method == "forkserver":
        context.set_forkserver_preload(["udit.sim.rollouts", "udit.policy"])
    return context


def _results(pool: Any, seeds: list[int], stop: Callable[[], bool]) -> Iterator[EpisodeResult]:
    """The workers' episodes in seed order, asking ``stop`` while waiting, so a stop never waits for a
    long episode nor hangs on a worker that died (a dead worker's episode never arrives)."""
    results = pool.imap(_worker_episode, seeds)
    for _ in seeds:
        while True:
            if stop():
                raise EvaluationStopped
            try:
                yield results.next(timeout=0.5)
                break
            except mp.TimeoutError:
                continue


def _run_in_workers(agent: Any, env_args: dict[str, Any], seeds: list[int], max_steps: int, progress: bool,
                    n_workers: int, video: VideoSpec, start_method: str | None,
                    stop: Callable[[], bool]) -> list[EpisodeResult]:
    # A CPU copy of the policy per worker, rebuilt from its hyperparameters and weights.
    state = {k: v.detach().cpu() for k, v in agent.state_dict().items()}
    # Acting as the policy asked to (frozen: each worker traces its own graph, on its one thread).
    make_agent = functools.partial(_rebuilt, type(agent), dict(agent.hparams), state,
                                   getattr(agent, "acting_asked", "eager"))
    return _progress(progress, seeds, episodes_in_workers(make_agent, env_args, seeds, max_steps, n_workers, video,
                                                          start_method=start_method, stop=stop))


def episodes_in_workers(make_agent: Callable[[], Agent], env_args: dict[str, Any], seeds: list[int], max_steps: int,
                        n_workers: int, video: VideoSpec = VideoSpec(), record: bool = False,
                        steps_after_success: int = 0, start_method: str | None = None,
                        stop: Callable[[], bool] = lambda: False) -> Iterator[EpisodeResult]:
    """``run_episode`` of every seed in ``n_workers`` single-threaded processes, each with the agent
    ``make_agent`` (picklable) builds and its own environment; yielded in seed order as they finish
    (a policy's evaluation, or an expert's collection). The pool ends when the iteration does."""
    context = _context(start_method)
    n = min(n_workers, len(seeds))
    run = dict(task=env_args.get("env_name", "env"), max_steps=max_steps, video=video, record=record,
               steps_after_success=steps_after_success)
    if context.get_start_method() == "fork" and not renders(env_args):
        # Forked children inherit the built agent and env, so the pool starts at once.
        _worker.update(agent=make_agent(), env=make_env(env_args), **run)
        try:
            with context.Pool(n, _single_threaded) as pool:
                yield from _results(pool, seeds, stop)
        finally:
            _worker.pop("env").close()
            _worker.clear()
        return
    if context.get_start_method() == "forkserver":
        _start_forkserver()
    with context.Pool(n, _init_worker, (make_agent, env_args, run)) as pool:
        yield from _results(pool, seeds, stop)


def _start_forkserver() -> None:
    """Start this process's forkserver, if it has none, ignoring Ctrl+C. It imports torch for seconds
    before its own code ignores SIGINT, and a Ctrl+C meanwhile printed its KeyboardInterrupt
    traceback; an ignored signal stays ignored through fork and exec (where a blocked one is
    unblocked), in the server and in the workers it forks. (Only the main thread sets handlers.)"""
    from multiprocessing import forkserver

    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()  # returns once the server is started, before its imports
    finally:
        signal.signal(signal.SIGINT, previous)
