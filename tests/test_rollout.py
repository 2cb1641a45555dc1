"""Evaluation: seeded episodes of a policy, receding-horizon acting, worker processes."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from udit.policy import DiffusionPolicy
from udit.sim.episode import VideoSpec
from udit.sim.rollouts import roll_out
from udit.training.datamodule import RobomimicDataModule


def moving_policy(lift_hdf5: Path, **kwargs) -> DiffusionPolicy:
    """A small untrained U-DiT for the Lift file whose random weights move the arm (a zero-initialised
    output layer would not); ``kwargs`` go to the policy."""
    dm = RobomimicDataModule(path=str(lift_hdf5), horizon=16)
    torch.manual_seed(0)
    policy = DiffusionPolicy(width=16, head_dim=8, horizon=16, action_dim=dm.action_dim, obs_shapes=dm.obs_shapes,
                             env_args=dm.env_args, **kwargs)
    policy.normalizer.fit(dm.stats())
    for p in policy.noise_net.parameters():  # a non-trivial policy: the arm moves
        torch.nn.init.normal_(p, std=0.05)
    return policy


@pytest.fixture(scope="module")
def policy(lift_hdf5: Path) -> DiffusionPolicy:
    return moving_policy(lift_hdf5)


def run(policy: DiffusionPolicy, seeds: list[int], **kwargs) -> list:
    return roll_out(policy.eval(), policy.hparams.env_args, seeds, **kwargs).episodes


def test_episodes_follow_their_seeds(policy: DiffusionPolicy) -> None:
    first = run(policy, [5, 6], max_steps=12)
    again = run(policy, [6], max_steps=12)
    assert [e.seed for e in first] == [5, 6]
    assert first[1].total_reward == again[0].total_reward and first[1].length == again[0].length == 12
    assert all(e.error is None for e in first)


@pytest.mark.slow
def test_outcomes_do_not_depend_on_the_number_of_workers(policy: DiffusionPolicy) -> None:
    seeds = [100000, 100001, 100002]
    one = run(policy, seeds, max_steps=16, n_workers=1)
    two = run(policy, seeds, max_steps=16, n_workers=2)
    assert outcomes(one) == outcomes(two)
    assert [e.seed for e in two] == seeds


def outcomes(episodes: list) -> list[tuple]:
    return [(e.seed, e.success, e.total_reward, e.length, e.error) for e in episodes]


@pytest.mark.slow
def test_environments_in_lockstep_run_the_episodes_one_environment_runs(policy: DiffusionPolicy) -> None:
    """n_envs steps several environments with one policy call per step: the same seeded episodes,
    whichever batch a seed falls in, up to batched floating-point arithmetic."""
    seeds = [100000, 100001, 100002]
    one = run(policy, seeds, max_steps=16)
    for n_envs in (2, 3):
        lockstep = run(policy, seeds, max_steps=16, n_envs=n_envs, video=VideoSpec(seeds=(100002,), size=32))
        assert [(e.seed, e.length, e.error) for e in lockstep] == [(e.seed, e.length, e.error) for e in one]
        assert np.allclose([e.total_reward for e in lockstep], [e.total_reward for e in one], atol=1e-4)
        assert lockstep[2].frames.shape == (17, 32, 32, 3) and lockstep[0].frames is None


def test_lockstep_environments_stop_within_a_step(policy: DiffusionPolicy) -> None:
    from udit.sim.rollouts import EvaluationStopped

    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(EvaluationStopped):
        run(policy, [1, 2], max_steps=50, n_envs=2, stop=stop)
    assert len(calls) == 4  # asked before every step, stopped at the fourth


def test_lockstep_environments_do_not_combine_with_workers(policy: DiffusionPolicy) -> None:
    from udit.errors import UditError

    with pytest.raises(UditError, match="do not combine with 2 worker processes"):
        run(policy, [1, 2], max_steps=5, n_envs=2, n_workers=2)


@pytest.mark.slow
@pytest.mark.parametrize("n_workers", [0, 2])
def test_filmed_episodes_carry_frames_and_keep_their_outcomes(policy: DiffusionPolicy, n_workers: int) -> None:
    seeds = [7, 8]
    plain = run(policy, seeds, max_steps=10)
    filmed = run(policy, seeds, max_steps=10, n_workers=n_workers, video=VideoSpec(seeds=(8,), size=48))
    assert outcomes(filmed) == outcomes(plain)
    assert filmed[0].frames is None
    frames = filmed[1].frames
    assert frames.shape == (11, 48, 48, 3) and frames.dtype == np.uint8  # reset frame + one per step
    assert frames.std() > 10  # a real picture, not a blank buffer
    assert not np.array_equal(frames[0], frames[-1])  # the arm moved
    if n_workers:  # a worker's renderer (one rasteriser thread) draws the pixels this process draws
        here = run(policy, seeds, max_steps=10, video=VideoSpec(seeds=(8,), size=48))
        np.testing.assert_array_equal(frames, here[1].frames)


def test_a_video_at_10_fps_films_every_other_step_of_the_same_episode_and_plays_in_real_time(
        policy: DiffusionPolicy, tmp_path: Path) -> None:
    """Diffusion Policy's way of filming a 20 Hz task: every other step at 10 fps, the same episode
    and the same pictures as every step at 20 fps, half the frames to render, the same duration."""
    import imageio.v3 as iio

    from udit.sim.rollouts import video_spec, write_video

    every = run(policy, [8], max_steps=9, video=VideoSpec(seeds=(8,), size=32))[0]
    half = run(policy, [8], max_steps=9, video=video_spec((8,), "agentview", 32, 10, policy.hparams.env_args,
                                                           "--video_fps"))[0]
    assert (half.success, half.length, half.total_reward) == (every.success, every.length, every.total_reward)
    # the reset frame, after steps 2, 4, 6 and 8, and the scene the episode ended in (step 9)
    np.testing.assert_array_equal(half.frames, every.frames[[0, 2, 4, 6, 8, 9]])
    played = {fps: iio.immeta(write_video(tmp_path / f"{fps}.mp4", e.frames, fps))["duration"]
              for fps, e in [(20, every), (10, half)]}
    assert abs(played[10] - played[20]) <= 1 / 10 + 1e-6  # within one of its frames (0.6 s and 0.5 s here)


@pytest.mark.slow
def test_every_start_method_gives_the_same_outcomes(policy: DiffusionPolicy) -> None:
    """fork (a clean single-threaded parent), forkserver (a trainer) and spawn run the same episodes."""
    seeds = [100003, 100004]
    runs = {method: outcomes(run(policy, seeds, max_steps=12, n_workers=2, start_method=method))
            for method in ("fork", "forkserver", "spawn")}
    assert runs["fork"] == runs["forkserver"] == runs["spawn"]


def test_fork_is_only_chosen_for_a_clean_process(monkeypatch: pytest.MonkeyPatch) -> None:
    import udit.sim.env as env
    from udit.sim.rollouts import _context

    monkeypatch.setattr(env, "RENDERER_CREATED", False)
    monkeypatch.setattr("threading.enumerate", lambda: [threading.main_thread()])
    assert _context().get_start_method() == "fork"
    monkeypatch.setattr(env, "RENDERER_CREATED", True)  # a GL context must not cross a fork
    assert _context().get_start_method() == "forkserver"
    monkeypatch.setattr(env, "RENDERER_CREATED", False)
    busy = [threading.main_thread(), threading.Thread(name="wandb"), threading.Thread(name="pin_memory")]
    monkeypatch.setattr("threading.enumerate", lambda: busy)  # a trainer's logger and loader threads
    assert _context().get_start_method() == "forkserver"


def test_fit_refuses_lockstep_environments_with_worker_processes_in_one_line(tmp_path: Path,
                                                                             udit_here: Callable) -> None:

    done = udit_here("fit", "--rollout.n_envs", "4", "--rollout.n_workers",
                           "2", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["udit: error: --rollout.n_envs 4 steps its environments in the "
                                                "trainer's process: it does not combine with --rollout.n_workers 2; "
                                                "choose one of the two"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("start_method", ["forkserver", "spawn"])
def test_a_worker_that_cannot_build_its_policy_is_one_error_not_a_hang(start_method: str) -> None:
    """A pool would replace a worker that fails in its initialiser forever, and wait forever for its
    episodes; the failure reaches the parent as one error instead."""
    import functools

    from udit.errors import UditError
    from udit.sim.env import default_env_args
    from udit.sim.rollouts import episodes_in_workers

    broken = functools.partial(int, "not a policy")  # raises ValueError in the worker
    with pytest.raises(UditError, match=r"^an evaluation worker could not build its policy and environment "
                                        r"\(ValueError: invalid literal for int\(\) with base 10: 'not a policy'\)$"):
        list(episodes_in_workers(broken, default_env_args("Lift"), [0, 1, 2], 5, n_workers=2,
                                 start_method=start_method))


KILLED_MIDWAY = """
import multiprocessing as mp, sys
from udit.sim.env import default_env_args
from udit.sim.rollouts import episodes_in_workers
from udit.sim.experts import LiftExpert
episodes = episodes_in_workers(LiftExpert, default_env_args("Lift"), list(range(40)), 400, n_workers=2,
                               start_method=sys.argv[1])
next(episodes)
print(*(p.pid for p in mp.active_children()), flush=True)
sys.stdin.read()
"""


@pytest.mark.slow
@pytest.mark.parametrize("start_method", ["fork", "forkserver"])
def test_workers_end_with_a_killed_evaluation_and_print_nothing(start_method: str) -> None:
    """An evaluation killed while its workers run episodes (a SIGTERM to udit eval or udit grid
    report alone, a SIGKILL) takes its workers with it at once: none finishes its episode into a
    closed pipe and prints the pool's traceback, and none is left holding a core."""
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", KILLED_MIDWAY, start_method], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers = [int(pid) for pid in proc.stdout.readline().split()]
    assert len(workers) >= 2, proc.stderr.read()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)

    from udit.files import pid_alive

    deadline = time.monotonic() + 10  # an episode takes longer; the signal does not wait for it
    while any(pid_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(pid_alive(pid) for pid in workers)
    proc.stdin.close()
    assert "Traceback" not in proc.stderr.read()
    for pid in workers:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def counted_renders(env) -> list[int]:
    """A counter of ``env``'s camera renders from now on."""
    count, render = [0], env.sim.render

    def counting(*args, **kwargs):
        count[0] += 1
        return render(*args, **kwargs)

    env.sim.render = counting
    return count


@pytest.mark.slow
def test_cameras_render_only_the_observations_a_prediction_sees() -> None:
    """A policy that executes 8 actions of each chunk, predicted from its last 2 observations, sees
    2 of every 8 steps' camera images: the others are not rendered, and the episode is exactly the
    one that renders them all. A recorded demonstration keeps every image."""
    from udit.sim.env import default_env_args, make_env
    from udit.sim.episode import run_episode
    from udit.sim.experts import LiftExpert

    args = default_env_args("Lift", cameras=["agentview", "robot0_eye_in_hand"], image_size=32)
    shapes = {"agentview_image": [32, 32, 3], "robot0_eye_in_hand_image": [32, 32, 3], "robot0_eef_pos": [3]}
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_encoder="small_cnn", obs_shapes=shapes, width=16, head_dim=8, horizon=16,
                             obs_feature_dim=16, num_inference_steps=2, env_args=args)
    policy.normalizer.fit({"action": {"min": -torch.ones(7), "max": torch.ones(7)},
                           "robot0_eef_pos": {"min": -torch.ones(3), "max": torch.ones(3)}})
    for p in policy.parameters():  # every image pixel moves the actions
        torch.nn.init.normal_(p, std=0.1)
    policy.eval()

    class Sees:
        """The policy, recording its actions; ``every`` hides that it says what it will see."""

        def __init__(self, every: bool) -> None:
            self.every, self.actions = every, []

        def reset(self, env, seed) -> None:
            policy.reset(env, seed)

        def act(self, obs):
            self.actions.append(policy.act(obs))
            return self.actions[-1]

        def __getattr__(self, name: str):
            if name == "uses_next_observation" and not self.every:
                return policy.uses_next_observation
            raise AttributeError(name)

    env = make_env(args)
    try:
        renders = counted_renders(env)
        runs = {}
        for every in (True, False):
            renders[0], agent = 0, Sees(every)
            episode = run_episode(agent, env, "Lift", 5, 24)
            runs[every] = (np.stack(agent.actions), episode.length, episode.total_reward, renders[0])
        # 2 cameras at reset and at each of 24 steps; skipping: at reset and the steps whose next
        # observation a prediction sees (6, 7, 14, 15, 22, 23).
        assert runs[True][3] == 2 * (1 + 24) and runs[False][3] == 2 * (1 + 6)
        np.testing.assert_array_equal(runs[False][0], runs[True][0])
        assert runs[False][1:3] == runs[True][1:3]
        renders[0] = 0
        demo = run_episode(LiftExpert(), env, "Lift", 5, 24, record=True).demo
        assert renders[0] == 2 * (1 + demo.actions.shape[0])
    finally:
        env.close()


def test_only_the_chunk_queue_it_knows_lets_a_policy_skip_observations() -> None:
    """Between predictions a policy does not see the observations before its last n_obs_steps; a
    subclass that acts its own way (a plugin's act_envs) is taken to see every one."""

    class OwnActing(DiffusionPolicy):
        def act_envs(self, observations):
            return super().act_envs(observations)

    shapes = {"robot0_eef_pos": [3]}
    seen = {}
    for cls in (DiffusionPolicy, OwnActing):
        policy = cls(width=16, head_dim=8, horizon=16, obs_shapes=shapes, num_inference_steps=2).eval()
        policy.normalizer.fit({"action": {"min": -torch.ones(7), "max": torch.ones(7)},
                               "robot0_eef_pos": {"min": -torch.ones(3), "max": torch.ones(3)}})
        policy.reset(seed=0)
        seen[cls] = []
        for _ in range(16):
            policy.act({"robot0_eef_pos": np.zeros(3, np.float32)})
            seen[cls].append(policy.uses_next_observation())
    # 8 actions a chunk from 2 observations: the 7th and 8th steps' next observations are seen
    assert seen[DiffusionPolicy] == [False] * 6 + [True, True] + [False] * 6 + [True, True]
    assert seen[OwnActing] == [True] * 16


def narrow_policy(lift_hdf5: Path, width: float) -> DiffusionPolicy:
    """The moving policy, told that 'object' (the cube and the gripper's offset to it) spanned only
    ``width`` of its training range: its own motion takes the scene past what it accepts."""
    policy = moving_policy(lift_hdf5)
    dm = RobomimicDataModule(path=str(lift_hdf5), horizon=16)
    stats = dm.stats()
    low, high = stats["object"]["min"], stats["object"]["max"]
    mid, half = (low + high) / 2, (high - low) / 2 * width
    policy.normalizer.fit({**stats, "object": {"min": mid - half, "max": mid + half}})
    return policy.eval()


@pytest.mark.parametrize("n_envs", [1, 2])
def test_an_episode_the_policy_refuses_to_act_in_fails_and_the_rollout_goes_on(lift_hdf5: Path, n_envs: int) -> None:
    """An early policy drives the scene where it was never shown (the cube off the table): it computes
    no action from such an observation, and that episode ends there, failed and saying why, rather than
    stopping the rollout, and the training it rolls out for, in one line (the signal study's U-DiT
    died so at its first rollout)."""
    from udit.policy import OBS_LIMIT

    policy = narrow_policy(lift_hdf5, 1 / (4 * OBS_LIMIT))
    episodes = run(policy, [3, 4], max_steps=30, n_envs=n_envs)
    assert [e.seed for e in episodes] == [3, 4] and not any(e.success for e in episodes)
    for e in episodes:
        assert e.error.startswith(f"the policy refused to act at step {e.length}: observation 'object' is far "
                                  "outside the range the policy was trained on"), e.error
        assert e.length < 30
    wide = run(moving_policy(lift_hdf5).eval(), [3], max_steps=30)
    assert wide[0].error is None and wide[0].length == 30  # the same policy, told the data's own range


def test_a_row_refused_in_lockstep_ends_its_episode_and_the_others_step_on_unchanged(lift_hdf5: Path) -> None:
    """In lockstep, one refused row must not stop, skip or shift the others: the policy takes none of
    that step's observations, the refused episode ends, and the step is taken again without it (a
    running episode's observation stands in for it, its action dropped)."""
    from udit.errors import ObservationOutOfRange
    from udit.sim.env import make_env
    from udit.sim.episode import run_episode, run_episodes

    policy = moving_policy(lift_hdf5).eval()

    class RefusesSeed4At5:
        def __init__(self) -> None:
            self.calls = 0

        def reset_envs(self, seeds: list[int]) -> None:
            self.seeds, self.calls = seeds, 0
            policy.reset_envs(seeds)

        def act_envs(self, observations: list) -> np.ndarray:
            self.calls += 1
            if self.calls == 6 and 4 in self.seeds:
                raise ObservationOutOfRange({self.seeds.index(4): "observation 'object' is made up"})
            actions = policy.act_envs(observations)
            taken.append(actions[0])
            return actions

        def reset(self, env: object, seed: int) -> None:
            self.reset_envs([seed])

        def act(self, obs: dict) -> np.ndarray:
            return self.act_envs([obs])[0]

        def uses_next_observation(self) -> bool:
            return True

    env_args, taken = policy.hparams.env_args, []
    both = run_episodes(RefusesSeed4At5(), [make_env(env_args), make_env(env_args)], "Lift", [3, 4], 12)
    assert (both[1].length, both[1].error) == (5, "the policy refused to act at step 5: observation 'object' is "
                                                   "made up")
    in_lockstep, taken = taken, []
    alone = run_episode(RefusesSeed4At5(), make_env(env_args), "Lift", 3, 12)  # seed 4 absent: never refuses
    assert (both[0].length, both[0].error, alone.length, alone.error) == (12, None, 12, None)
    np.testing.assert_allclose(np.stack(in_lockstep), np.stack(taken), atol=1e-5)  # step for step, unshifted


def test_a_cube_knocked_onto_its_side_is_a_scene_the_policy_acts_in_and_a_unit_error_is_not(lift_hdf5: Path) -> None:
    """Scripted demonstrations never tilt the cube, so the tilt's training range is a few thousandths
    wide and a cube an early policy knocks onto its side lies hundreds of those ranges out; it is an
    ordinary scene, though, and the policy acts in it (early rollouts ended refused so). The same key
    in millimetres, or 1e30, is still refused."""
    from udit.errors import ObservationOutOfRange
    from udit.policy import OBS_LIMIT
    from udit.sim.env import make_env, observation, reset

    policy = moving_policy(lift_hdf5).eval()
    env = make_env(policy.hparams.env_args)
    reset(env, 3)
    joint = env.cube.joints[0]
    qpos = env.sim.data.get_joint_qpos(joint).copy()
    qpos[3:] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]  # MuJoCo's w, x, y, z: a quarter turn about x
    env.sim.data.set_joint_qpos(joint, qpos)
    env.sim.forward()
    on_its_side = observation(env._get_observations(force_update=True))
    normalised = policy.normalizer.normalize("object", torch.as_tensor(on_its_side["object"]).float())
    assert normalised.abs().max() > OBS_LIMIT  # the old rule's measure: refused
    policy.reset(seed=0)
    assert np.isfinite(policy.act(on_its_side)).all()

    broken_tilt = on_its_side["object"].copy()
    broken_tilt[3] = 20.0  # the tilt alone, far past any quaternion: a narrow dimension's floor still bounds it
    for wrong in ({**on_its_side, "object": on_its_side["object"] * 1000},  # metres read as millimetres
                  {**on_its_side, "object": np.full_like(on_its_side["object"], 1e30)},
                  {**on_its_side, "object": broken_tilt}):
        policy.reset(seed=0)
        with pytest.raises(ObservationOutOfRange, match=r"observation 'object' is far outside the range the policy "
                                                        r"was trained on \([0-9.e+]+ half-ranges"):
            policy.act(wrong)
