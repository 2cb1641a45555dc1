"""Metrics synced by torchmetrics: rollout episodes (the record udit wrote before them, byte for byte)
and the sampled-action error, the same for one process as for two."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import types
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from test_cli import ROOT, UDIT, fresh_env, tiny

from udit.chunking import ChunkGeometry
from udit.cli import main
from udit.policy import DiffusionPolicy
from udit.sim.episode import EpisodeResult
from udit.sim.rollouts import Evaluation
from udit.study.signals import paired, success_correlation
from udit.training.cli import UditCLI
from udit.training.datamodule import RobomimicDataModule
from udit.training.metrics import (
    MeanErrors,
    action_groups,
    chunk_errors,
    merged,
    quantity_names,
    sampled_errors,
    window_indices,
)
from udit.training.runs import VAL_ACTION, read_rollouts

REFERENCE = Path(__file__).parent / "data" / "metrics"


def stopped_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every duration the rollout path measures is 0, so its records are the same bytes on every run."""
    clock = types.SimpleNamespace(**{k: getattr(time, k) for k in dir(time) if not k.startswith("_")})
    clock.perf_counter = lambda: 0.0
    import udit.sim.episode
    import udit.sim.rollouts
    import udit.training.callback

    for module in (udit.sim.episode, udit.sim.rollouts, udit.training.callback):
        monkeypatch.setattr(module, "time", clock)


def without_file_identity(text: str, tmp_path: Path) -> str:
    """A result file without what names its checkpoint file (path, size, time, hashes): not the rollouts'."""
    text = text.replace(str(tmp_path), "<tmp>")
    text = re.sub(r'"(size|mtime_ns)": \d+', r'"\1": 0', text)
    return re.sub(r'"[0-9a-f]{64}"', '"<sha256>"', text)


@pytest.mark.slow
def test_rollout_records_are_the_bytes_udit_wrote_before_torchmetrics(lift_hdf5: Path, tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """rollouts.jsonl and ``udit eval --out`` of a seeded run equal the files the code before the
    torchmetrics aggregations wrote (tests/data/metrics: this test's files at commit 95a4262)."""
    stopped_clock(monkeypatch)
    runs = tmp_path / "runs"
    UditCLI(tiny(lift_hdf5, runs, "--trainer.max_steps", "4", "--rollout.n_episodes", "3", "--rollout.max_steps",
                 "12", "--rollout.n_videos", "0", "--wandb.mode", "disabled", "--trainer.accelerator", "cpu"))
    out = tmp_path / "eval.json"
    # Acting eagerly, as the reference's code did; its one new key, how the policy acted (frozen acting
    # came after the reference was written), is the only line that may differ.
    main(["eval", "--ckpt_path", str(runs / "version_0" / "checkpoints" / "last.ckpt"), "--n_episodes", "2",
          "--max_steps", "12", "--out", str(out), "--acting", "eager"])
    acting = '  "acting": "eager",\n'
    assert acting in out.read_text()
    written = {"rollouts.jsonl": (runs / "version_0" / "rollouts.jsonl").read_text(),
               "eval.json": without_file_identity(out.read_text().replace(acting, "", 1), tmp_path)}
    for name, text in written.items():
        assert text == (REFERENCE / name).read_text(), name
    assert [e["seed"] for e in json.loads(written["rollouts.jsonl"])["episodes"]] == [100000, 100001, 100002]


# ---- rollout episodes, synced by torchmetrics -------------------------------------------------------


def episodes_of(*specs: tuple) -> list[EpisodeResult]:
    return [EpisodeResult(seed, success, reward, length, seconds, error) for seed, success, reward, length, seconds,
            error in specs]


def test_merged_episodes_are_the_record_of_the_episodes_themselves() -> None:
    """Alone, the synced evaluation writes the very record of the one it was given: every value a
    float64 holds exactly, booleans and integers as such, errors (any text) and their absence kept."""
    episodes = episodes_of((7, True, 0.1 + 0.2, 31, 1.2345678901234567, None),
                           (3, False, -1e-300, 400, 0.0, "RuntimeError: out of memory"),
                           (5, False, 2.5, 12, 3.0, "Ünïcode ✓ crash\nsecond line"), (9, True, 1.0, 1, 1e9, ""))
    mine = Evaluation("Lift", 400, sorted(episodes, key=lambda e: e.seed), 12.75, 2, 1)
    again = merged(Evaluation("Lift", 400, episodes, 12.75, 2, 1))
    assert json.dumps(again.to_dict()) == json.dumps(mine.to_dict())
    assert [type(e.success) for e in again.episodes] == [bool] * 4


def test_an_evaluation_without_episodes_merges_to_none() -> None:
    empty = merged(Evaluation("Lift", 10, [], 0.5))
    assert empty.episodes == [] and empty.seconds == 0.5 and empty.success_rate == 0.0


# ---- sampled-action error -------------------------------------------------------------------------------


def test_action_groups_are_named_for_the_layouts_udit_knows_and_none_for_others() -> None:
    assert action_groups(7, "delta") == {"position": slice(0, 3), "rotation": slice(3, 6), "gripper": slice(6, 7)}
    assert action_groups(10, "absolute_6d") == {"position": slice(0, 3), "rotation": slice(3, 9),
                                                "gripper": slice(9, 10)}
    assert action_groups(4, "delta") == {} and action_groups(7, "absolute_6d") == {}
    assert quantity_names({}, 1) == ["mse", "executed_mse", "rest_mse"]


def test_chunk_errors_split_groups_and_steps_and_keep_the_nearest_sample() -> None:
    geometry = ChunkGeometry(horizon=4, n_obs_steps=2, n_action_steps=2)  # executed: steps 1 and 2
    groups = action_groups(7, "delta")
    demo = torch.zeros(1, 4, 7)
    far = torch.zeros(4, 7)
    far[:, 6] = 2.0  # the gripper wrong by 2 at every step
    near = torch.zeros(4, 7)
    near[1, :3] = 1.0  # the position wrong by 1 at one executed step
    errors = chunk_errors(torch.stack([far, near])[None], demo, geometry, groups)[0]
    values = dict(zip(quantity_names(groups, 2), errors.tolist(), strict=True))
    assert values["mse"] == pytest.approx(16 / 28) and values["gripper_mse"] == 4.0
    assert values["position_mse"] == values["rotation_mse"] == 0.0
    assert values["executed_mse"] == values["rest_mse"] == pytest.approx(4 / 7)
    # The nearest sample (3 / 28 against 16 / 28) is reported whole.
    assert values["min_mse"] == pytest.approx(3 / 28) and values["min_position_mse"] == pytest.approx(3 / 12)
    assert values["min_gripper_mse"] == 0.0 and values["min_rest_mse"] == 0.0
    assert values["min_executed_mse"] == pytest.approx(3 / 14)


def test_window_indices_spread_over_the_set_and_take_all_of_a_small_one() -> None:
    assert window_indices(4, 100) == [0, 33, 66, 99]
    assert window_indices(8, 5) == [0, 1, 2, 3, 4]


def test_a_windows_error_does_not_depend_on_how_the_windows_are_split(lift_hdf5: Path) -> None:
    """What lets DDP processes each take some windows and sum: a window's error is its own, however
    the windows are batched or shared out."""
    dm = RobomimicDataModule(path=str(lift_hdf5), horizon=16, batch_size=32)
    torch.manual_seed(0)
    policy = DiffusionPolicy(width=16, head_dim=8, horizon=16, action_dim=dm.action_dim, obs_shapes=dm.obs_shapes,
                             sampler="ddpm", num_inference_steps=5).eval()  # ddpm: noise at every step too
    policy.normalizer.fit(dm.stats())
    dm.setup("fit")
    dataset = dm.val_dataloader().dataset
    indices = window_indices(6, len(dataset))
    together = sampled_errors(policy, dataset, indices, 3)
    apart = torch.cat([sampled_errors(policy, dataset, indices[r::2], 3) for r in range(2)])
    order = [indices.index(i) for r in range(2) for i in indices[r::2]]
    torch.testing.assert_close(apart, together[order])
    mean = MeanErrors(together.shape[1])
    for r in range(2):
        mean.update(sampled_errors(policy, dataset, indices[r::2], 3))
    torch.testing.assert_close(mean.compute(), together.mean(0))
    assert together.shape == (6, len(quantity_names(action_groups(7, "delta"), 3)))


# Each process writes what it measured and recorded (the test's window on the run: `udit test` has no logger).
DUMP_RESULTS = """
import json, os
from pathlib import Path
import udit.training.callback, udit.training.metrics
rank = os.environ.get("LOCAL_RANK", "0")
out = Path(os.environ["UDIT_TEST_DUMP"])
measure = udit.training.metrics.SampledActionError._measure
def _measure(self, *args):
    measure(self, *args)
    (out / f"action{rank}.json").write_text(json.dumps(self._measured))
udit.training.metrics.SampledActionError._measure = _measure
run_rollout = udit.training.callback.RolloutCallback.run_rollout
def _run_rollout(self, *args, **kwargs):
    record = run_rollout(self, *args, **kwargs)
    (out / f"rollout{rank}.json").write_text(json.dumps({**record, "minutes": 0}))
    return record
udit.training.callback.RolloutCallback.run_rollout = _run_rollout
"""


@pytest.mark.slow
def test_two_ddp_processes_measure_what_one_process_measures(lift_hdf5: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """The acceptance test: a checkpoint tested by two CPU DDP processes logs the sampled-action error
    and the rollout record one process logs (each process takes half the windows and episodes)."""
    from udit.training.callback import RolloutCallback
    from udit.training.metrics import SampledActionError

    runs = tmp_path / "runs"
    UditCLI(tiny(lift_hdf5, runs, "--trainer.max_steps", "2", "--rollout.n_episodes", "0", "--wandb.mode",
                 "disabled", "--trainer.accelerator", "cpu"))
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(DUMP_RESULTS)
    measured = {}
    for devices in (1, 2):
        out = tmp_path / f"devices{devices}"
        out.mkdir()
        ckpt = runs / "version_0" / "checkpoints" / "last.ckpt"
        flags = ["test", *tiny(lift_hdf5, runs)[1:], "--ckpt_path", str(ckpt), "--trainer.accelerator", "cpu",
                 "--trainer.devices", str(devices), "--rollout.n_episodes", "3", "--rollout.max_steps", "8",
                 "--rollout.n_videos", "0", "--val_action.n_windows", "5"]
        if devices == 1:
            # The one-process reference is no process of its own (an interpreter start saved): udit test
            # in this one, with the sitecustomize's patches applied here and undone after the test.
            monkeypatch.setenv("UDIT_TEST_DUMP", str(out))
            for cls, name in ((SampledActionError, "_measure"), (RolloutCallback, "run_rollout")):
                monkeypatch.setattr(cls, name, getattr(cls, name))  # what monkeypatch puts back
            exec(DUMP_RESULTS, {})
            UditCLI(flags)
        else:  # the two DDP processes, real ones, each patched by the sitecustomize
            env = {**fresh_env(), "UDIT_TEST_DUMP": str(out)}
            env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [env.get("PYTHONPATH")])])
            result = subprocess.run([*UDIT, *flags, "--trainer.strategy", "ddp"], capture_output=True, text=True,
                                    env=env, cwd=ROOT, timeout=600)
            assert result.returncode == 0, result.stderr[-3000:]
        measured[devices] = {p.name: json.loads(p.read_text()) for p in out.iterdir()}
    assert sorted(measured[2]) == ["action0.json", "action1.json", "rollout0.json", "rollout1.json"]
    one, two = measured[1]["action0.json"], measured[2]["action0.json"]
    assert sorted(one) == sorted(two) and "test_action/min_gripper_mse" in one
    assert two == measured[2]["action1.json"]  # every process holds the synced values
    assert two == pytest.approx(one, rel=1e-6)
    # The episodes, gathered in seed order, are those one process runs (timings apart).
    untimed = [{**r, "seconds": 0, "episodes": [{**e, "seconds": 0} for e in r["episodes"]]}
               for r in (measured[1]["rollout0.json"], measured[2]["rollout0.json"], measured[2]["rollout1.json"])]
    assert untimed[0] == untimed[1] == untimed[2]
    assert [e["seed"] for e in untimed[0]["episodes"]] == [100000, 100001, 100002]


@pytest.mark.slow
def test_the_error_is_measured_every_nth_validation_and_recorded_beside_the_rollouts(lift_hdf5: Path,
                                                                                     tmp_path: Path) -> None:
    """In its own wandb panel group (val_action/), in val_action.jsonl with val/loss; 0 turns it off."""
    for every in (2, 0):
        runs = tmp_path / f"every{every}"
        flags = tiny(lift_hdf5, runs, "--trainer.max_steps", "12", "--trainer.check_val_every_n_epoch", "1",
                     "--rollout.n_episodes", "0", "--wandb.mode", "disabled", "--val_action.every_n_validations",
                     str(every))
        cli = UditCLI(flags[:flags.index("--trainer.max_steps")] + flags[flags.index("--trainer.max_steps") + 2:]
                      + ["--trainer.max_epochs", "3"])
        per_epoch = cli.trainer.num_training_batches
        logged = {k for k in cli.trainer.logged_metrics if k.startswith("val_action/")}
        records = read_rollouts(runs / "version_0", VAL_ACTION)
        if every == 0:
            assert logged == set() and records == []
            continue
        assert logged == {f"val_action/{n}" for n in quantity_names(action_groups(7, "delta"), 4)}
        assert [(r["step"], r["epoch"]) for r in records] == [(2 * per_epoch, 1)]  # the 2nd of 3 validations
        assert records[0]["val_loss"] > 0 and records[0]["val_action/min_mse"] <= records[0]["val_action/mse"]


def test_sampled_action_flags_that_would_not_take_effect_are_refused(tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("fit", "--val_action.every_n_validations", "0", "--val_action.n_windows", "4", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "udit: error: --val_action.n_windows sets how the sampled-action error is measured, and "
        "--val_action.every_n_validations 0 turns it off: give a schedule or drop the flag"]
    done = udit_here("fit", "--model", "ACTPolicy", "--val_action.n_samples", "3", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "udit: error: --val_action.n_samples 3: ACTPolicy draws no noise, so every sample of a window is the same "
        "chunk; it is sampled once (give 1, or drop the flag)"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_without_validation_demos_the_error_is_off_in_one_line_or_refused_when_asked_for(
        lift_hdf5: Path, tmp_path: Path, udit_here: Callable, caplog: pytest.LogCaptureFixture) -> None:
    import h5py

    data = tmp_path / "no_valid.hdf5"
    shutil.copy(lift_hdf5, data)
    with h5py.File(data, "a") as f:
        del f["mask/valid"]
    runs = tmp_path / "runs"
    asked = udit_here(*tiny(data, runs, "--val_action.every_n_validations", "3"), cwd=tmp_path)
    assert asked.returncode == 2 and asked.stderr.strip().splitlines() == [
        f"udit: error: --val_action.every_n_validations samples actions for validation windows, and {data} has no "
        "validation demos: give a file with mask/valid, or drop the flag"]
    done = udit_here(*tiny(data, runs, "--trainer.max_steps", "1", "--rollout.n_episodes", "0", "--wandb.mode",
                           "disabled"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert f"sampled-action error: off, {data} has no validation demos" in caplog.messages


def test_the_error_is_rank_correlated_with_the_next_rollouts_success(tmp_path: Path) -> None:
    runs = []
    for seed, rows in enumerate([[(10, 0.9, 0.5, 0.2), (20, 0.5, 0.4, 0.6), (30, 0.2, 0.45, 0.9)],
                                 [(10, 0.95, 0.5, 0.1), (20, 0.6, 0.3, 0.5), (25, 0.3, 0.3, None)]]):
        run = tmp_path / f"seed{seed}"
        run.mkdir()
        (run / VAL_ACTION).write_text("".join(json.dumps({"step": s, "val_loss": loss, "val_action/min_mse": e})
                                              + "\n" for s, e, loss, _ in rows))
        # A rollout a step after its measurement pairs with it; one with no rollout before the next pairs with none.
        (run / "rollouts.jsonl").write_text("".join(json.dumps({"step": s + seed, "success_rate": ok}) + "\n"
                                                    for s, _, _, ok in rows if ok is not None))
        runs.append(run)
    assert [(m["step"], r["step"]) for m, r in paired(runs[1])] == [(10, 11), (20, 21)]
    result = success_correlation(runs, ("val_action/min_mse", "val_loss", "val_action/mse"))
    assert result["n"] == 5
    assert result["val_action/min_mse"] == pytest.approx(-1.0)  # less error, more success, in every pair
    assert -1.0 < result["val_loss"] < 0 and result["val_action/mse"] is None  # never recorded
