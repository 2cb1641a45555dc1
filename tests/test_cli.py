"""The udit command end to end, as a user runs it: fit, eval, params, ablation flags, errors, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml

from udit.cli import load_policy, main
from udit.policy import ACTPolicy, DiffusionPolicy
from udit.training.cli import UditCLI

ROOT = Path(__file__).resolve().parents[1]
UDIT = [sys.executable, "-m", "udit.cli"]


def tiny(data: Path, runs: Path, *extra: str) -> list[str]:
    """Flags for a few-second run on the small test dataset."""
    return ["fit", "--data.path", str(data), "--trainer.default_root_dir", str(runs),
            "--model.width", "16", "--model.head_dim", "8", "--model.horizon", "16", "--data.batch_size", "32",
            "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false", *extra]


def fresh_env() -> dict[str, str]:
    """The environment of a new shell: no wandb service inherited from runs inside this test process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_")}
    return {**env, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}


def run_udit(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*UDIT, *args], capture_output=True, text=True, env=fresh_env(), cwd=ROOT, **kwargs)


@pytest.mark.slow
def test_fit_then_eval_end_to_end(lift_hdf5: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    runs = tmp_path / "runs"
    # Two sampling steps: every load of this checkpoint below (here, each eval and eval worker, the
    # notebook) traces the frozen graph once, and the trace unrolls each step. The eval's record says 2.
    cli = UditCLI(tiny(lift_hdf5, runs, "--trainer.max_steps", "6", "--rollout.n_episodes", "1",
                       "--rollout.max_steps", "16", "--wandb.mode", "offline", "--trainer.log_every_n_steps", "1",
                       "--trainer.check_val_every_n_epoch", "1", "--model.num_inference_steps", "2"))
    logged = set(cli.trainer.logged_metrics)
    expected = {"train/loss", "train/lr", "train/grad_norm", "val/loss", "rollout/success_rate",
                "rollout/Lift/success_rate"}
    assert expected <= logged, logged
    run = runs / "version_0"
    assert (run / "checkpoints" / "last.ckpt").is_file() and (run / "config.yaml").is_file()
    record = json.loads((run / "rollouts.jsonl").read_text().splitlines()[-1])
    assert record["step"] == 6 and 0.0 <= record["success_rate"] <= 1.0
    assert record["task"] == "Lift" and [e["seed"] for e in record["episodes"]] == [100000]
    run_id = (run / "wandb_run_id").read_text()
    offline = list((run / "wandb").glob(f"offline-run-*-{run_id}"))
    assert offline, "the real wandb client wrote an offline run"
    # The rollout video is an mp4 beside the checkpoints and a media file of the wandb run.
    assert [p.name for p in (run / "videos").glob("*.mp4")] == ["step0000006_seed100000.mp4"]
    assert list((offline[0] / "files" / "media" / "videos").rglob("*.mp4")), "video logged to wandb"

    # The checkpoint alone rebuilds a policy that acts (EMA weights, fitted normaliser, env_args).
    policy = load_policy(run / "checkpoints" / "last.ckpt")
    assert isinstance(policy, DiffusionPolicy) and not policy.training
    assert bool(policy.normalizer.fitted) and policy.hparams.env_args["env_name"] == "Lift"
    obs = {k: torch.zeros(1, 2, *s) for k, s in policy.hparams.obs_shapes.items()}
    assert policy.predict_action(obs).shape == (1, 8, 7)

    out = tmp_path / "result.json"
    capsys.readouterr()
    main(["eval", "--ckpt_path", str(run / "checkpoints" / "last.ckpt"), "--n_episodes", "2",
          "--max_steps", "10", "--out", str(out)])
    assert "success rate" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["n_episodes"] == 2 and 0.0 <= result["success_rate"] <= 1.0
    assert [e["seed"] for e in result["episodes"]] == [100000, 100001]
    # One schema: the eval file and the training rollouts carry the same per-episode fields.
    fields = {"seed", "success", "return", "length", "seconds", "error"}
    assert all(set(e) == fields for e in result["episodes"] + record["episodes"])
    assert set(record) - set(result) == {"step", "epoch", "minutes"}
    assert set(result) - set(record) == {"ckpt_path", "checkpoint", "sha256", "seed", "sampling", "perturb",
                                         "out_of_range", "acting"}
    assert result["perturb"] == [] and result["acting"] == "frozen"  # unperturbed, one graph per chunk
    last = run / "checkpoints" / "last.ckpt"  # which version of the file was evaluated (it is rewritten)
    assert result["checkpoint"] == {"size": last.stat().st_size, "mtime_ns": last.stat().st_mtime_ns}
    assert result["sampling"] == {"objective": "epsilon", "sampler": "ddim", "num_inference_steps": 2,
                                  "timestep_spacing": "leading"}  # the checkpoint's
    assert all(e["length"] == 10 or e["success"] for e in result["episodes"])

    main(["eval", "--ckpt_path", str(run / "checkpoints" / "last.ckpt"), "--n_episodes", "2", "--max_steps", "10",
          "--video", "1", "--n_workers", "2"])
    video = run / "videos" / "eval_last_seed100000.mp4"
    assert video.is_file() and video.stat().st_size > 1000
    assert not (run / "videos" / "eval_last_seed100001.mp4").exists()  # only the first episode is filmed

    before = out.read_bytes()  # a results file is never overwritten
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--ckpt_path", str(run / "checkpoints" / "last.ckpt"), "--out", str(out)])
    assert exit_info.value.code == 2 and out.read_bytes() == before

    # udit validate: the checkpoint's validation loss, and nothing written beside the runs.
    validated = UditCLI(["validate", *tiny(lift_hdf5, runs)[1:], "--ckpt_path", str(last), "--wandb.mode", "disabled"])
    assert float(validated.trainer.callback_metrics["val/loss"]) > 0
    assert sorted(p.name for p in runs.iterdir()) == ["version_0"]

    # notebooks/quickstart.ipynb reads the run, from notebooks/ as Jupyter starts it: the curve and episodes.
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / "quickstart.ipynb", as_version=4)
    next(c for c in nb.cells if "parameters" in c.metadata.get("tags", [])).source = (
        f"RUN = {str(run)!r}\nEPISODES = 1\nMAX_STEPS = 8")
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert f"run: {run} (1 rollouts)" in text and "step     6" in text and "100000 " in text
    assert any("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.outputs)


@pytest.mark.slow
@pytest.mark.parametrize("flag", ["--model.block=cross_attn", "--model.block=film", "--model.mask=causal",
                                  "--model.decoder=symmetric"])
def test_ablation_flags_train(flag: str, lift_hdf5: Path, tmp_path: Path) -> None:
    main(tiny(lift_hdf5, tmp_path, flag, "--trainer.max_steps", "2", "--rollout.n_episodes", "0",
              "--wandb.mode", "disabled"))
    ckpt = torch.load(tmp_path / "version_0" / "checkpoints" / "last.ckpt", weights_only=False)
    key, value = flag[len("--model."):].split("=")
    assert ckpt["global_step"] == 2 and ckpt["hyper_parameters"][key] == value


def test_unknown_block_is_one_line_listing_the_registered_blocks(udit_here: Callable) -> None:
    result = udit_here("fit", "--model.block=nope", cwd=ROOT)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert lines == ["udit: error: --model.block: 'nope' is not a registered block; "
                     "choose from adaln, cross_attn, film"]


def test_missing_dataset_is_one_line(tmp_path: Path) -> None:
    result = run_udit("fit", "--data.path", str(tmp_path / "missing.hdf5"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"udit: error: --data.path {tmp_path / 'missing.hdf5'}: no such file (expected a robomimic HDF5 dataset)"]


@pytest.mark.parametrize("args, flag, suggestion", [
    (["eval", "--ckpt_path", "x.ckpt", "--n_episode", "2"], "--n_episode 2", "--n_episodes"),
    (["collect", "--task", "Lift", "--n_episode", "1", "--out", "x.hdf5"], "--n_episode 1", "--n_episodes"),
    (["grid", str(ROOT / "configs" / "grid" / "ablations.yaml"), "--dry_ru"], "--dry_ru", "--dry_run"),
    (["grid", "report", str(ROOT / "configs" / "grid" / "ablations.yaml"), "--wandb.mod", "x"], "--wandb.mod x",
     "--wandb.mode"),
])
def test_a_tools_mistyped_flag_is_refused_with_a_suggestion(args: list[str], flag: str, suggestion: str,
                                                            tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here(*args, cwd=tmp_path)
    prog = "udit " + " ".join(args[:2] if args[1] == "report" else args[:1])
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        f"{prog}: error: unrecognized arguments: {flag}; did you mean {suggestion}? (see {prog} --help)"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_the_top_level_help_lists_every_subcommand(flag: str, udit_here: Callable) -> None:
    done = udit_here(flag, cwd=ROOT)
    listed = [line.split("  ")[1] for line in done.stdout.splitlines() if line.startswith("  ")]
    assert done.returncode == 0 and done.stderr == ""
    assert listed == ["fit", "validate", "test", "eval", "export", "serve", "serve keygen", "collect", "data info",
                      "data play", "data convert", "configs", "params", "grid", "grid report"]


def print_config(capsys: pytest.CaptureFixture, *args: str) -> dict:
    with pytest.raises(SystemExit):
        main(["fit", *args, "--print_config"])
    return yaml.safe_load(capsys.readouterr().out)


def test_no_config_trains_the_embedded_default(capsys: pytest.CaptureFixture) -> None:
    embedded = print_config(capsys, "--config", str(ROOT / "configs" / "udit.yaml"))
    plain = print_config(capsys)
    assert plain == embedded
    assert plain["model"]["class_path"] == "udit.DiffusionPolicy"
    assert plain["model"]["init_args"]["backbone"] == "udit" and plain["data"]["demo_task"] == "Lift"


def test_params_json_counts_each_component(lift_hdf5: Path, capsys: pytest.CaptureFixture) -> None:
    main(["params", "--data.path", str(lift_hdf5), "--json"])
    report = json.loads(capsys.readouterr().out)
    counts, flops = report["params"], report["flops"]
    assert set(counts) == {"noise_net", "obs_encoder", "total"}
    assert counts["total"] == counts["noise_net"] + counts["obs_encoder"] > 0
    # Each weight is used at least once and at most once per action token (2 FLOPs per multiply-add);
    # U-DiT's wide stages see fewer tokens, so it sits well inside the bounds.
    assert 2 * counts["noise_net"] < flops["noise_net"] < 2 * counts["noise_net"] * 16
    assert flops["per_chunk"] > 10 * flops["noise_net"]  # 10 DDIM steps plus the encoder
    main(["params", "--data.path", str(lift_hdf5), "--json", "--model.width", "32"])
    smaller = json.loads(capsys.readouterr().out)
    assert smaller["params"]["noise_net"] < counts["noise_net"] and smaller["flops"]["noise_net"] < flops["noise_net"]


@pytest.mark.slow
def test_sigkill_then_resume_from_last(lift_hdf5: Path, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    args = tiny(lift_hdf5, runs, "--rollout.n_episodes", "0", "--trainer.check_val_every_n_epoch", "1000",
                "--wandb.mode", "offline", "--checkpoint.every_n_epochs", "1")
    proc = subprocess.Popen([*UDIT, *args, "--trainer.max_steps", "100000"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=fresh_env())
    last = runs / "version_0" / "checkpoints" / "last.ckpt"
    deadline = time.time() + 600
    while time.time() < deadline and not (last.exists() and torch.load(last, weights_only=False)["global_step"] >= 10):
        time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = torch.load(last, weights_only=False)["global_step"]
    assert killed_at >= 10
    run_id = (runs / "version_0" / "wandb_run_id").read_text()
    for ckpt in (runs / "version_0" / "checkpoints").glob("*.ckpt"):
        torch.load(ckpt, weights_only=False)  # nothing written is left corrupt

    result = run_udit(*args, "--trainer.max_steps", str(killed_at + 8), "--ckpt_path", "last", timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Restored all states from the checkpoint" in result.stderr + result.stdout
    resumed = torch.load(last, weights_only=False)
    assert resumed["global_step"] == killed_at + 8
    assert sorted(p.name for p in runs.iterdir()) == ["version_0"]  # same run directory
    assert (runs / "version_0" / "wandb_run_id").read_text() == run_id  # same wandb run


@pytest.mark.slow
def test_sigterm_in_a_rollout_stops_within_one_episode_and_the_run_resumes_to_its_final_step(
        lift_hdf5: Path, tmp_path: Path, udit_here: Callable) -> None:
    runs = tmp_path / "runs"
    # No scheduled checkpoint before the SIGTERM (the first is at step 20): last.ckpt is SIGTERM's alone.
    args = tiny(lift_hdf5, runs, "--trainer.max_steps", "30", "--checkpoint.every_n_epochs", "4",
                "--rollout.every_n_epochs", "2", "--rollout.n_videos", "0", "--wandb.mode", "disabled")
    # 20 full-length episodes of an untrained policy: minutes of rollout, of which one episode is seconds.
    proc = subprocess.Popen([*UDIT, *args, "--rollout.n_episodes", "20"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=fresh_env())
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.startswith("rollout at step 10: 20 episodes of Lift"):
            break
    time.sleep(2)  # into the first episode
    signalled = time.time()
    proc.send_signal(signal.SIGTERM)
    rest = proc.stderr.read()
    assert proc.wait() == 143 and time.time() - signalled < 30
    run = runs / "version_0"
    assert rest.strip().splitlines()[-1] == (f"SIGTERM at step 10: saved {run}/checkpoints/last.ckpt; the same "
                                             f"command with --ckpt_path last continues the run")
    assert not (run / "rollouts.jsonl").exists()  # the cut-short rollout is not reported as a result
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 10

    stale = run / "checkpoints" / ".epoch0001-step000010.ckpt.tmp"  # what a kill during a save leaves
    stale.write_bytes(b"half a checkpoint")
    # The resume in this process (an interpreter start saved): the signal was the process's above.
    result = udit_here(*args, "--rollout.n_episodes", "0", "--ckpt_path", "last", cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 30
    assert not stale.exists() and not list((run / "checkpoints").glob("last-v*.ckpt"))
    assert sorted(p.name for p in runs.iterdir()) == ["version_0"]


@pytest.mark.slow
def test_a_final_rollout_cut_short_by_sigterm_runs_on_resume_and_its_checkpoint_ranks_among_the_best(
        lift_hdf5: Path, tmp_path: Path) -> None:
    """A run stopped in its last rollout resumes at max_steps, where it trains no further: the rollout
    it lost runs first and is recorded, and the checkpoint it scored joins the best ones."""
    runs = tmp_path / "runs"
    # 5 steps an epoch: the one rollout is the final one, at step 10.
    args = tiny(lift_hdf5, runs, "--trainer.max_steps", "10", "--rollout.every_n_epochs", "2", "--rollout.n_videos",
                "0", "--wandb.mode", "disabled", "--best_checkpoints.save_top_k", "3")
    proc = subprocess.Popen([*UDIT, *args, "--rollout.n_episodes", "20", "--rollout.max_steps", "60"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=fresh_env())
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.startswith("rollout at step 10: 20 episodes of Lift"):
            break
    time.sleep(2)  # into the final rollout
    proc.send_signal(signal.SIGTERM)
    proc.stderr.read()
    assert proc.wait() == 143
    run = runs / "version_0"
    assert not (run / "rollouts.jsonl").exists() and not list((run / "checkpoints").glob("best-*"))
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 10

    resume = [*args, "--rollout.n_episodes", "2", "--rollout.max_steps", "20", "--ckpt_path", "last"]
    result = run_udit(*resume, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "rollout at step 10 was cut short before this resume: running it first" in result.stderr
    records = [json.loads(line) for line in (run / "rollouts.jsonl").read_text().splitlines()]
    assert [(r["step"], r["epoch"], r["n_episodes"]) for r in records] == [(10, 1, 2)]
    best = list((run / "checkpoints").glob("best-*"))
    assert [p.name for p in best] == [f"best-epoch0001-step000010-success{records[0]['success_rate']:.2f}.ckpt"]
    assert best[0].read_bytes() == (run / "checkpoints" / "last.ckpt").read_bytes()  # the weights the rollout ran
    # Resumed again, nothing is due: no second rollout at step 10.
    again = run_udit(*resume, timeout=300)
    assert again.returncode == 0 and "cut short" not in again.stderr
    assert len((run / "rollouts.jsonl").read_text().splitlines()) == 1


def test_udit_params_in_process_leaves_udits_own_lines_on_and_lightnings_seed_line_off(
        lift_hdf5: Path, capsys: pytest.CaptureFixture, caplog: pytest.LogCaptureFixture) -> None:
    # A notebook that counts parameters and then fits still sees the fit's lines: udit params once
    # raised Lightning's log level for good, and every later line of that process was lost.
    from lightning.fabric.utilities.seed import seed_everything
    from lightning.pytorch.utilities import rank_zero_info

    main(["params", "--config", str(ROOT / "configs" / "cpu" / "udit.yaml"), "--data.path", str(lift_hdf5), "--json"])
    assert json.loads(capsys.readouterr().out)["params"]["noise_net"] > 0
    caplog.set_level("INFO")
    rank_zero_info("rollouts: off (the channel udit's own lines take)")
    seed_everything(3)
    assert caplog.messages == ["rollouts: off (the channel udit's own lines take)"]


@pytest.mark.slow
def test_a_resume_with_other_model_arguments_changes_nothing_and_names_them(lift_hdf5: Path, tmp_path: Path,
                                                                           udit_here: Callable) -> None:
    runs = tmp_path / "runs"
    args = tiny(lift_hdf5, runs, "--trainer.max_steps", "5", "--rollout.n_episodes", "0", "--wandb.mode", "offline")
    first = run_udit(*args, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    run = runs / "version_0"
    # A quiet terminal: udit's own lines only (no device banner, tips, or wandb's banner and summary).
    assert [line.split(" (")[0] for line in first.stderr.splitlines() if line.strip()] == [
        f"run: {run}", f"wandb: offline run runs/version_0 in {next((run / 'wandb').glob('offline-run-*'))}",
        f"run: {run}"], first.stderr[-2000:]

    def files() -> dict[str, tuple[int, bytes]]:
        return {str(p.relative_to(run)): (p.stat().st_mtime_ns, p.read_bytes()) for p in run.rglob("*") if p.is_file()}

    before = files()
    last = run / "checkpoints" / "last.ckpt"
    with h5py.File(lift_hdf5) as f:
        train = [n.decode() for n in f["mask/train"][()]]
        lengths = [f[f"data/{name}/actions"].shape[0] for name in train]

    def steps(n: int) -> int:  # of the first n training demos
        return sum(lengths[:n])

    fewer = tmp_path / "fewer.hdf5"  # the same file with its last training demo left out of mask/train
    fewer.write_bytes(lift_hdf5.read_bytes())
    with h5py.File(fewer, "a") as f:
        del f["mask/train"]
        f["mask/train"] = np.array(train[:4], dtype="S")
    for flags, message in [
        (["--model.width", "32", "--model.lr", "0.003"], "it was trained with other model arguments (model.lr 0.001 "
         "there, 0.003 here; model.width 16 there, 32 here); resume with the same ones, or start a new run "
         "without --ckpt_path"),
        (["--model", "ACTPolicy", "--model.horizon", "16"], "it holds a DiffusionPolicy, this config builds an "
         "ACTPolicy; resume with the checkpoint's config or start a new run"),
        # config.yaml would be rewritten with the new data, and a grid would take the run for that training.
        (["--data.n_demos", "3", "--data.batch_size", "16"], "it was trained on other data (data.batch_size 32 "
         "there, 16 here; data.n_demos None there, 3 here; training demos 5 there, 3 here; training steps "
         f"{steps(5)} there, {steps(3)} here); resume with the same data, or start a new run without --ckpt_path"),
        (["--data.pad_after", "horizon"], "it was trained on other data (data.pad_after 'action_steps' there, "
         "'horizon' here); resume with the same data, or start a new run without --ckpt_path"),
        # Another file, whatever its name: what it gave the run to train on differs.
        (["--data.path", str(fewer)], f"it was trained on other data (training demos 5 there, 4 here; training "
         f"steps {steps(5)} there, {steps(4)} here); resume with the same data, or start a new run without "
         "--ckpt_path"),
    ]:
        # tiny() sets diffusion knobs that ACT refuses: the ACT resume is given only what it takes.
        base = args if flags[0] != "--model" else [a for a in args if a not in (
            "--model.head_dim", "8")]
        result = udit_here(*base, *flags, "--ckpt_path", "last", cwd=ROOT)  # refused before any work: in-process
        assert result.returncode == 2
        assert result.stderr.strip().splitlines() == [f"udit: error: --ckpt_path {last}: {message}"]
        assert files() == before  # config.yaml, checkpoints and wandb files untouched
    assert sorted(p.name for p in runs.iterdir()) == ["version_0"]
    # Where the file lives and how it is read are not the data: a dataset moved resumes.
    moved = tmp_path / "scratch" / lift_hdf5.name
    moved.parent.mkdir()
    moved.write_bytes(lift_hdf5.read_bytes())
    flags = [moved if a == str(lift_hdf5) else a for a in args]
    # In this process (an interpreter start saved): what is tested is the resume, not a process.
    result = udit_here(*map(str, flags), "--data.num_workers", "1", "--trainer.max_steps", "6", "--ckpt_path",
                       "last", cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    assert str(moved) in (run / "config.yaml").read_text()


@pytest.mark.slow
def test_the_best_checkpoints_by_rollout_success_are_kept_beside_last(
        lift_hdf5: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import udit.training.callback as callback
    from udit.sim.episode import EpisodeResult
    from udit.sim.rollouts import Evaluation

    rates = iter([0.2, 0.9, 0.5, 1.0, 0.1, 0.9])  # one per rollout, at steps 5, 10, ... 30

    def scored(policy, env_args, seeds, max_steps, **kwargs):
        successes = round(next(rates) * 10)
        return Evaluation("Lift", 5, [EpisodeResult(s, i < successes, 0.0, 5, 0.0) for i, s in enumerate(range(10))],
                          0.0)

    monkeypatch.setattr(callback, "roll_out", scored)
    main(tiny(lift_hdf5, tmp_path, "--trainer.max_steps", "30", "--rollout.every_n_epochs", "1",
              "--best_checkpoints.save_top_k", "2", "--wandb.mode", "disabled"))
    folder = tmp_path / "version_0" / "checkpoints"
    best = sorted(p.name for p in folder.glob("best-*.ckpt"))
    # The two highest; the later 0.9 ties the kept one and does not displace it.
    assert best == ["best-epoch0001-step000010-success0.90.ckpt", "best-epoch0003-step000020-success1.00.ckpt"]
    for name, step in zip(best, [10, 20]):
        assert torch.load(folder / name, weights_only=True)["global_step"] == step
    assert torch.load(folder / "last.ckpt", weights_only=True)["global_step"] == 30
    assert [json.loads(r)["success_rate"] for r in (tmp_path / "version_0" / "rollouts.jsonl").open()] == [
        0.2, 0.9, 0.5, 1.0, 0.1, 0.9]


@pytest.mark.slow
def test_a_run_trained_again_with_its_seed_ends_with_the_same_weights(lift_hdf5: Path, tmp_path: Path) -> None:
    """What makes a published cell rerunnable: the same seed on the same machine repeats the training
    exactly (the noise, the batches, the EMA), and another seed does not."""
    def weights(seed: int, name: str) -> dict[str, torch.Tensor]:
        main(tiny(lift_hdf5, tmp_path / name, "--seed_everything", str(seed), "--trainer.max_steps", "6",
                  "--rollout.n_episodes", "0", "--wandb.mode", "disabled"))
        return torch.load(tmp_path / name / "version_0" / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]

    first, again, other = weights(3, "first"), weights(3, "again"), weights(4, "other")
    assert first.keys() == again.keys() and all(torch.equal(first[k], again[k]) for k in first)
    assert any(not torch.equal(first[k], other[k]) for k in first if first[k].is_floating_point())


@pytest.mark.slow
def test_image_config_trains_and_rolls_out_with_cameras(camera_hdf5: Path, tmp_path: Path) -> None:
    cli = UditCLI(["fit", "--config", str(ROOT / "configs" / "udit_image.yaml"), "--data.path", str(camera_hdf5),
                   "--trainer.default_root_dir", str(tmp_path / "runs"), "--trainer.max_steps", "2",
                   "--rollout.n_episodes", "1", "--rollout.max_steps", "5", "--wandb.mode", "disabled",
                   "--trainer.enable_progress_bar", "false"])
    assert cli.model.hparams.obs_shapes["agentview_image"] == [84, 84, 3]
    assert "rollout/success_rate" in cli.trainer.logged_metrics
    assert (tmp_path / "runs" / "version_0" / "checkpoints" / "last.ckpt").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("flag, backbone", [("--model.backbone=unet", "unet"),
                                           ("--model.backbone=transformer", "transformer"),
                                           ("--model.backbone=dit", "dit"), ("--model=ACTPolicy", None)])
def test_baselines_train_from_the_default_config_by_one_override(flag: str, backbone: str | None, lift_hdf5: Path,
                                                                 tmp_path: Path) -> None:
    cli = UditCLI(["fit", "--config", str(ROOT / "configs" / "udit.yaml"), "--data.path", str(lift_hdf5),
                   "--trainer.default_root_dir", str(tmp_path), flag, "--trainer.max_steps", "3",
                   "--rollout.n_episodes", "1", "--rollout.max_steps", "10", "--wandb.mode", "disabled",
                   "--trainer.enable_progress_bar", "false"])
    if backbone is None:
        assert isinstance(cli.model, ACTPolicy)
    else:
        assert isinstance(cli.model, DiffusionPolicy) and cli.model.hparams.backbone == backbone
    assert cli.trainer.global_step == 3 and "rollout/success_rate" in cli.trainer.logged_metrics


@pytest.mark.slow
def test_ddp_on_two_cpu_processes_counts_every_rollout_episode_once(lift_hdf5: Path, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    result = run_udit(*tiny(lift_hdf5, runs, "--trainer.accelerator", "cpu", "--trainer.devices", "2",
                            "--trainer.strategy", "ddp", "--trainer.max_steps", "4", "--rollout.n_episodes", "3",
                            "--rollout.max_steps", "8", "--wandb.mode", "disabled"), timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "sync_dist" not in result.stderr  # no advice to reduce metrics every rank already holds
    assert sorted(p.name for p in runs.iterdir()) == ["version_0"]  # both ranks wrote into one run
    records = [json.loads(line) for line in (runs / "version_0" / "rollouts.jsonl").read_text().splitlines()]
    assert len(records) == 1  # written once, by rank 0
    # Rank 0 ran seeds 100000 and 100002, rank 1 ran 100001: each is counted once.
    assert [e["seed"] for e in records[0]["episodes"]] == [100000, 100001, 100002]
    assert records[0]["n_episodes"] == 3
    assert records[0]["success_rate"] == sum(e["success"] for e in records[0]["episodes"]) / 3
    # Only rank 0 films (n_videos=2 of its own episodes), so the videos are all in the one run.
    videos = sorted(p.name for p in (runs / "version_0" / "videos").glob("*.mp4"))
    assert videos == ["step0000004_seed100000.mp4", "step0000004_seed100002.mp4"]


# Rank 1 of a DDP run alone draws a non-finite loss from step 2 on (a batch the other rank never sees).
POISON_RANK_1 = """
import os
if os.environ.get("LOCAL_RANK") == "1":
    import udit.policy
    honest = udit.policy.DiffusionPolicy.loss
    def loss(self, batch, generator=None):
        value = honest(self, batch, generator)
        return value * float("nan") if self.training and self.global_step >= 2 else value
    udit.policy.DiffusionPolicy.loss = loss
"""


# Rank 1 of a DDP run alone runs out of memory when it acts in a rollout.
FAIL_RANK_1_ROLLOUT = """
import os
if os.environ.get("LOCAL_RANK") == "1":
    import udit.policy
    def act(self, obs):
        raise RuntimeError("out of memory")
    udit.policy.Policy.act = act
"""


# Rank 0 of a DDP run alone (the process Lightning starts the others from) finds its disk full after step 3.
FILL_RANK_0_DISK = """
import os
if "LOCAL_RANK" not in os.environ:
    from lightning.pytorch.plugins.io import TorchCheckpointIO
    honest = TorchCheckpointIO.save_checkpoint
    def save_checkpoint(self, checkpoint, path, storage_options=None):
        if checkpoint["global_step"] >= 4:
            raise OSError(28, "No space left on device")
        honest(self, checkpoint, path, storage_options)
    TorchCheckpointIO.save_checkpoint = save_checkpoint
"""


# Rank 0 alone finds its disk full when it records the rollout's results.
FILL_RANK_0_DISK_AT_ROLLOUT = """
import os
if "LOCAL_RANK" not in os.environ:
    import udit.training.callback
    def save_videos(*args, **kwargs):
        raise OSError(28, "No space left on device")
    udit.training.callback.RolloutCallback._save_videos = save_videos
"""


def ddp_errors(site_code: str, tmp_path: Path, *flags: str) -> list[str]:
    """The error lines, sorted, of a two-process CPU DDP fit whose processes first run ``site_code`` (a
    sitecustomize), which must stop with exit 2 and no traceback."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(site_code)
    env = fresh_env()
    env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [env.get("PYTHONPATH")])])
    result = subprocess.run([*UDIT, *flags, "--trainer.accelerator", "cpu", "--trainer.devices", "2",
                             "--trainer.strategy", "ddp", "--wandb.mode", "disabled"],
                            capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert result.returncode == 2, result.stderr[-3000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    return sorted(line for line in result.stderr.splitlines() if line.startswith("udit: error:"))


@pytest.mark.slow
def test_a_non_finite_loss_on_one_ddp_rank_stops_every_rank_in_one_line(lift_hdf5: Path, tmp_path: Path) -> None:
    """Were rank 1 to stop alone, rank 0 would wait in the gradients' all-reduce for a peer that left:
    a SLURM job that hangs, or dies in a collective's traceback, instead of naming the loss."""
    runs = tmp_path / "runs"
    errors = ddp_errors(POISON_RANK_1, tmp_path, *tiny(lift_hdf5, runs, "--trainer.max_steps", "6",
                                                       "--rollout.n_episodes", "0"))
    assert errors == [
        "udit: error: the training loss is nan at step 2: training stopped before a non-finite model was saved "
        "(check the data, or lower --model.lr)",
        "udit: error: the training loss is not finite on another process at step 2: training stopped before a "
        "non-finite model was saved (check the data, or lower --model.lr)",
    ]
    for ckpt in (runs / "version_0" / "checkpoints").glob("*.ckpt"):
        load_policy(ckpt)  # refuses a non-finite weight


@pytest.mark.slow
def test_a_checkpoint_that_cannot_be_written_under_ddp_stops_every_rank_in_one_line(lift_hdf5: Path,
                                                                                    tmp_path: Path) -> None:
    """Rank 0 writes the checkpoints; the others wait for it in a barrier, which a failed write skipped."""
    runs = tmp_path / "runs"
    errors = ddp_errors(FILL_RANK_0_DISK, tmp_path, *tiny(lift_hdf5, runs, "--trainer.max_steps", "6",
                                                          "--checkpoint.every_n_epochs", "1",
                                                          "--rollout.n_episodes", "0"))
    folder = runs / "version_0" / "checkpoints"
    assert len(errors) == 2 and errors[0].startswith(f"udit: error: {folder}/"), errors
    assert errors[0].endswith(": cannot be written (No space left on device) at step 6; training stopped and the "
                              "checkpoints saved before it are intact")
    assert errors[1] == ("udit: error: writing a checkpoint failed in another process, whose line says why: "
                         "every process stopped")
    assert [torch.load(p, weights_only=True)["global_step"] for p in folder.glob("*.ckpt")] == [3, 3]  # epoch, last


@pytest.mark.slow
def test_a_rollout_that_fails_on_one_ddp_rank_stops_every_rank_in_one_line(lift_hdf5: Path, tmp_path: Path) -> None:
    """The other rank would otherwise wait in the gather of the rollout's episodes."""
    errors = ddp_errors(FAIL_RANK_1_ROLLOUT, tmp_path, *tiny(lift_hdf5, tmp_path / "runs", "--trainer.max_steps",
                                                             "4", "--rollout.n_episodes", "2",
                                                             "--rollout.max_steps", "8", "--rollout.n_videos", "0"))
    assert errors == [
        "udit: error: DiffusionPolicy failed at step 0 of seed 100001: RuntimeError: out of memory",
        "udit: error: a rollout failed in another process, whose line says why: every process stopped",
    ]


@pytest.mark.slow
def test_a_rollout_that_rank_0_cannot_record_under_ddp_stops_every_rank_in_one_line(lift_hdf5: Path,
                                                                                     tmp_path: Path) -> None:
    """Rank 0 alone writes the rollout's videos and record, after the gather: the others train on."""
    runs = tmp_path / "runs"
    errors = ddp_errors(FILL_RANK_0_DISK_AT_ROLLOUT, tmp_path, *tiny(lift_hdf5, runs, "--trainer.max_steps", "4",
                                                                     "--rollout.n_episodes", "2",
                                                                     "--rollout.max_steps", "8"))
    assert errors == [
        f"udit: error: {runs / 'version_0'}: the rollout at step 4 cannot be recorded (No space left on device); "
        "training stopped",
        "udit: error: recording a rollout failed in another process, whose line says why: every process stopped",
    ]


@pytest.mark.slow
def test_act_trains_rolls_out_and_evaluates_from_the_same_config(lift_hdf5: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    runs = tmp_path / "runs"
    flags = tiny(lift_hdf5, runs, "--model", "ACTPolicy", "--model.n_heads", "2", "--trainer.max_steps", "4",
                 "--rollout.n_episodes", "1", "--rollout.max_steps", "8", "--wandb.mode", "disabled")
    i = flags.index("--model.head_dim")  # a diffusion knob: ACT refuses it
    cli = UditCLI(flags[:i] + flags[i + 2 :])
    assert isinstance(cli.model, ACTPolicy) and cli.model.hparams.width == 16  # shared flags carry over
    assert "rollout/success_rate" in cli.trainer.logged_metrics
    ckpt = runs / "version_0" / "checkpoints" / "last.ckpt"
    assert isinstance(load_policy(ckpt), ACTPolicy)
    out = tmp_path / "act.json"
    main(["eval", "--ckpt_path", str(ckpt), "--n_episodes", "1", "--max_steps", "8", "--out", str(out)])
    assert json.loads(out.read_text())["n_episodes"] == 1
