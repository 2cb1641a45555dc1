"""Trust: nothing from a checkpoint runs as code, and a broken policy is an error, not bad luck."""

from __future__ import annotations

import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from udit.checkpoints import load_policy
from udit.errors import UditError
from udit.policy import DiffusionPolicy
from udit.sim.env import default_env_args
from udit.sim.episode import run_episode
from udit.sim.rollouts import roll_out


class Payload:
    """Unpickling this object would create ``marker``: the proof that a checkpoint ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (Path.touch, (self.marker,))


def small_checkpoint(path: Path, **extra: Any) -> Path:
    policy = DiffusionPolicy(obs_shapes={"object": [10]}, width=16, head_dim=8)
    torch.save({"state_dict": policy.state_dict(), "hyper_parameters": dict(policy.hparams), **extra}, path)
    return path


def test_a_pickled_payload_in_a_checkpoint_is_refused_and_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    evil = tmp_path / "evil.ckpt"
    with open(evil, "wb") as f:
        pickle.dump({"state_dict": {}, "hyper_parameters": {}, "policy_class": Payload(marker)}, f)
    before = evil.read_bytes()
    done = subprocess.run([sys.executable, "-m", "udit.cli", "eval", "--ckpt_path", str(evil)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"udit: error: {evil}: not a udit checkpoint (it holds objects other than tensors and plain data, "
        "which udit does not load; nothing in it was run)"]
    assert not marker.exists() and evil.read_bytes() == before


@pytest.mark.parametrize("name", ["os.system", "subprocess.Popen", "udit.training.cli.UditCLI", "Policy"])
def test_the_policy_class_is_looked_up_among_udit_policies_never_imported(name: str, tmp_path: Path) -> None:
    path = small_checkpoint(tmp_path / "p.ckpt", policy_class=name)
    with pytest.raises(UditError, match=rf"saved from '{name}', which is not one of udit's policies"):
        load_policy(path)


def test_a_udit_checkpoint_loads_with_weights_only(tmp_path: Path) -> None:
    path = small_checkpoint(tmp_path / "p.ckpt", policy_class="udit.policy.DiffusionPolicy")
    policy = load_policy(path)
    assert isinstance(policy, DiffusionPolicy) and not policy.training


class Broken:
    """An agent whose ``act`` raises, as a policy with a bug would."""

    def reset(self, env: Any, seed: int) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        raise IndexError("tensor index out of range")


class NaNs(Broken):
    def act(self, obs: dict) -> np.ndarray:
        return np.full(7, np.nan, dtype=np.float32)


class Still(Broken):
    def act(self, obs: dict) -> np.ndarray:
        return np.zeros(7, dtype=np.float32)


@pytest.fixture(scope="module")
def env() -> Any:
    from udit.sim.env import make_env

    env = make_env(default_env_args("Lift"))
    yield env
    env.close()


def test_an_exception_in_the_agent_stops_the_evaluation_in_one_line(env: Any) -> None:
    with pytest.raises(UditError, match=r"^Broken failed at step 0 of seed 3: IndexError: tensor index out of range$"):
        run_episode(Broken(), env, "Lift", 3, max_steps=5)
    with pytest.raises(UditError, match=r"^NaNs returned a non-finite action at step 0 of seed 3"):
        run_episode(NaNs(), env, "Lift", 3, max_steps=5)


def test_an_exception_in_the_simulator_is_a_failed_episode(env: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def unstable(action: np.ndarray) -> None:
        calls.append(1)
        raise ValueError("MuJoCo warning: Nan, Inf or huge value in QACC")

    monkeypatch.setattr(env, "step", unstable)
    episode = run_episode(Still(), env, "Lift", 3, max_steps=5)
    assert not episode.success and episode.length == 0 and calls == [1]
    assert episode.error == "ValueError: MuJoCo warning: Nan, Inf or huge value in QACC"


def test_evaluate_runs_any_agent_and_reports_each_episode() -> None:
    result = roll_out(Still(), default_env_args("Lift"), [1, 2], max_steps=4)
    assert [e.to_dict()["length"] for e in result.episodes] == [4, 4] and result.success_rate == 0.0
    assert result.to_dict()["max_steps"] == 4 and result.errors == []


@pytest.mark.parametrize("n_workers", [0, 2])
def test_a_stop_ends_an_evaluation_within_one_episode_and_leaves_no_worker(n_workers: int) -> None:
    import multiprocessing
    import time

    from udit.sim.rollouts import EvaluationStopped

    policy = DiffusionPolicy(obs_shapes={"object": [10]}, width=16, head_dim=8, num_inference_steps=2)
    policy.normalizer.fit({"action": {"min": -torch.ones(7), "max": torch.ones(7)},
                           "object": {"min": -torch.ones(10), "max": torch.ones(10)}})
    asked = []
    start = time.perf_counter()
    with pytest.raises(EvaluationStopped):
        roll_out(policy, default_env_args("Lift"), list(range(40)), max_steps=100, n_workers=n_workers,
                 stop=lambda: asked.append(1) or len(asked) > 1)
    assert len(asked) == 2 and multiprocessing.active_children() == []
    # Far less than 40 episodes: the stop came after at most the first one.
    assert time.perf_counter() - start < 15


@pytest.mark.parametrize("flags, message", [
    (["--n_episodes", "0"], "--n_episodes 0: must be at least 1 (0 only with --contact_sheet: the picture alone)"),
    (["--n_episodes", "-3", "--perturb", "lighting=dark", "--contact_sheet", "s.png"],
     "--n_episodes -3: must be at least 1 (0 only with --contact_sheet: the picture alone)"),
    (["--perturb", "lighting=dim"], "--perturb lighting=dim: expected normal, weak, dark or an intensity factor in "
                                    "(0, 2], got 'dim'"),
    (["--contact_sheet", "s.png"], "--contact_sheet shows the --perturb condition beside the unperturbed scene: "
                                   "give --perturb too"),
    (["--n_workers", "-1"], "--n_workers -1: must be 0 (this process) or more"),
    (["--out", "afile/r.json"], "--out afile/r.json: afile is a file, not a folder"),
    (["--out", "afile"], "--out afile: file exists; choose another path"),
])
def test_eval_refuses_bad_flags_before_running_an_episode(flags: list[str], message: str, tmp_path: Path,
                                                          udit_here: Callable) -> None:
    ckpt = small_checkpoint(tmp_path / "p.ckpt", policy_class="udit.policy.DiffusionPolicy")
    (tmp_path / "afile").write_text("precious")
    done = udit_here("eval", "--ckpt_path", str(ckpt), *flags, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [f"udit: error: {message}"]
    assert (tmp_path / "afile").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "p.ckpt"]


@pytest.mark.parametrize("flag, message", [
    ("--model.num_inference_steps=0", "--model.num_inference_steps=0: must be in 1..num_train_timesteps (100)"),
    ("--model.width=-8", "--model.width=-8: must be at least 1"),
    ("--model.depth=[]", "--model.depth=[]: must list at least one stage of at least 1 block"),
    ("--model.n_obs_steps=0", "--model.n_obs_steps=0: must be in 1..horizon (16)"),
    ("--model.n_action_steps=20", "--model.n_action_steps=20: must be in 1..horizon-n_obs_steps+1 (15)"),
    ("--model.timestep_spacing=middle", "--model.timestep_spacing: 'middle' is not one of 'leading', 'linspace', "
                                        "'trailing' (or null)"),
    ("--data.action_space=joint", "--data.action_space: 'joint' is not one of 'delta', 'absolute', 'absolute_6d'"),
    ("--wandb.mode=cloud", "--wandb.mode: 'cloud' is not one of 'auto', 'online', 'offline', 'disabled'"),
])
def test_fit_refuses_nonsense_model_values_in_one_line_before_any_work(flag: str, message: str,
                                                                       tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("fit", flag, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [f"udit: error: {message}"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flags, message", [
    (["--model.horizon", "10"], "backbone 'udit': horizon 10 must be divisible by 4 for 3 stages"),
    (["--model.head_dim", "24"], "backbone 'udit': stage width 64 is not a multiple of head_dim 24"),
    (["--model.backbone", "transformer", "--model.head_dim", "48"],
     "backbone 'transformer': width 64 is not a multiple of head_dim 48"),
    (["--data.batch_size", "0"], "--data.batch_size 0: expected a positive integer"),
    (["--data.n_demos", "0"], "--data.n_demos: expected a positive integer (or null)"),
    (["--rollout.n_workers", "-1"], "--rollout.n_workers -1: expected an integer >= 0"),
    (["--ema.max_decay", "1.5"], "--ema.max_decay 1.5: expected a number from 0 to 1"),
    (["--trainer.max_steps", "-5"], "--trainer.max_steps: `max_steps` must be a non-negative integer or -1 "
                                    "(infinite steps). You passed in -5."),
    (["--checkpoint.every_n_epochs", "-2"], "--checkpoint.every_n_epochs: Invalid value for every_n_epochs=-2. "
                                            "Must be >= 0"),
    (["--best_checkpoints.save_top_k", "-3"], "--best_checkpoints.save_top_k: Invalid value for save_top_k=-3. "
                                              "Must be >= -1"),
])
def test_fit_refuses_bad_component_data_and_trainer_values_in_one_line(flags: list[str], message: str,
                                                                       lift_hdf5: Path, tmp_path: Path,
                                                                       udit_here: Callable) -> None:
    before = lift_hdf5.read_bytes()
    done = udit_here("fit", "--data.path", str(lift_hdf5), *flags, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [f"udit: error: {message}"]
    assert list(tmp_path.iterdir()) == [] and lift_hdf5.read_bytes() == before


def _with_env_args(lift_hdf5: Path, folder: Path, change: Any) -> Path:
    """A copy of the Lift file whose data.attrs['env_args'] is ``change`` (a string) or ``change(env_args)``."""
    import json
    import shutil

    import h5py

    data = folder / "env.hdf5"
    shutil.copy(lift_hdf5, data)
    with h5py.File(data, "a") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        f["data"].attrs["env_args"] = change if isinstance(change, str) else json.dumps(change(env_args))
    return data


def _controller(env_args: dict, kind: str) -> dict:
    env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]["type"] = kind
    return env_args


@pytest.mark.parametrize("change, message", [
    ("{not json", "is not valid JSON (Expecting property name enclosed in double quotes: line 1 column 2 (char 1))"),
    ("[1, 2]", "must be a JSON object with env_name and env_kwargs, got a list"),
    ('{"env_name": "Lift"}', "must hold env_name (a string) and env_kwargs (an object); got keys ['env_name']"),
])
def test_env_args_that_are_not_an_env_description_are_refused_when_the_dataset_is_read(
        change: str, message: str, lift_hdf5: Path, tmp_path: Path) -> None:
    from udit.training.datamodule import RobomimicDataModule

    data = _with_env_args(lift_hdf5, tmp_path, change)
    with pytest.raises(UditError) as e:
        _ = RobomimicDataModule(str(data)).env_args
    assert str(e.value) == f"{data}: data.attrs['env_args'] {message}"


@pytest.mark.slow
@pytest.mark.parametrize("change, cause", [
    (lambda a: {**a, "env_name": "Lfit"}, "Exception: Environment Lfit not found."),
    (lambda a: _controller(a, "OSC_NOPE"), "ValueError: Unknown controller name: OSC_NOPE"),
    (lambda a: {**a, "env_kwargs": {**a["env_kwargs"], "robots": "Pandaa"}}, "KeyError: 'Pandaa'"),
])
def test_env_args_that_build_no_environment_stop_fit_before_training_when_rollouts_are_on(
        change: Any, cause: str, lift_hdf5: Path, tmp_path: Path) -> None:
    data = _with_env_args(lift_hdf5, tmp_path, change)
    before = data.read_bytes()
    done = subprocess.run([sys.executable, "-m", "udit.cli", "fit", "--data.path", str(data), "--model.width", "16",
                           "--model.head_dim", "8", "--wandb.mode", "disabled"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    last = done.stderr.strip().splitlines()[-1]
    assert done.returncode == 2 and "Traceback" not in done.stderr and "Epoch 0" not in done.stderr
    assert last.startswith(f"udit: error: {data}: data.attrs['env_args'] does not build a robosuite environment "
                           f"({cause}")
    assert last.endswith("; rollouts need it: fix it, or train without them (--rollout.n_episodes 0)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["env.hdf5"] and data.read_bytes() == before


@pytest.mark.parametrize("args, message", [
    (["fit", "--rollout.n_episode", "2"], "unrecognized arguments: --rollout.n_episode 2; did you mean "
                                          "--rollout.n_episodes?"),
    (["fit", "--trainer.max_step", "60"], "unrecognized arguments: --trainer.max_step 60; did you mean "
                                          "--trainer.max_steps?"),
    (["fit", "--model.blok", "film"], "--model.blok does not apply to DiffusionPolicy, which takes no blok; "
                                      "did you mean --model.block?"),
])
def test_an_abbreviated_or_mistyped_flag_is_an_error_with_a_suggestion(args: list[str], message: str,
                                                                       tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here(*args, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [f"udit: error: {message}"]
    assert list(tmp_path.iterdir()) == []


def test_the_tools_take_no_abbreviations(tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("collect", "--n_ep", "2", "--out", "x.hdf5", cwd=tmp_path)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1 and "--n_ep" in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("max_steps", [7, 13])
def test_last_checkpoint_is_the_final_model_off_the_checkpoint_interval(max_steps: int, lift_hdf5: Path,
                                                                       tmp_path: Path) -> None:
    from udit.cli import main

    main(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(tmp_path), "--model.width", "16",
          "--model.head_dim", "8", "--data.batch_size", "32", "--trainer.max_steps", str(max_steps),
          "--checkpoint.every_n_epochs", "2", "--rollout.n_episodes", "0", "--wandb.mode", "disabled",
          "--trainer.enable_progress_bar", "false"])
    folder = tmp_path / "version_0" / "checkpoints"
    assert torch.load(folder / "last.ckpt", weights_only=True)["global_step"] == max_steps
    epochs = [p.name for p in folder.glob("epoch*.ckpt")]
    assert len(epochs) == 1 and epochs[0].endswith(f"-step{max_steps:06d}.ckpt")  # save_top_k 1 keeps the newest


def test_a_non_finite_loss_or_gradient_stops_training_in_one_line() -> None:
    policy = DiffusionPolicy(obs_shapes={"object": [10]}, width=16, head_dim=8)
    policy.loss = lambda batch, generator=None: torch.tensor(float("nan"))
    with pytest.raises(UditError, match=r"^the training loss is nan at step 0: training stopped before a non-finite"):
        policy.training_step({"action": torch.zeros(2, 16, 7)}, 0)

    class Trainer:
        precision, global_step = "32-true", 5

    policy._trainer = Trainer()  # the two attributes the hook reads
    next(policy.parameters()).grad = torch.full_like(next(policy.parameters()), float("inf"))
    with pytest.raises(UditError, match=r"^the gradient norm is inf at step 5: training stopped"):
        policy.on_before_optimizer_step(None)


def test_a_resume_compares_the_data_a_checkpoint_records_and_refuses_a_garbled_record(lift_hdf5: Path,
                                                                                     tmp_path: Path) -> None:
    import h5py

    from udit.training.datamodule import RobomimicDataModule
    from udit.training.resume import check_resume

    policy = DiffusionPolicy(obs_shapes={"object": [10]}, width=16, head_dim=8)
    data = RobomimicDataModule(path=str(lift_hdf5), batch_size=32)
    record = data.state_dict()
    with h5py.File(lift_hdf5) as f:  # what the file gave the run: its training demos and their steps
        train = [n.decode() for n in f["mask/train"][()]]
        steps = sum(f[f"data/{n}/actions"].shape[0] for n in train)
    assert (record["training demos"], record["training steps"]) == (len(train), steps) and "demo_task" not in record

    def resume(entry: Any = None, **changed: Any) -> None:
        extra = {} if entry is None else {"RobomimicDataModule": entry}
        check_resume(small_checkpoint(tmp_path / "run.ckpt", **extra), policy, RobomimicDataModule(
            path=str(lift_hdf5), batch_size=32, **changed))

    resume()  # a checkpoint from before the data was recorded: nothing to compare
    resume(record)
    # A key a later (or earlier) udit does not record is not compared; one the checkpoint lacks is at its default.
    resume({**{k: v for k, v in record.items() if k != "pad_after"}, "demo_task": "Stack"})
    with pytest.raises(UditError, match=r"^--ckpt_path \S+run.ckpt: it was trained on other data \(data.batch_size "
                                        r"64 there, 32 here; data.pad_after 'action_steps' there, 'horizon' here\); "):
        resume({**record, "batch_size": 64}, pad_after="horizon")
    with pytest.raises(UditError, match=rf"other data \(training steps {steps + 3} there, {steps} here\)"):
        resume({**record, "training steps": steps + 3})  # another file at the same path
    with pytest.raises(UditError, match=r"its 'RobomimicDataModule' entry is str, not the data record a udit "
                                        r"checkpoint holds$"):
        resume("garbled")
    # Scripted data records its collection arguments; [] cameras are none, and a low-dim file has no image size.
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "lift_scripted_6.hdf5").write_bytes(lift_hdf5.read_bytes())
    scripted = [RobomimicDataModule(demo_dir=str(tmp_path / "demos"), demo_episodes=6, demo_cameras=cameras,
                                    batch_size=32).state_dict() for cameras in ([], None)]
    assert scripted[0] == scripted[1] == {**record, "demo_task": "Lift", "demo_episodes": 6, "demo_seed": 0,
                                          "demo_cameras": None}


def test_a_fit_that_fails_on_its_data_leaves_no_run_directory(lift_hdf5: Path, tmp_path: Path,
                                                              udit_here: Callable) -> None:
    import shutil

    import h5py

    data = tmp_path / "nan.hdf5"
    shutil.copy(lift_hdf5, data)
    with h5py.File(data, "a") as f:
        f["data/demo_0/obs/object"][2, 0] = np.nan
    before = data.read_bytes()
    (tmp_path / "kept" / "version_0" / "checkpoints").mkdir(parents=True)
    (tmp_path / "kept" / "version_0" / "checkpoints" / "last.ckpt").write_bytes(b"an earlier run")
    # A real process first (nothing of the Trainer's reaches its stderr), then this one (an earlier run kept).
    for root, udit in (("runs/new", udit_process), ("kept", udit_here)):
        done = udit("fit", "--data.path", str(data), "--trainer.default_root_dir", root, "--wandb.mode", "disabled",
                    cwd=tmp_path)
        assert done.returncode == 2
        assert done.stderr.strip().splitlines() == [  # the data is checked before the Trainer says anything
            f"udit: error: {data}: data/demo_0/obs/object contains NaN or inf (first at step 2 of 34)"]
        assert done.stderr.strip().splitlines()[-1] == (
            f"udit: error: {data}: data/demo_0/obs/object contains NaN or inf (first at step 2 of 34)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept", "nan.hdf5"]  # no runs/ left behind
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["version_0"]  # the earlier run is untouched
    assert data.read_bytes() == before


def test_a_full_disk_in_collect_is_one_line_and_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture) -> None:
    import shutil

    import udit.sim.collect as collect
    from udit.cli import main

    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(collect.shutil, "disk_usage", lambda path: usage._replace(free=5 * 2**20))
    with pytest.raises(SystemExit) as e:
        main(["collect", "--n_episodes", "2", "--out", str(tmp_path / "lift.hdf5")])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"udit: error: {tmp_path}: no room for demo 0 (5.0 MiB free, about 16.1 MiB needed); free some space and "
        "collect again (nothing was kept)")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_a_full_disk_in_fit_is_one_line_and_leaves_no_torn_checkpoint(lift_hdf5: Path, tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch,
                                                                        capsys: pytest.CaptureFixture) -> None:
    import errno

    from lightning.pytorch.plugins.io import TorchCheckpointIO

    from udit.cli import main

    def full(self: Any, checkpoint: dict, path: Path, storage_options: Any = None) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_bytes(b"half a checkpoint")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(TorchCheckpointIO, "save_checkpoint", full)
    with pytest.raises(SystemExit) as e:
        main(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(tmp_path / "runs"),
              "--model.width", "16", "--model.head_dim", "8", "--data.batch_size", "32", "--trainer.max_steps", "5",
              "--rollout.n_episodes", "0", "--wandb.mode", "disabled", "--trainer.enable_progress_bar", "false"])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"udit: error: {tmp_path}/runs/version_0/checkpoints/epoch0000-step000005.ckpt: cannot be written (No space "
        "left on device) at step 5; training stopped and no checkpoint was saved")
    assert list(tmp_path.iterdir()) == []  # neither the torn temporary file nor the run directory is left
    import wandb

    assert wandb.run is None  # closed: a next fit in this process logs under its own name, not this one's


def udit_process(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``udit ARGS`` as its own process, for what reaches a real stderr (``udit_here`` runs it in this one)."""
    return subprocess.run([sys.executable, "-m", "udit.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def _eval(udit: Callable, ckpt: Path, *flags: str) -> subprocess.CompletedProcess:
    return udit("eval", "--ckpt_path", str(ckpt), "--n_episodes", "1", "--max_steps", "3", "--device", "cpu", *flags,
                cwd=ckpt.parent)


def evaluable_checkpoint(path: Path, change: Any = None) -> Path:
    """A small Lift policy that acts (its normaliser fitted), saved as ``change(checkpoint)`` where given."""
    policy = DiffusionPolicy(obs_shapes={"object": [10]}, width=16, head_dim=8, num_inference_steps=2,
                             env_args=default_env_args("Lift"))
    policy.normalizer.fit({"action": {"min": -torch.ones(7), "max": torch.ones(7)},
                           "object": {"min": -torch.ones(10), "max": torch.ones(10)}})
    checkpoint = {"state_dict": policy.state_dict(), "hyper_parameters": dict(policy.hparams),
                  "policy_class": "udit.policy.DiffusionPolicy"}
    torch.save(change(checkpoint) if change else checkpoint, path)
    return path


def _state(checkpoint: dict, key: str, value: float) -> dict:
    checkpoint["state_dict"][key] = torch.full_like(checkpoint["state_dict"][key], value)
    return checkpoint


@pytest.mark.parametrize("content, message", [
    (b"", "not a readable checkpoint (the file is empty)"),
    (b"hello\n", "not a readable checkpoint (neither a zip archive of torch.save nor a pickle)"),
    (np.random.default_rng(0).bytes(4096), "not a readable checkpoint (neither a zip archive of torch.save nor a "
                                           "pickle)"),
])
def test_a_file_that_is_no_checkpoint_is_one_line(content: bytes, message: str, tmp_path: Path,
                                                  udit_here: Callable) -> None:
    ckpt = tmp_path / "x.ckpt"
    ckpt.write_bytes(content)
    done = _eval(udit_here, ckpt)
    assert done.returncode == 2 and done.stderr.splitlines() == [f"udit: error: {ckpt}: {message}"]
    assert ckpt.read_bytes() == content


@pytest.mark.parametrize("change, message", [
    (lambda c: {**c, "hyper_parameters": [1, 2]}, "its hyper_parameters must be a dict of the policy's arguments, "
                                                  "got a list"),
    (lambda c: {**c, "state_dict": [1, 2]}, "its state_dict must be a dict of tensors, got a list"),
    (lambda c: {**c, "state_dict": {**c["state_dict"], "normalizer.fitted": 1}},
     "its state_dict['normalizer.fitted'] must be a tensor, got an int"),
    (lambda c: {**c, "hyper_parameters": {**c["hyper_parameters"], "env_args": [1, 2]}},
     "its env_args must be a JSON object with env_name and env_kwargs, got a list"),
    (lambda c: {**c, "hyper_parameters": {**c["hyper_parameters"], "env_args": "Lift"}},
     "its env_args must be a JSON object with env_name and env_kwargs, got a string"),
    (lambda c: {**c, "hyper_parameters": {**c["hyper_parameters"], "env_args": 3}},
     "its env_args must be a JSON object with env_name and env_kwargs, got a number"),
    (lambda c: _state(c, "normalizer.ranges.action.scale", float("inf")),
     "its state_dict['normalizer.ranges.action.scale'] holds NaN or inf; the policy cannot act from it"),
    (lambda c: _state(c, "noise_net.position", float("nan")),
     "its state_dict['noise_net.position'] holds NaN or inf; the policy cannot act from it"),
])
def test_a_checkpoint_whose_contents_are_not_a_policy_is_one_line_naming_the_key(change: Any, message: str,
                                                                                 tmp_path: Path,
                                                                                 udit_here: Callable) -> None:
    ckpt = evaluable_checkpoint(tmp_path / "p.ckpt", change)
    before = ckpt.read_bytes()
    done = _eval(udit_here, ckpt)
    assert done.returncode == 2 and done.stderr.splitlines() == [f"udit: error: {ckpt}: {message}"]
    assert ckpt.read_bytes() == before


@pytest.mark.parametrize("flags, message", [
    (["--seed", "-1"], "--seed -1: episode i is seeded with seed + i, which numpy and torch take in 0..2**64-1 only"),
    (["--video", "-1"], "--video -1: must be 0 (no videos) or more"),
    (["--video", "1", "--video_camera", "nocam"], "--video_camera: 'nocam' is not a camera of the checkpoint's Lift; "
     "choose from frontview, birdview, agentview, sideview, robot0_robotview, robot0_eye_in_hand"),
    (["--video", "1", "--video_size", "0"], "--video_size 0: must be an even number of pixels, 2 or more (H.264 "
                                            "videos have even sides)"),
    (["--video", "1", "--video_size", "127"], "--video_size 127: must be an even number of pixels, 2 or more (H.264 "
                                              "videos have even sides)"),
    (["--video", "1", "--video_fps", "7"], "--video_fps 7: must divide Lift's control frequency, 20 Hz (1, 2, 4, 5, "
                                           "10, 20)"),
    (["--video", "1", "--video_fps", "0"], "--video_fps 0: must divide Lift's control frequency, 20 Hz"),
    (["--device", "cuda:99"], "--device cuda:99: not a device of this machine (it has cpu"),
])
def test_eval_refuses_bad_seeds_videos_and_devices_before_an_episode(flags: list[str], message: str,
                                                                   tmp_path: Path, udit_here: Callable) -> None:
    ckpt = evaluable_checkpoint(tmp_path / "p.ckpt")
    done = _eval(udit_here, ckpt, *flags)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1
    assert done.stderr.startswith(f"udit: error: {message}") and "rollout" not in done.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["p.ckpt"]


@pytest.mark.parametrize("flags, flag", [
    (["--video_size", "64"], "--video_size"),
    (["--video_camera=frontview"], "--video_camera"),
    (["--video_fps", "5"], "--video_fps"),
    (["--video", "0", "--video_dir", "films"], "--video_dir"),
])
def test_filming_flags_without_video_are_refused_not_ignored(flags: list[str], flag: str, tmp_path: Path,
                                                            udit_here: Callable) -> None:
    ckpt = evaluable_checkpoint(tmp_path / "p.ckpt")
    done = _eval(udit_here, ckpt, *flags)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1
    assert done.stderr.startswith(f"udit eval: error: {flag} sets how episodes are filmed, and none is: give "
                                  "--video N to film the first N")
    assert [p.name for p in tmp_path.iterdir()] == ["p.ckpt"]


def test_a_video_that_ffmpeg_did_not_write_is_an_error_never_a_path(tmp_path: Path) -> None:
    from udit.sim.rollouts import write_video

    with pytest.raises(UditError, match=r"odd\.mp4: ffmpeg wrote no video of 2 frames of 3 x 3 pixels$"):
        write_video(tmp_path / "odd.mp4", np.zeros((2, 3, 3, 3), dtype=np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_a_policy_error_in_eval_is_the_only_line_on_a_captured_stderr(tmp_path: Path) -> None:
    # A finite but tiny action scale: the unnormalised actions overflow to inf at the first step.
    ckpt = evaluable_checkpoint(tmp_path / "p.ckpt", lambda c: _state(c, "normalizer.ranges.action.scale", 1e-45))
    done = _eval(udit_process, ckpt)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1
    assert done.stderr.startswith("udit: error: DiffusionPolicy returned a non-finite action at step 0 of seed 100000")


# ---- optimizer, trainer and typed values: one line before any work (in this process: each is a parse) --


@pytest.mark.parametrize("flag, message", [
    ("--model.lr=-1", "--model.lr=-1.0: must be a number > 0"),
    ("--model.lr=0", "--model.lr=0.0: must be a number > 0"),
    ("--model.lr=nan", "--model.lr: expected a number, got 'nan'"),
    ("--model.weight_decay=-1", "--model.weight_decay=-1.0: must be a number >= 0"),
    ("--model.betas=[1.5,0.9]", "--model.betas=[1.5, 0.9]: must be two numbers in [0, 1)"),
    ("--model.warmup_steps=-1", "--model.warmup_steps=-1: must be at least 0"),
    ("--model.horizon=0", "--model.horizon=0: must be at least 1"),
    ("--model.obs_feature_dim=0", "--model.obs_feature_dim=0: must be at least 1"),
    ("--model.mlp_ratio=0", "--model.mlp_ratio=0.0: must be a number > 0"),
    ("--model.width=abc", "--model.width: expected an integer, got 'abc'"),
    ("--model.compile=maybe", "--model.compile: expected true or false, got 'maybe'"),
    ("--model.beta_schedule=cosine", "--model.beta_schedule: 'cosine' is not one of 'linear', 'scaled_linear', "
                                     "'squaredcos_cap_v2'"),
    ("--trainer.accumulate_grad_batches=0", "--trainer.accumulate_grad_batches=0: must be at least 1"),
    ("--trainer.limit_train_batches=0", "--trainer.limit_train_batches=0.0: would train no batch; give a fraction "
                                        "in (0, 1] or a number of batches"),
    ("--data.obs_keys=[]", "--data.obs_keys=[]: name at least one observation key"),
    ("--rollout.video_size=127", "--rollout.video_size 127: must be an even number of pixels, 2 or more (H.264 "
                                 "videos have even sides)"),
])
def test_fit_refuses_optimizer_trainer_and_mistyped_values_in_one_line(
        flag: str, message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    from udit.cli import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["fit", flag])
    assert e.value.code == 2 and capsys.readouterr().err.strip().splitlines() == [f"udit: error: {message}"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flags, message", [
    (["--rollout.n_videos", "0", "--rollout.video_fps", "5"], "--rollout.video_fps sets how rollouts are filmed"),
    (["--rollout.video_size=64", "--rollout.n_videos=0"], "--rollout.video_size sets how rollouts are filmed"),
    (["--rollout.n_episodes", "0", "--rollout.video_camera", "frontview"],
     "--rollout.video_camera sets how rollouts are filmed"),
    (["--rollout.n_episodes", "0", "--rollout.n_videos", "1"],
     "--rollout.n_videos 1 films rollouts, and --rollout.n_episodes 0 turns them off"),
])
def test_fit_refuses_filming_flags_for_rollouts_that_film_nothing(
        flags: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    from udit.cli import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["fit", *flags])
    assert e.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"udit: error: {message}")
    assert list(tmp_path.iterdir()) == []


def test_a_base_configs_filming_settings_are_no_refusal_when_videos_are_off() -> None:
    """udit.yaml sets the frame rate; a run (every grid's) that turns videos off uses the rest of it."""
    from udit.training.cli import UditCLI

    base = Path(__file__).resolve().parents[1] / "configs" / "udit.yaml"
    cli = UditCLI(args=["--config", str(base), "--rollout.n_videos", "0"], run=False, instantiate=False)
    assert cli.config.rollout.n_videos == 0 and cli.config.rollout.video_fps == 10


def test_a_resume_from_a_named_checkpoint_refuses_other_model_arguments_too(lift_hdf5: Path, tmp_path: Path,
                                                                            udit_here: Callable) -> None:
    """LightningCLI would put the checkpoint's arguments in place of the flags given with an explicit
    --ckpt_path, and resume at the old width without a word; udit refuses the difference instead."""
    run = tmp_path / "runs"
    flags = ["--data.path", str(lift_hdf5), "--trainer.max_steps", "2", "--rollout.n_episodes", "0",
             "--wandb.mode", "disabled", "--trainer.default_root_dir", str(run)]
    first = udit_here("fit", *flags, cwd=tmp_path)  # the run to resume; the refusal below is a real process
    assert first.returncode == 0, first.stderr[-2000:]
    ckpt = run / "version_0" / "checkpoints" / "last.ckpt"
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and "wandb" not in p.parts}
    done = subprocess.run([sys.executable, "-m", "udit.cli", "fit", *flags, "--ckpt_path", str(ckpt),
                           "--model.width", "32"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"udit: error: --ckpt_path {ckpt}: it was trained with other model arguments (model.width 64 there, 32 "
        "here); resume with the same ones, or start a new run without --ckpt_path"]
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and "wandb" not in p.parts} == before


def test_rollouts_on_a_dataset_without_env_args_are_refused_before_the_trainer(lift_hdf5: Path,
                                                                               tmp_path: Path) -> None:
    """They used to be skipped with a warning: the run recorded rollouts it never made. Unasked, they
    are off, in one line, and the run's config.yaml says so (tests/test_any_width.py); asked for on
    the command line, they are refused."""
    import shutil

    import h5py

    data = tmp_path / "noenv.hdf5"
    shutil.copy(lift_hdf5, data)
    with h5py.File(data, "a") as f:
        del f["data"].attrs["env_args"]
    before = data.read_bytes()
    done = subprocess.run([sys.executable, "-m", "udit.cli", "fit", "--data.path", str(data), "--wandb.mode",
                           "disabled", "--rollout.n_episodes", "10"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"udit: error: --rollout.n_episodes sets rollouts, and {data} has no data.attrs['env_args'], so there is "
        "no simulator to roll out in: drop it"]
    assert data.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["noenv.hdf5"]
