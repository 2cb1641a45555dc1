"""udit.sim.fast: the cheaper controller substeps give robosuite's episodes bit for bit, and stand aside
where robosuite's classes are not the ones they reproduce."""

from __future__ import annotations

import copy
import functools
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import pytest
from test_env import robosuite_14_env_args
from test_rollout import moving_policy

import udit.sim.rollouts as rollouts
from udit.policy import DiffusionPolicy
from udit.sim import fast
from udit.sim.env import absolute_action, default_env_args, make_env, observation, reset, with_input_type
from udit.sim.tasks import get_task, success_check


def wander(seed: int):
    """A seeded, smoothed random delta action (gripper included): the arm moves about and fails."""
    rng, action = np.random.default_rng(seed), np.zeros(7)
    while True:
        action = 0.8 * action + 0.2 * rng.uniform(-1, 1, 7)
        yield action.copy()


def assert_same_step(task: str, old: Any, new: Any, old_step: tuple, new_step: tuple, where: str) -> None:
    (old_obs, old_reward, old_done, _), (new_obs, new_reward, new_done, _) = old_step, new_step
    assert list(old_obs) == list(new_obs), where
    for key in old_obs:
        assert np.array_equal(old_obs[key], new_obs[key]), f"{where}: {key}"
    assert (old_reward, old_done) == (new_reward, new_done), where
    assert np.array_equal(old.sim.get_state().flatten(), new.sim.get_state().flatten()), where
    assert np.array_equal(old.sim.data.ctrl, new.sim.data.ctrl), where
    solved = success_check(task)
    assert solved(old) == solved(new), where


def envs(env_args: dict) -> tuple[Any, Any]:
    old, new = make_env(env_args, fast=False), make_env(env_args)
    assert not getattr(old, "udit_fast_steps", False) and new.udit_fast_steps
    return old, new


@pytest.mark.parametrize(("task", "seeds", "steps"), [("Lift", (0, 7), 40), ("PickPlaceCan", (3,), 30)])
def test_wandering_arm_steps_as_robosuite_does(task: str, seeds: tuple[int, ...], steps: int) -> None:
    old, new = envs(default_env_args(task))
    with mock.patch.object(fast._Plan, "control", autospec=True, side_effect=fast._Plan.control) as substeps:
        for seed in seeds:
            assert all(np.array_equal(v, reset(new, seed)[k]) for k, v in reset(old, seed).items())
            for t, action in zip(range(steps), wander(seed), strict=False):
                assert_same_step(task, old, new, old.step(action), new.step(action), f"{task} seed {seed} step {t}")
    assert substeps.call_count == 24 * steps * len(seeds)  # every substep but each control step's first


@pytest.mark.parametrize("task", ["Lift", pytest.param("PickPlaceCan", marks=pytest.mark.slow)])
def test_expert_episode_steps_as_robosuite_does_to_its_success(task: str) -> None:
    old, new = envs(default_env_args(task))
    expert = get_task(task).expert()
    obs = reset(old, 11)
    reset(new, 11)
    expert.reset(old, 11)
    for t in range(get_task(task).max_steps):
        action = expert.act(obs)
        old_step, new_step = old.step(action), new.step(action)
        assert_same_step(task, old, new, old_step, new_step, f"{task} step {t}")
        obs = observation(old_step[0])
        if success_check(task)(old):
            break
    assert success_check(task)(new), f"the expert did not solve {task} in its budget"


def test_absolute_actions_step_as_robosuite_does() -> None:
    """input_type=absolute, driven by the absolute form of a wandering delta episode."""
    driver = make_env(default_env_args("Lift"), fast=False)
    old, new = envs(with_input_type(default_env_args("Lift"), "absolute"))
    for env in (driver, old, new):
        reset(env, 5)
    for t, action in zip(range(30), wander(5), strict=False):
        driver.step(action)
        goal = absolute_action(driver, action)
        assert_same_step("Lift", old, new, old.step(goal), new.step(goal), f"absolute step {t}")


@pytest.mark.parametrize("control_delta", [True, False])
def test_robomimic_published_env_args_take_the_cheaper_substeps(control_delta: bool) -> None:
    """robosuite 1.4 env_args, as robomimic's files store them, upgraded by udit: the same OSC arm."""
    old, new = envs(robosuite_14_env_args(control_delta))
    reset(old, 4), reset(new, 4)
    start = np.concatenate([new.robots[0].part_controllers["right"].goal_pos, [0, 0, 0, 0]])
    with mock.patch.object(fast._Plan, "control", autospec=True, side_effect=fast._Plan.control) as substeps:
        for t, action in zip(range(10), wander(4), strict=False):
            action = action if control_delta else start + 0.1 * action  # absolute: near the arm's start pose
            assert_same_step("Lift", old, new, old.step(action), new.step(action), f"robosuite 1.4 step {t}")
    assert substeps.call_count == 24 * 10


def test_hard_resets_rebuild_the_plan_on_the_new_simulator() -> None:
    env_args = copy.deepcopy(default_env_args("Lift"))
    env_args["env_kwargs"]["hard_reset"] = True
    old, new = envs(env_args)
    for seed in (1, 2):
        reset(old, seed), reset(new, seed)
        for t, action in zip(range(15), wander(seed), strict=False):
            assert_same_step("Lift", old, new, old.step(action), new.step(action), f"hard reset {seed} step {t}")


def test_an_interpolating_arm_runs_robosuites_own_substeps() -> None:
    """An OSC arm that interpolates its goal over the substeps is not one udit.sim.fast reproduces."""
    env_args = copy.deepcopy(default_env_args("Lift"))
    env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]["interpolation"] = "linear"
    old, new = envs(env_args)
    reset(old, 0), reset(new, 0)
    with mock.patch.object(fast._Plan, "control", autospec=True) as substeps:
        for t, action in zip(range(10), wander(0), strict=False):
            assert_same_step("Lift", old, new, old.step(action), new.step(action), f"interpolating step {t}")
    substeps.assert_not_called()


def test_removed_fast_steps_are_robosuites_again() -> None:
    env = make_env(default_env_args("Lift"))
    fast.remove(env)
    assert not env.udit_fast_steps and "_pre_action" not in vars(env) and "_update_observables" not in vars(env)


@pytest.fixture(scope="module")
def policy(lift_hdf5: Path) -> DiffusionPolicy:
    return moving_policy(lift_hdf5).eval()


def test_rollout_outcomes_are_the_same_on_both_paths(policy: DiffusionPolicy) -> None:
    def outcomes() -> list[tuple]:
        result = rollouts.roll_out(policy, policy.hparams.env_args, [20, 21], max_steps=30)
        return [(e.seed, e.success, e.total_reward, e.length, e.error) for e in result.episodes]

    with mock.patch.object(rollouts, "make_env", functools.partial(make_env, fast=False)):
        before = outcomes()
    with mock.patch.object(fast._Plan, "control", autospec=True, side_effect=fast._Plan.control) as substeps:
        assert outcomes() == before
    assert substeps.call_count == 24 * 30 * 2
