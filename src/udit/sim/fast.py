"""Cheaper robosuite control steps that compute the very same floats.

A 20 Hz robosuite control step is 25 physics substeps, and before each substep robosuite runs its
controller stack in Python: the environment's and the robot's action-size checks (each rebuilding
the action limits from every part controller), the composite controller's base-pose lookup (twice),
the OSC arm's state update (six site-Jacobian evaluations, one per value wanted, each after a name
lookup) and torque law, the gripper's, and then every observable's sampling clock. On a CPU that is
most of a low-dim episode's time, more than the physics itself.

:func:`apply` replaces, on one environment, the 24 substeps that follow a control step's first one
(where robosuite's own code still runs: checks, goal setting, the per-action bookkeeping) with the
same array operations on the same arrays in the same order, without the per-call lookups, checks
and repeats: each Jacobian is evaluated once for both its halves, each site id is looked up once a
control step, and the observables' clocks advance inline, calling robosuite only when one samples.
Nothing numerical is re-derived, so states, observations and rewards are bit-for-bit robosuite's
(tests/test_sim_fast.py holds it). It applies only where robosuite's classes are the ones it was
written against (one fixed-base robot, the BASIC composite controller, OSC arms without interpolators,
simple grippers, robosuite 1.5's step loop); anything else, checked again at every control step, runs
robosuite's own path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


def apply(env: Any) -> bool:
    """Give ``env`` the cheaper substeps where its classes allow; returns whether it did."""
    import robosuite
    from robosuite.environments.base import MujocoEnv
    from robosuite.environments.robot_env import RobotEnv
    from robosuite.utils.observables import Observable

    cls = type(env)
    if not robosuite.__version__.startswith("1.5.") or not isinstance(env, RobotEnv):
        return False
    # The substep loop, and which substep is a policy step, are MujocoEnv.step's; the control is RobotEnv's.
    if (cls.step is not MujocoEnv.step or cls._pre_action is not RobotEnv._pre_action
            or cls._update_observables is not MujocoEnv._update_observables):
        return False
    plans: list[_Plan | None] = [None]

    def pre_action(action: Any, policy_step: bool = False) -> None:
        plan = plans[0]
        if policy_step or plan is None or not plan.current(env):
            RobotEnv._pre_action(env, action, policy_step)
            # The plan is rebuilt once a control step, after robosuite's own step has set the goals,
            # so a reset, a reloaded controller or a new sim never meets a stale one.
            plans[0] = _plan(env) if policy_step else None
            return
        plan.control()

    def update_observables(force: bool = False) -> None:
        if force:
            MujocoEnv._update_observables(env, force=True)
        else:
            _advance_observables(env, Observable)

    env._pre_action = pre_action
    env._update_observables = update_observables
    env.udit_fast_steps = True
    return True


def remove(env: Any) -> None:
    """Put robosuite's own substeps back on an env :func:`apply` changed."""
    for name in ("_pre_action", "_update_observables"):
        env.__dict__.pop(name, None)
    env.udit_fast_steps = False


@dataclass
class _Plan:
    """One control step's view of the robot: its controllers, each part's substep, the actuator ranges."""

    sim: Any
    composite: Any
    bases: list[tuple[Any, int]]  # (arm controller, its base site id), in update_state's order
    parts: list[tuple[str, Callable[[Any], np.ndarray]]]  # enabled part -> its substep, in the composite's order
    actuators: dict[str, tuple[Any, np.ndarray, np.ndarray]]  # part -> (ctrl index, low, high)

    def current(self, env: Any) -> bool:
        robot = env.robots[0]
        return robot.composite_controller is self.composite and robot.sim is self.sim

    def control(self) -> None:
        """FixedBaseRobot.control for a substep that is not a policy step, in robosuite's order."""
        data = self.sim.data._data
        for arm, site in self.bases:  # update_state (robosuite runs it twice; it only copies)
            arm.update_origin(np.array(data.site_xpos[site]), np.array(data.site_xmat[site].reshape([3, 3])))
        applied = self.composite._applied_action_dict
        applied.clear()
        for name, run in self.parts:
            applied[name] = run(data)
        ctrl = data.ctrl
        for name, torques in applied.items():
            index, low, high = self.actuators[name]
            ctrl[index] = np.clip(torques, low, high)


def _plan(env: Any) -> _Plan | None:
    """The plan for ``env``'s robot as it stands, or None where robosuite's path must run."""
    from robosuite.controllers.composite.composite_controller import CompositeController
    from robosuite.controllers.parts.arm.osc import OperationalSpaceController
    from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
    from robosuite.robots.fixed_base_robot import FixedBaseRobot

    if len(env.robots) != 1 or not env.lite_physics:
        return None
    robot = env.robots[0]
    composite = robot.composite_controller
    if type(robot) is not FixedBaseRobot or type(composite) is not CompositeController:
        return None
    model = robot.sim.model
    bases = []
    for arm in composite.arms:
        controller = composite.part_controllers.get(arm)
        if type(controller) is not OperationalSpaceController:
            return None
        bases.append((controller, _base_site(controller, model)))
    parts, actuators = [], {}
    for name, controller in composite.part_controllers.items():
        if type(controller) is OperationalSpaceController and _plain_osc(controller):
            run = _osc_substep(controller, model)
        elif type(controller) is SimpleGripController and controller.interpolator is None:
            if controller.goal_qvel is None:
                return None  # robosuite sets a first goal inside run_controller
            run = _grip_substep(controller)
        else:
            return None
        if robot._enabled_parts.get(name, False):
            parts.append((name, run))
            index = _index(robot._ref_actuators_indexes_dict[name])
            actuators[name] = (index, model.actuator_ctrlrange[index, 0], model.actuator_ctrlrange[index, 1])
    return _Plan(robot.sim, composite, bases, parts, actuators)


def _index(indexes: Any) -> Any:
    """robosuite's list of array indexes as a slice where it is a run (the same elements, without
    turning the list into an index array at every use), else as an index array."""
    indexes = np.asarray(indexes, dtype=np.intp)
    if indexes.ndim == 1 and len(indexes) and np.array_equal(indexes, np.arange(indexes[0], indexes[0] + len(indexes))):
        return slice(int(indexes[0]), int(indexes[0]) + len(indexes))
    return indexes


def _base_site(osc: Any, model: Any) -> int:
    """The site the composite controller and the arm take the arm's base pose and velocity from."""
    return model.site_name2id(f"{osc.naming_prefix}{osc.part_name}_center")


def _plain_osc(osc: Any) -> bool:
    """An OSC arm whose substeps :func:`_osc_substep` reproduces: one site, no interpolation, no forward."""
    return (osc.interpolator_pos is None and osc.interpolator_ori is None and osc.num_ref_sites == 1
            and isinstance(osc.ref_name, str) and osc.lite_physics and osc.input_ref_frame in ("base", "world"))


def _osc_substep(osc: Any, model: Any) -> Callable[[Any], np.ndarray]:
    """OperationalSpaceController.run_controller, state update included, for an arm without interpolators:
    robosuite's arithmetic term by term, with the site ids and indexes looked up once, each Jacobian
    evaluated once for both its halves (robosuite evaluates one per half, each into fresh zeros: the same
    values), and robosuite's own numba kernels."""
    import mujoco
    from robosuite.controllers.parts.arm import osc as osc_module

    orientation_error, opspace_matrices = osc_module.orientation_error, osc_module.opspace_matrices
    nullspace_torques, jac_site, full_mass = osc_module.nullspace_torques, mujoco.mj_jacSite, mujoco.mj_fullM
    mj_model, nv = model._model, model.nv
    site, base_site = model.site_name2id(osc.ref_name), _base_site(osc, model)
    qpos, qvel = _index(osc.qpos_index), _index(osc.qvel_index)
    base_frame = osc.input_ref_frame == "base"
    jacp, jacr, base_jacp, base_jacr = (np.zeros((3, nv)) for _ in range(4))  # mj_jacSite overwrites them whole
    rows = osc.J_pos.shape[0]

    def mass_block(mass: np.ndarray) -> np.ndarray:
        if isinstance(qvel, slice):  # robosuite's mass[list, :][:, list] is Fortran-ordered: so is this copy
            return np.asfortranarray(mass[qvel, qvel])
        return mass[qvel, :][:, qvel]

    def substep(data: Any) -> np.ndarray:
        if osc.new_update:  # Controller.update with lite physics: no forward
            osc.ref_pos[:] = data.site_xpos[site]
            osc.ref_ori_mat[:, :] = data.site_xmat[site].reshape([3, 3])
            jac_site(mj_model, data, jacp, jacr, site)
            osc.ref_pos_vel[:] = np.dot(jacp, data.qvel)
            osc.ref_ori_vel[:] = np.dot(jacr, data.qvel)
            osc.J_pos[:, :] = jacp[:, qvel]
            osc.J_ori[:, :] = jacr[:, qvel]
            osc.J_full[:rows] = osc.J_pos
            osc.J_full[rows:] = osc.J_ori
            osc.joint_pos = np.array(data.qpos[qpos])
            osc.joint_vel = np.array(data.qvel[qvel])
            mass = np.ndarray(shape=(nv, nv), dtype=np.float64, order="C")
            full_mass(mj_model, mass, data.qM)
            osc.mass_matrix = mass_block(mass)
            osc.new_update = False
        if base_frame:
            desired_pos = osc.origin_pos + np.dot(osc.origin_ori, osc.goal_pos)
            desired_ori = np.dot(osc.origin_ori, osc.goal_ori)
        else:
            desired_pos, desired_ori = osc.goal_pos, osc.goal_ori
        ori_error = orientation_error(desired_ori, osc.ref_ori_mat)
        position_error = desired_pos - osc.ref_pos
        jac_site(mj_model, data, base_jacp, base_jacr, base_site)
        kp, kd = osc.kp, osc.kd
        force = np.multiply(position_error, kp[0:3]) + np.multiply(-(osc.ref_pos_vel - np.dot(base_jacp, data.qvel)),
                                                                   kd[0:3])
        torque = np.multiply(ori_error, kp[3:6]) + np.multiply(-(osc.ref_ori_vel - np.dot(base_jacr, data.qvel)),
                                                               kd[3:6])
        lambda_full, lambda_pos, lambda_ori, nullspace = opspace_matrices(osc.mass_matrix, osc.J_full, osc.J_pos,
                                                                          osc.J_ori)
        if osc.uncoupling:
            wrench = np.concatenate([np.dot(lambda_pos, force), np.dot(lambda_ori, torque)])
        else:
            wrench = np.dot(lambda_full, np.concatenate([force, torque]))
        torques = np.dot(osc.J_full.T, wrench) + data.qfrc_bias[qvel]
        torques += nullspace_torques(osc.mass_matrix, nullspace, osc.initial_joint, osc.joint_pos, osc.joint_vel)
        osc.torques = torques
        osc.new_update = True
        return torques

    return substep


def _grip_substep(grip: Any) -> Callable[[Any], np.ndarray]:
    """SimpleGripController.run_controller without an interpolator, its goal already set."""
    qpos, qvel = _index(grip.qpos_index), _index(grip.qvel_index)
    ranges = np.stack([grip.actuator_min, grip.actuator_max], axis=-1)
    bias, weight = 0.5 * (ranges[:, 1] + ranges[:, 0]), 0.5 * (ranges[:, 1] - ranges[:, 0])

    def substep(data: Any) -> np.ndarray:
        if grip.new_update:
            grip.joint_pos = np.array(data.qpos[qpos])
            grip.joint_vel = np.array(data.qvel[qvel])
            grip.new_update = False
        grip.vels = bias + weight * grip.goal_qvel if grip.use_action_scaling else np.array(grip.goal_qvel)
        grip.new_update = True
        return grip.vels

    return substep


def _advance_observables(env: Any, plain: type) -> None:
    """MujocoEnv._update_observables: each observable's clock moves on by a substep, and robosuite's
    Observable.update runs only for the ones that would sample or wrap their clock now."""
    dt, cache = env.model_timestep, env._obs_cache
    for observable in env._observables.values():
        if type(observable) is plain and observable._enabled:
            elapsed = observable._time_since_last_sample + dt
            period = observable._sampling_timestep
            if elapsed < period and (observable._sampled or period - observable._current_delay < elapsed):
                observable._time_since_last_sample = elapsed
                continue
        observable.update(timestep=dt, obs_cache=cache, force=False)
