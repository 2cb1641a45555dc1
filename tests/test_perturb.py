"""Robustness conditions (udit.sim.perturb): the paper's weak light, darkness, similar-coloured
distractors and changed table, as seeded perturbations of the simulated scene. Each one must change
what the cameras see, leave the physics alone (distractors aside, which start clear of everything),
and give the same scene for the same seed every time, or a robustness table measures noise."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from udit.errors import UditError
from udit.sim.env import default_env_args, make_env, reset
from udit.sim.episode import run_episode
from udit.sim.experts import LiftExpert
from udit.sim.perturb import (
    DISTRACTOR_CLEARANCE,
    check_applies,
    parse,
    perturbed,
    support_geom,
)
from udit.sim.preview import contact_sheet
from udit.sim.rollouts import episodes_in_workers

CAMERAS = ["agentview", "robot0_eye_in_hand"]
CONDITIONS = ["lighting=weak", "lighting=dark", "lighting=0.6", "distractors=3", "distractors=2:similar:box",
              "distractors=1:blue:ball", "table=random", "table=green", "floor=red", "camera=small", "camera=0.04"]
# Conditions that change every camera's first frame (distractors may stand outside the wrist view).
EVERY_CAMERA = [c for c in CONDITIONS if not c.startswith(("distractors", "floor"))]


def image_args(task: str = "Lift", size: int = 48) -> dict:
    return default_env_args(task, cameras=CAMERAS, image_size=size)


def first_frames(env_args: dict, seed: int) -> dict[str, np.ndarray]:
    env = make_env(env_args)
    try:
        obs = reset(env, seed)
        return {c: obs[f"{c}_image"] for c in CAMERAS}
    finally:
        env.close()


def rollout_states(env_args: dict, seed: int, n_steps: int = 12) -> tuple[dict[str, np.ndarray], list[float]]:
    """The robot's and task objects' joint positions after n_steps fixed random actions, and the rewards."""
    env = make_env(env_args)
    try:
        reset(env, seed)
        actions = np.random.default_rng(7).uniform(-0.6, 0.6, size=(n_steps, 7))
        rewards = [float(env.step(a)[1]) for a in actions]
        return joint_positions(env), rewards
    finally:
        env.close()


def joint_positions(env) -> dict[str, np.ndarray]:
    """qpos of every joint that is not a distractor's, by name."""
    m, d = env.sim.model._model, env.sim.data._data
    out = {}
    for j in range(m.njnt):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        if name and not name.startswith("udit_distractor"):
            size = {0: 7, 1: 4}.get(int(m.jnt_type[j]), 1)
            out[name] = d.qpos[m.jnt_qposadr[j]: m.jnt_qposadr[j] + size].copy()
    return out


@pytest.fixture(scope="module")
def plain() -> dict[str, np.ndarray]:
    """The unperturbed scene's first frames at seed 11, which every condition is compared with."""
    return first_frames(image_args(), 11)


@pytest.mark.slow
@pytest.mark.parametrize("condition", CONDITIONS)
def test_each_condition_changes_the_camera_images_and_repeats_exactly(condition: str, plain: dict) -> None:
    once = first_frames(perturbed(image_args(), [condition]), 11)
    twice = first_frames(perturbed(image_args(), [condition]), 11)
    changed = {c: float(np.abs(once[c].astype(int) - plain[c].astype(int)).mean()) for c in CAMERAS}
    assert changed["agentview"] > 0.5, changed
    if condition in EVERY_CAMERA:
        assert min(changed.values()) > 0.5, changed
    for c in CAMERAS:
        np.testing.assert_array_equal(once[c], twice[c])
    # Another seed draws another scene (lighting jitter, colours, poses); a fixed colour may repeat.
    if condition in ("lighting=weak", "distractors=3", "table=random", "camera=small"):
        other = first_frames(perturbed(image_args(), [condition]), 12)
        assert not np.array_equal(other["agentview"], once["agentview"])


@pytest.mark.slow
def test_visual_conditions_leave_the_physics_of_the_scene_alone() -> None:
    states, rewards = rollout_states(image_args(size=32), 5)
    for condition in ["lighting=dark", "table=random", "floor=red", "camera=large",
                      "lighting=weak+table=blue+camera=small"]:
        perturbed_states, perturbed_rewards = rollout_states(perturbed(image_args(size=32), [condition]), 5)
        assert perturbed_states.keys() == states.keys()
        for name, qpos in states.items():
            np.testing.assert_array_equal(perturbed_states[name], qpos, err_msg=f"{condition}: {name}")
        assert perturbed_rewards == rewards, condition


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Lift", "Stack", "PickPlaceCan", "NutAssemblySquare"])
def test_distractors_start_clear_of_everything_and_leave_the_task_scene_where_it_was(task: str) -> None:
    args = default_env_args(task)
    plain, env = make_env(args), make_env(perturbed(args, ["distractors=4"]))
    try:
        m, d = env.sim.model._model, env.sim.data._data
        support = support_geom(env)
        own = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for o in env.udit_distractors for g in o.contact_geoms]
        for seed in range(12 if task == "Lift" else 6):
            reset(plain, seed)
            reset(env, seed)
            # The robot and the task objects start exactly where they start without distractors.
            start = joint_positions(plain)
            for name, qpos in joint_positions(env).items():
                np.testing.assert_array_equal(qpos, start[name], err_msg=f"{name}, seed {seed}")
            # No distractor touches anything but the surface it stands on, nor comes within the clearance.
            for c in d.contact[: d.ncon]:
                pair = {int(c.geom1), int(c.geom2)}
                if pair & set(own):
                    assert pair - set(own) <= {support}, f"seed {seed}: distractor touches geom {pair - set(own)}"
            for g in own:
                for o in range(m.ngeom):
                    if o == support or o in own or m.geom_type[o] == mujoco.mjtGeom.mjGEOM_PLANE:
                        continue
                    if m.geom_contype[o] | m.geom_conaffinity[o]:
                        # distmax = the clearance: it reports the clearance for a pair farther apart
                        # (with a larger distmax MuJoCo's box-box distance can report 0 for 12 cm).
                        gap = mujoco.mj_geomDistance(m, d, g, o, DISTRACTOR_CLEARANCE, None)
                        assert gap >= DISTRACTOR_CLEARANCE - 1e-9, f"seed {seed}: {gap:.4f} m from geom {o}"
            # And they stand on the surface (within the millimetre they are dropped from), in reach.
            for obj in env.udit_distractors:
                body = m.body(obj.root_body)
                assert d.xpos[body.id][2] > d.geom_xpos[support][2]
    finally:
        plain.close()
        env.close()


@pytest.mark.slow
def test_similar_distractors_wear_the_task_objects_material() -> None:
    env = make_env(perturbed(image_args(), ["distractors=3:similar"]))
    try:
        reset(env, 0)
        m = env.sim.model._model
        cube = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, env.cube.visual_geoms[0])
        for obj in env.udit_distractors:
            for name in obj.visual_geoms:
                g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
                assert m.geom_matid[g] == m.geom_matid[cube] >= 0
    finally:
        env.close()


@pytest.mark.slow
def test_the_same_seed_and_condition_give_the_same_outcomes_in_any_process() -> None:
    # Lift's scripted expert, whose path to the cube distractors may block: the episodes seeded alike
    # end alike, here and in worker processes, each with its own perturbed environment.
    args = perturbed(default_env_args("Lift"), ["distractors=5:box"])
    seeds = [0, 1, 2]
    env = make_env(args)
    try:
        here = [run_episode(LiftExpert(), env, "Lift", s, 150) for s in seeds]
        again = [run_episode(LiftExpert(), env, "Lift", s, 150) for s in reversed(seeds)][::-1]
    finally:
        env.close()
    workers = list(episodes_in_workers(LiftExpert, args, seeds, 150, n_workers=2, start_method="spawn"))
    outcome = [(e.success, e.length, e.total_reward) for e in here]
    assert [(e.success, e.length, e.total_reward) for e in again] == outcome
    assert [(e.success, e.length, e.total_reward) for e in workers] == outcome


@pytest.mark.slow
def test_contact_sheet_shows_every_condition_from_every_camera() -> None:
    size, conditions = 40, [["lighting=dark"], ["distractors=3"], ["table=blue", "camera=small"]]
    sheet = contact_sheet(image_args(size=size), conditions, seed=3, size=size)
    label = (sheet.shape[0] - 4 * size) // 5
    assert sheet.shape == (label + 4 * (size + label), 2 * size, 3)
    rows = [sheet[label + r * (size + label) + label: label + (r + 1) * (size + label)] for r in range(4)]
    for r, condition in enumerate([[], *conditions]):
        env = make_env(perturbed(image_args(size=size), condition))
        try:
            reset(env, 3)
            from udit.sim.env import render

            expected = np.concatenate([render(env, c, size) for c in CAMERAS], axis=1)
        finally:
            env.close()
        np.testing.assert_array_equal(rows[r], expected, err_msg=str(condition))
        if r:
            assert np.abs(rows[r].astype(int) - rows[0].astype(int)).mean() > 0.5, condition


@pytest.mark.parametrize("spec, message", [
    ("lighting", "expected kind=value"),
    ("lights=weak", "unknown kind 'lights'"),
    ("lighting=dim", "expected normal, weak, dark or an intensity factor"),
    ("lighting=3", "intensity factor in (0, 2]"),
    ("camera=far", "small, large or a shift in metres"),
    ("distractors=0", "N in 1..10"),
    ("distractors=two", "N in 1..10"),
    # What str.isdigit, int() and float() take beyond the digits 0-9: '²' was an int() traceback.
    ("distractors=\u00b2", "N in 1..10, got '\u00b2'"),
    ("distractors=\u0663", "N in 1..10"),
    ("distractors=\uff13:red", "N in 1..10"),
    ("lighting=\u0660.\u0665", "an intensity factor in (0, 2]"),
    ("camera=0.0_2", "a shift in metres in (0, 0.2]"),
    ("lighting=nan", "an intensity factor in (0, 2]"),
    ("camera=inf", "a shift in metres in (0, 0.2]"),
    ("distractors=2:mauve", "unknown colour 'mauve'"),
    ("table=mauve", "unknown colour 'mauve'"),
    ("table=similar", "unknown colour 'similar'"),
    ("lighting=weak+lighting=dark", "lighting is given twice"),
    ("distractors=3:red:blue", "one colour for the distractors, got red and blue"),
    ("distractors=3:box:ball", "one shape for the distractors, got box and ball"),
    ("", "an empty perturbation"),
    ("+", "an empty perturbation"),
    ("lighting=weak+", "an empty perturbation"),
])
def test_a_bad_condition_is_one_line_naming_it(spec: str, message: str) -> None:
    with pytest.raises(UditError, match=message.replace("(", r"\(").replace(")", r"\)")) as info:
        parse([spec])
    assert "\n" not in str(info.value)


def test_conditions_are_recorded_canonically_and_combine() -> None:
    args = perturbed(default_env_args("Lift"), ["lighting = weak", "distractors=2:box+table=red"])
    assert args["perturb"] == ["lighting=weak", "distractors=2:box", "table=red"]
    assert "perturb" not in perturbed(args, None)  # no condition: the plain env_args
    assert [p.kind for p in parse(args["perturb"])] == ["lighting", "distractors", "table"]
    # One condition, one text (its draws are seeded by it): spellings of the same condition agree.
    same = [["lighting=0.35", "lighting=.35", "lighting=weak"], ["camera=0.02", "camera=small"],
            ["lighting=0.5", "lighting=.50"], ["distractors=03:box:red", "distractors=3:red:box"],
            ["distractors=3:random:mixed", "distractors=3"]]
    for spellings in same:
        assert len({parse(s)[0].spec for s in spellings}) == 1, spellings
    assert parse("distractors=3:box:red")[0].spec == "distractors=3:red:box"


def test_a_visual_condition_is_refused_for_a_policy_that_sees_no_camera() -> None:
    # Whatever the environment renders: a low-dim policy of a camera dataset sees no image either.
    for env_args in (default_env_args("Lift"), image_args()):
        for spec in ["lighting=dark", "table=red", "floor=blue", "camera=small"]:
            with pytest.raises(UditError, match="acts on no camera image"):
                check_applies(perturbed(env_args, [spec]), "the checkpoint", [])
        check_applies(perturbed(env_args, ["distractors=3"]), "the checkpoint", [])  # physical: it applies
    with pytest.raises(UditError, match="Door's table has no room"):
        check_applies(perturbed(default_env_args("Door"), ["distractors=1"]), "the checkpoint", [])
    check_applies(perturbed(image_args(), ["lighting=dark"]), "the checkpoint", ["agentview_image"])


@pytest.mark.slow
def test_rollouts_add_perturbed_evaluations_on_the_same_seeds(lift_hdf5, tmp_path) -> None:
    from test_cli import tiny

    from udit.training.cli import UditCLI

    runs = tmp_path / "runs"
    cli = UditCLI(tiny(lift_hdf5, runs, "--trainer.max_steps", "4", "--rollout.n_episodes", "2",
                       "--rollout.max_steps", "12", "--rollout.n_videos", "0", "--wandb.mode", "disabled",
                       "--rollout.perturb", "[distractors=3, distractors=2:similar:box]"))
    record = json.loads((runs / "version_0" / "rollouts.jsonl").read_text().splitlines()[-1])
    assert list(record["conditions"]) == ["distractors=3", "distractors=2:similar:box"]
    for condition in record["conditions"].values():
        assert [e["seed"] for e in condition["episodes"]] == [e["seed"] for e in record["episodes"]]
    logged = set(cli.trainer.logged_metrics)
    assert {"rollout/distractors=3/success_rate", "rollout/distractors=2:similar:box/success_rate"} <= logged


def test_fit_refuses_a_rollout_condition_its_policy_cannot_see_before_training(lift_hdf5, tmp_path, capsys) -> None:
    from udit.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(tmp_path),
              "--rollout.perturb", "[lighting=dark]", "--wandb.mode", "disabled"])
    assert exit_info.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert "lighting=dark: changes only camera images" in err[-1] and not (tmp_path / "version_0").exists()


def test_fit_refuses_a_video_rate_its_task_cannot_keep_before_training(lift_hdf5, tmp_path, capsys) -> None:
    from udit.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(tmp_path),
              "--rollout.video_fps", "3", "--wandb.mode", "disabled"])
    assert exit_info.value.code == 2 and not (tmp_path / "version_0").exists()
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "udit: error: --rollout.video_fps 3: must divide Lift's control frequency, 20 Hz (1, 2, 4, 5, 10, 20)")


@pytest.mark.slow
def test_udit_eval_draws_the_contact_sheet_and_evaluates_under_the_condition(tmp_path, udit_here) -> None:
    import imageio.v3 as iio
    import torch
    from test_export import OBS, fitted, save

    from udit.policy import DiffusionPolicy

    torch.manual_seed(0)
    image = fitted(DiffusionPolicy(obs_shapes={"agentview_image": [32, 32, 3], "robot0_eef_pos": [3]},
                                   obs_encoder="small_cnn", obs_encoder_kwargs={"crop": 28}, width=16, head_dim=8,
                                   num_inference_steps=2,
                                   env_args=default_env_args("Lift", cameras=["agentview"], image_size=32)))
    ckpt = save(image, tmp_path / "image.ckpt")
    # The picture alone: no episode runs, and --out (which would hold nothing) is refused.
    done = udit_here("eval", "--ckpt_path", str(ckpt), "--n_episodes", "0", "--perturb", "lighting=dark",
                     "--perturb", "distractors=2", "--contact_sheet", "sheet.png", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    sheet = iio.imread(tmp_path / "sheet.png")
    assert sheet.shape[1] == 160 and "4 conditions x 1 cameras" in done.stdout  # none, dark, distractors, both
    refused = udit_here("eval", "--ckpt_path", str(ckpt), "--n_episodes", "0", "--perturb", "lighting=dark",
                        "--contact_sheet", "other.png", "--out", "r.json", cwd=tmp_path)
    assert refused.returncode == 2 and "--n_episodes 0 runs no episode" in refused.stderr
    assert not (tmp_path / "other.png").exists()

    done = udit_here("eval", "--ckpt_path", str(ckpt), "--n_episodes", "2", "--max_steps", "8", "--perturb",
                     "lighting=weak+camera=small", "--out", "weak.json", cwd=tmp_path)
    assert done.returncode == 0 and "under lighting=weak+camera=small" in done.stdout, done.stderr
    assert json.loads((tmp_path / "weak.json").read_text())["perturb"] == ["lighting=weak", "camera=small"]

    low_dim = save(fitted(DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8,
                                          env_args=default_env_args("Lift", cameras=["agentview"], image_size=32))),
                   tmp_path / "low_dim.ckpt")
    refused = udit_here("eval", "--ckpt_path", str(low_dim), "--n_episodes", "1", "--perturb", "table=red",
                        cwd=tmp_path)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1
    assert "--perturb table=red: changes only camera images" in refused.stderr and "acts on no camera" in refused.stderr


# What the conditions draw (lights, materials, camera poses, every joint after reset) at two seeds,
# as one digest per SCENE_VERSION. Cached robustness evaluations record the version they were drawn
# in and are reused while it holds, so a change to what a condition does must come with a new one.
SCENE_DIGESTS = {1: "6411ad86e09c73dcc81bb4c20f81e39e48c477c54f6a3a5d4154e324f70308c3"}


def scene_digest() -> str:
    import hashlib

    digest = hashlib.sha256()
    for condition in CONDITIONS:
        env = make_env(perturbed(image_args(size=16), [condition]))
        try:
            for seed in (0, 1):
                reset(env, seed)
                m, d = env.sim.model._model, env.sim.data._data
                for values in (m.light_diffuse, m.light_specular, m.light_ambient, m.vis.headlight.diffuse,
                               m.cam_pos, m.cam_quat, m.mat_rgba, m.geom_rgba, d.qpos):
                    # rounded, so the digest is the scene's and not the last bit of its arithmetic
                    digest.update((np.round(np.asarray(values, np.float64), 4) + 0.0).tobytes())
        finally:
            env.close()
    return digest.hexdigest()


@pytest.mark.slow
def test_a_change_to_what_the_conditions_draw_comes_with_a_new_scene_version() -> None:
    from udit.sim.perturb import SCENE_VERSION

    assert scene_digest() == SCENE_DIGESTS.get(SCENE_VERSION), (
        "the scenes the conditions draw have changed: raise udit.sim.perturb.SCENE_VERSION (evaluations "
        "cached under the old one are then made again) and record the new digest in SCENE_DIGESTS")
