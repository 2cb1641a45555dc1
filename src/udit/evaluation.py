"""``udit eval``'s pipeline: a checkpoint (or a served policy) over seeded robosuite episodes.

One :class:`EvalSpec` holds what an evaluation is asked for, checked once (:meth:`EvalSpec.check`)
before a policy is loaded or a server asked; :func:`evaluate_checkpoint` loads a policy and
:func:`evaluate_agent` runs the episodes of any agent (a policy, or :mod:`udit.serve`'s client of a
served one), prints them, keeps the result file and films what was asked. The episodes themselves
are :func:`udit.sim.rollouts.roll_out`'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from udit.checkpoints import check_device, load_policy, loaded_line, with_sampling
from udit.errors import UditError
from udit.files import check_writable, write_json
from udit.policy import OBS_CHECK_VERSION
from udit.sim.env import check_env
from udit.sim.episode import REFUSED
from udit.sim.perturb import check_applies, condition_name, perturbed
from udit.sim.perturb import parse as parse_perturbations
from udit.sim.preview import check_builds, write_contact_sheet
from udit.sim.rollouts import Evaluation, check_video_size, roll_out, video_spec, write_video


@dataclass(frozen=True)
class EvalSpec:
    """What one evaluation is asked for: ``udit eval``'s flags, passed whole. The sampling fields and
    ``device`` apply to a checkpoint evaluated here; the CLI refuses them for ``--server``, whose
    policy samples as it was loaded."""

    n_episodes: int = 50
    seed: int = 100000  # episode i starts from seed + i
    max_steps: int | None = None  # None: the task's step budget
    n_workers: int = 0
    n_envs: int = 1
    out: str | None = None  # the JSON result, never written over an existing file
    n_videos: int = 0  # film the first N episodes
    video_dir: str | None = None  # default: videos/ in the checkpoint's run folder
    video_camera: str = "agentview"
    video_size: int = 128
    video_fps: int = 10
    perturb: list[str] = field(default_factory=list)  # a robustness condition (udit.sim.perturb)
    contact_sheet: str | None = None  # a PNG of the condition's first frames, before the episodes
    device: str = "cpu"
    sampler: str | None = None  # None: the checkpoint's own
    num_inference_steps: int | None = None
    timestep_spacing: str | None = None
    out_of_range: str = "clip"  # or report: action values outside the training range are sent as they are
    acting: str = "frozen"  # or eager (udit.policy.Policy.set_acting)

    @property
    def seeds(self) -> list[int]:
        return [self.seed + i for i in range(self.n_episodes)]

    def check(self) -> None:
        """Refuse what cannot run, before a policy is loaded or a server asked; ``--out`` last, so
        nothing is probed on disk for a request that fails anyway."""
        parse_perturbations(self.perturb)
        if self.contact_sheet is not None:
            if not self.perturb:
                raise UditError("--contact_sheet shows the --perturb condition beside the unperturbed scene: "
                                "give --perturb too")
            check_writable(Path(self.contact_sheet), "--contact_sheet")
        n = self.n_episodes
        if n < 1 and not (n == 0 and self.contact_sheet):
            raise UditError(f"--n_episodes {n}: must be at least 1 (0 only with --contact_sheet: the picture alone)")
        if n == 0 and (self.out or self.n_videos):
            raise UditError(f"{'--out' if self.out else '--video'}: --n_episodes 0 runs no episode, so there is "
                            f"nothing to {'write' if self.out else 'film'}")
        if self.n_workers < 0:
            raise UditError(f"--n_workers {self.n_workers}: must be 0 (this process) or more")
        if self.n_envs < 1:
            raise UditError(f"--n_envs {self.n_envs}: must be at least 1")
        if self.out_of_range == "report" and self.n_workers > 0:
            raise UditError(f"--out_of_range report counts the values in this process: it does not combine with "
                            f"--n_workers {self.n_workers} (--n_envs N steps N environments here)")
        if self.n_envs > 1 and self.n_workers > 0:
            raise UditError(f"--n_envs {self.n_envs} steps its environments in this process: it does not combine "
                            f"with --n_workers {self.n_workers}; choose one of the two")
        if self.seed < 0 or self.seed + n > 2**64:
            raise UditError(f"--seed {self.seed}: episode i is seeded with seed + i, which numpy and torch take in "
                            "0..2**64-1 only")
        if self.n_videos < 0:
            raise UditError(f"--video {self.n_videos}: must be 0 (no videos) or more")
        check_video_size(self.video_size, "--video_size")
        if self.out:
            check_writable(Path(self.out), "--out")


def evaluate_checkpoint(ckpt_path: str, spec: EvalSpec) -> Evaluation | None:
    """``udit eval``: the policy of a checkpoint, exported folder or Hub model (hf://) over ``spec``'s seeds;
    prints the sha256 of the files loaded and the result, and writes it to ``spec.out`` in the rollout
    callback's schema, plus those hashes and the sampling it used (``spec``'s sampler, step count and
    spacing override the checkpoint's). With ``n_episodes`` 0 only the contact sheet is written, and
    None is returned."""
    spec.check()
    check_device(spec.device)
    policy = load_policy(ckpt_path, spec.device, spec.acting)
    print(loaded_line(policy), flush=True)
    sampling = with_sampling(policy, spec.sampler, spec.num_inference_steps, spec.timestep_spacing)
    print(policy.acting_line(), flush=True)  # after the sampling it applies to is set
    policy.set_out_of_range(spec.out_of_range)
    env_args = policy.hparams.get("env_args")
    if not env_args:
        raise UditError(f"{ckpt_path}: the checkpoint has no env_args to build its environment")
    ckpt = Path(ckpt_path)
    local = ckpt.exists()  # else a Hub model (hf://): its videos and a rescued result go to the working folder
    record = {"ckpt_path": str(ckpt_path), "checkpoint": file_stamp(ckpt), "sha256": policy.loaded_files,
              "seed": spec.seed, "sampling": sampling, "acting": policy.acting}
    return evaluate_agent(policy, env_args, spec, str(ckpt_path), record, stem=ckpt.stem,
                          folder=run_folder(ckpt) if local else Path("."),
                          rescue_folder=ckpt.parent if local else Path("."))


def file_stamp(path: Path) -> dict[str, int] | None:
    """Which version of a checkpoint file a result is of (last.ckpt is rewritten as training goes on):
    its size and modification time; None for a folder or a Hub model."""
    if not path.is_file():
        return None
    stat = path.stat()
    return {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def refused_by_an_older_check(record: dict[str, Any]) -> bool:
    """Whether a cached evaluation (``udit grid report``'s) ended an episode refused under an older
    observation check (:data:`udit.policy.OBS_CHECK_VERSION`, which the record carries). The check
    has only ever come to refuse less, so an evaluation with no refused episode stands as it is."""
    return record.get("obs_check") != OBS_CHECK_VERSION and any(
        (e.get("error") or "").startswith(REFUSED) for e in record.get("episodes", []))


def evaluate_agent(agent: Any, env_args: dict[str, Any], spec: EvalSpec, source: str, record: dict[str, Any],
                   stem: str, folder: Path, rescue_folder: Path) -> Evaluation | None:
    """The episodes of ``spec`` for ``agent`` (a policy, or a client of a served one, named ``source``)
    in ``env_args``' environment, under ``spec.perturb``: printed, written to ``spec.out`` after
    ``record`` (else rescued to ``rescue_folder``), and filmed to ``spec.video_dir`` (default
    ``folder/videos``), files named after ``stem``. ``spec`` was checked by the caller."""
    cameras = check_env(env_args, f"{source}: its env_args")
    if spec.n_videos > 0 and spec.video_camera not in cameras:
        raise UditError(f"--video_camera: {spec.video_camera!r} is not a camera of the checkpoint's "
                        f"{env_args['env_name']}; choose from {', '.join(cameras)}")
    # Before any file is written: a frame rate the task's control rate cannot keep is one line.
    video = video_spec((), spec.video_camera, spec.video_size, spec.video_fps, env_args, "--video_fps")
    env_args = perturbed(env_args, spec.perturb)
    check_applies(env_args, source, getattr(agent, "camera_keys", []))
    if spec.perturb:
        check_builds(env_args, spec.seed)
    record = {**record, "perturb": env_args.get("perturb", [])}
    seeds = spec.seeds
    if spec.contact_sheet:
        write_contact_sheet(Path(spec.contact_sheet), env_args, spec.seed)
        if not seeds:
            return None
    video = replace(video, seeds=tuple(seeds[:spec.n_videos]))
    result = roll_out(agent, env_args, seeds, spec.max_steps, n_workers=spec.n_workers, video=video, progress=True,
                      n_envs=spec.n_envs)
    sampling = record.get("sampling")
    sampled = f", {sampling['sampler']} {sampling['num_inference_steps']} steps" if sampling else ""
    condition = f", under {condition_name(env_args)}" if env_args.get("perturb") else ""
    print(f"success rate {result.success_rate:.3f} over {len(result.episodes)} episodes in {result.seconds:.1f} s "
          f"({source}{sampled}{condition})")
    if result.errors:
        print(f"{len(result.errors)} episodes crashed and count as failures: seeds {[e.seed for e in result.errors]}")
    counted = out_of_range(agent, spec.n_workers)
    if spec.out:
        written = {**record, **({"out_of_range": counted} if counted else {}), **result.to_dict()}
        try:
            write_json(Path(spec.out), written)
        except OSError as e:
            # The episodes are done: keep their results beside the checkpoint rather than lose them.
            rescue = rescue_folder / f"{stem}_eval_seed{spec.seed}_n{spec.n_episodes}.json"
            write_json(rescue, written)
            raise UditError(f"--out {spec.out}: cannot be written ({e.strerror or e}); "
                            f"the results were saved to {rescue}") from None
    # After the results are kept, so a video that cannot be written loses no episode.
    videos = Path(spec.video_dir) if spec.video_dir else folder / "videos"
    for e in result.episodes:
        if e.frames is not None:
            print(f"video: {write_video(videos / f'eval_{stem}_seed{e.seed}.mp4', e.frames, video.fps)}")
    return result


def out_of_range(agent: Any, n_workers: int) -> dict[str, Any] | None:
    """How many action values ``agent`` (a policy, or a client of a served one) found outside the
    training data's range, said in one line when there were any; None where this process did not see
    every chunk (worker processes) or the agent does not count them."""
    mode = getattr(agent, "out_of_range", None)
    if mode is None or n_workers > 0:
        return None
    n = agent.out_of_range_values
    if n:
        done = "clipped to it" if mode == "clip" else "sent as they were (out_of_range report)"
        print(f"{n} action values were outside the training data's range: {done}")
    return {"mode": mode, "values": n}


def run_folder(ckpt: Path) -> Path:
    """The run directory a checkpoint was saved in (``<run>/checkpoints/x.ckpt``), else its own folder."""
    return ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
