"""udit grid: a grid file's cells x seeds run as udit fit runs, resumably, by local processes or submitit."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from udit.errors import UditError
from udit.study.grid import load_grid, run_grid, status

ROOT = Path(__file__).resolve().parents[1]


def grid_file(folder: Path, data: Path | None = None, **changes) -> Path:
    """A grid of the default config, at a few seconds per run when ``data`` is the small test file."""
    # Two sampling steps, not the default 10: the report scores each checkpoint with frozen acting,
    # whose ONNX trace unrolls every step (most of a tiny run's evaluation), and the rollouts sample less.
    flags = [] if data is None else [
        "--data.path", str(data), "--model.width", "16", "--model.head_dim", "8", "--data.batch_size", "32",
        "--model.num_inference_steps", "2", "--trainer.max_steps", "10", "--rollout.n_episodes", "1",
        "--rollout.max_steps", "20", "--rollout.n_videos", "0", "--wandb.mode", "disabled",
        "--trainer.enable_progress_bar", "false"]
    spec = {"name": "tiny", "base": str(ROOT / "configs" / "udit.yaml"), "flags": flags,
            "protocol": {"episodes": 2, "seed_blocks": 2, "top_k": 3, "max_steps": 20},
            "axes": {"block": {"adaln": [], "cross_attn": ["--model.block=cross_attn"]},
                     "decoder": {"asymmetric": [], "symmetric": ["--model.decoder=symmetric"]}},
            "seeds": [0, 1], "root": str(folder / "runs"), **changes}
    path = folder / "grid.yaml"
    path.write_text(yaml.safe_dump({k: v for k, v in spec.items() if v is not None}))
    return path


def test_cells_are_the_cross_product_named_after_their_values(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path))
    assert [r.name for r in grid.runs] == [f"{c}/seed{s}" for c in ("adaln-asymmetric", "adaln-symmetric",
                                                                     "cross_attn-asymmetric", "cross_attn-symmetric")
                                           for s in (0, 1)]
    run = grid.runs[7]
    assert run.folder == tmp_path / "runs" / "cross_attn-symmetric" / "seed1"
    assert run.args[:3] == ["fit", "--config", str(ROOT / "configs" / "udit.yaml")]
    tail = ["--model.block=cross_attn", "--model.decoder=symmetric", "--seed_everything", "1",
            "--trainer.default_root_dir", str(run.folder), "--wandb.name", "tiny/cross_attn-symmetric/seed1",
            "--wandb.group", "tiny", "--wandb.tags", '["block=cross_attn", "decoder=symmetric", "seed=1"]',
            "--ckpt_path", "last"]
    assert run.args[3:] == tail
    assert {status(r) for r in grid.runs} == {"pending"}


def test_an_explicit_cell_list_runs_only_those_cells(tmp_path: Path) -> None:
    cells = [{"block": "adaln", "decoder": "asymmetric"}, {"block": "cross_attn", "decoder": "symmetric"}]
    grid = load_grid(grid_file(tmp_path, cells=cells, seeds=[3]))
    assert [r.name for r in grid.runs] == ["adaln-asymmetric/seed3", "cross_attn-symmetric/seed3"]


@pytest.mark.parametrize("changes, message", [
    ({"seed": [0]}, "unknown key(s) seed; a grid file takes axes, base, cells, flags, name, protocol, reuse, root, "
                    "seeds, tune"),
    ({"reuse": "other.yaml"}, "reuse must be a list of grid files, relative to this one; got 'other.yaml'"),
    ({"reuse": ["other.yaml"]}, "reuse 'other.yaml': no such grid file"),
    ({"reuse": ["grid.yaml"]}, "reuse 'grid.yaml' names this grid itself"),
    ({"tune": {"axes": ["lr"], "seed": 0}}, "tune.axes must list axes of the grid (block, decoder), got ['lr']"),
    ({"tune": {"axes": ["block", "decoder"], "seed": 0}}, "tune.axes names every axis; one must be left for the"),
    ({"tune": {"axes": ["decoder"], "seed": 5}}, "tune.seed 5 is not one of the grid's seeds [0, 1]"),
    ({"tune": ["decoder"]}, "tune must be {axes: [axis, ...], seed: S}, got ['decoder']"),
    ({"protocol": {"episodes": 0}}, "protocol.episodes must be an integer >= 1, got 0"),
    ({"protocol": {"episodes": True}}, "protocol.episodes must be an integer >= 1, got True"),
    ({"protocol": {"last": "no"}}, "protocol.last must be true or false, got 'no'"),
    ({"protocol": {"last": 0}}, "protocol.last must be true or false, got 0"),
    ({"protocol": {"blocks": 3}}, "protocol takes episodes, seed_blocks, top_k, max_steps, n_workers, last, rank; "
                                  "got ['blocks']"),
    ({"protocol": {"rank": "best"}}, "protocol.rank must be one of rollouts, own, got 'best'"),
    ({"base": "nope.yaml"}, "base 'nope.yaml': no such config ("),
    ({"axes": {"block": []}}, "axes.block must map each value name to a list of flags"),
    ({"axes": {"block": {"a": "--model.block=film"}}}, "axes.block.a must be a list of udit fit flags"),
    ({"cells": [{"block": "film", "decoder": "symmetric"}]}, "cells[0].block: 'film' is not one of adaln, cross_attn"),
    ({"cells": [{"block": "adaln"}]}, "cells[0] must give a value for each axis (block, decoder)"),
    ({"seeds": [0, 0]}, "seeds lists a seed twice: [0, 0]"),
    ({"seeds": [-1]}, "seeds must be a list of integers >= 0, got [-1]"),
])
def test_a_bad_grid_file_is_one_line_naming_the_key(changes: dict, message: str, tmp_path: Path) -> None:
    path = grid_file(tmp_path, **changes)
    with pytest.raises(UditError) as e:
        load_grid(path)
    assert str(e.value).startswith(f"{path}: {message}")


@pytest.mark.parametrize("name, content, message", [
    ("demos.hdf5", b"\x89HDF\r\n\x1a\n\x00\xff", "not a grid file (expected YAML text, found binary data)"),
    ("grid.yaml", b"- block\n- mask\n", "a grid file is a mapping with base, axes and seeds; got a YAML list"),
    ("grid.yaml", b"", "a grid file is a mapping with base, axes and seeds; got an empty file"),
    ("grid.yaml", b"axes: [block\n", "not valid YAML (while parsing a flow sequence"),
])
def test_a_file_that_is_no_grid_is_one_line_naming_it(name: str, content: bytes, message: str, tmp_path: Path,
                                                      udit_here: Callable) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    done = udit_here("grid", str(path), "--dry_run", cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"udit: error: {path}: {message}")
    assert path.read_bytes() == content and list(tmp_path.iterdir()) == [path]


def test_a_cell_whose_flags_would_be_refused_stops_the_grid_before_any_run(tmp_path: Path) -> None:
    path = grid_file(tmp_path, axes={"backbone": {"unet": ["--model.backbone=unet", "--model.block=film"]}})
    with pytest.raises(UditError, match=r"^grid cell unet: --model.block='film' does not apply to backbone 'unet'"):
        run_grid(load_grid(path))
    assert not (tmp_path / "runs").exists()


def test_slurm_dry_run_prints_each_job_and_submits_nothing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from udit.cli import main

    main(["grid", str(grid_file(tmp_path)), "--executor", "slurm", "--dry_run", "--partition", "gpu",
          "--timeout_min", "600"])
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 9 and out[0].startswith("would run adaln-asymmetric/seed0 (slurm): udit fit --config ")
    assert out[-1] == ("each as one SLURM job: partition=gpu, timeout_min=600, gpus_per_node=1, cpus_per_task=8, "
                       "mem_gb=None")
    assert not (tmp_path / "runs").exists()


def test_dry_run_lines_paste_into_a_shell_as_the_arguments_each_run_gets(tmp_path: Path,
                                                                      udit_here: Callable) -> None:
    folder = tmp_path / "with space"
    folder.mkdir()
    path = grid_file(folder, cells=[{"block": "adaln", "decoder": "asymmetric"}], seeds=[0])
    done = udit_here("grid", str(path), "--dry_run", cwd=tmp_path)
    (line,) = done.stdout.strip().splitlines()
    command = line.split(": udit ", 1)[1]
    # What a shell makes of the pasted line: the tags' JSON and the folder's space survive it.
    pasted = subprocess.run(["bash", "-c", f"printf '%s\\n' {command}"], capture_output=True, text=True)
    assert pasted.stdout.splitlines() == load_grid(path).runs[0].args


def completed_fits(run_folder: Path) -> int:
    log = run_folder / "fit.log"
    return log.read_text().count("(last.ckpt at step") if log.exists() else 0  # udit fit's closing line


@pytest.mark.slow
def test_a_killed_grid_run_again_completes_only_the_missing_runs(lift_hdf5: Path, tmp_path: Path,
                                                                 udit_here: Callable) -> None:
    """A grid killed mid-run and run again trains only the runs it lacks, and reports them all. Run
    again with --publish, it also scores and publishes each run as it finishes (checked here rather
    than on a grid trained for it alone: the runs are what costs)."""
    import json

    from udit.policy import OBS_CHECK_VERSION

    cells = [{"block": "adaln", "decoder": "asymmetric"}, {"block": "cross_attn", "decoder": "symmetric"}]
    path = grid_file(tmp_path, lift_hdf5, cells=cells)
    command = [sys.executable, "-m", "udit.cli", "grid", str(path)]
    proc = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    grid = load_grid(path)
    deadline = time.time() + 300
    while time.time() < deadline and status(grid.runs[0]) != "done":
        time.sleep(0.2)
    while time.time() < deadline and status(grid.runs[1]) != "running":
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the grid and the fit it runs, as a lost node would
    proc.wait()
    assert [status(r) for r in grid.runs] == ["done", "pending", "pending", "pending"]

    (tmp_path / "page").mkdir()  # the results page the grid publishes to as its runs finish
    (tmp_path / "page" / "study.yaml").write_text(yaml.safe_dump({
        "title": "Tiny", "sections": [{"grid": "tiny", "title": "Tiny grid", "seeds": 2,
                                       "claims": [["adaln-asymmetric", "cross_attn-symmetric"]]}]}))
    page = tmp_path / "page.md"
    done = udit_here(*command[3:], "--jobs", "2", "--publish", str(page), cwd=tmp_path)  # its fits are processes
    assert done.returncode == 0, done.stderr[-2000:]
    assert "tiny: 4 runs: 4 done, 0 running, 0 queued, 0 failed, 0 pending" in done.stdout.splitlines()
    assert [completed_fits(r.folder) for r in grid.runs] == [1, 1, 1, 1]  # none twice
    # --publish: each run that finished here was scored and in the page's CSV before the next one ended
    # (two at a time: in either order), so a machine that goes away keeps every run it finished.
    published = sorted(line for line in done.stdout.splitlines() if "scored, and published" in line)
    assert published == sorted(f"{r.training_name}: scored, and published to {page}" for r in grid.runs[1:])
    page_rows = list(csv.DictReader((tmp_path / "page" / "tiny.csv").open()))
    assert sorted({(r["cell"], r["seed"]) for r in page_rows}) == [
        ("adaln-asymmetric", "0"), ("adaln-asymmetric", "1"), ("cross_attn-symmetric", "0"),
        ("cross_attn-symmetric", "1")]
    assert "| adaln-asymmetric |" in page.read_text()
    again = udit_here(*command[3:], cwd=tmp_path)  # nothing left to train: the grid in this process
    assert again.returncode == 0 and [completed_fits(r.folder) for r in grid.runs] == [1, 1, 1, 1]
    assert "evaluating" not in again.stdout  # its report found every evaluation cached

    # The grid ended with its report: every kept checkpoint of every run over both seed blocks.
    assert ("| cell | top-3 mean | std | 95% interval | last ckpt mean | top-3 by own score | seeds | "
            "episodes per ckpt | train min |") in done.stdout
    out = tmp_path / "runs" / "report"
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 8 and {r["kind"] for r in rows} == {"best", "last"}  # 1 best (one rollout) + last, x 4
    assert all(r["episodes"] == "4" and len(r["block_successes"].split(";")) == 2 for r in rows)
    table = (out / "results.md").read_text()
    assert "| adaln-asymmetric |" in table and "| cross_attn-symmetric |" in table and "| 2 | 4 |" in table
    assert (out / "success_per_cell.png").stat().st_size > 1000 and (out / "success_vs_step.png").stat().st_size > 1000
    cached = sorted((grid.runs[0].folder).glob("version_*/eval/*.json"))
    assert len(cached) == 4  # two checkpoints x two blocks
    assert all(json.loads(p.read_text())["obs_check"] == OBS_CHECK_VERSION for p in cached)  # the check it ran under
    curves = list(csv.DictReader((out / "rollouts.csv").open()))
    assert len(curves) == 4 and {r["step"] for r in curves} == {"10"}  # one rollout, at the end of each run
    run_notebook(path)

    # Published by udit grid report: the grid's CSVs beside a results page, and the page made from them.
    published = udit_here("grid", "report", str(path), "--publish", str(tmp_path / "page.md"), "--wandb.mode",
                          "disabled", cwd=tmp_path)
    assert published.returncode == 0 and "evaluating" not in published.stdout, published.stderr[-2000:]
    assert (tmp_path / "page" / "tiny.csv").read_bytes() == (out / "results.csv").read_bytes()
    page_text = page.read_text()
    assert "| Tiny grid | adaln-asymmetric | cross_attn-symmetric |" in page_text
    assert "| adaln-asymmetric |" in page_text
    assert sorted(p.name for p in (tmp_path / "page").glob("*.png")) == ["tiny_cells.png", "tiny_curves.png"]


def test_a_grid_that_runs_nothing_or_ends_in_slurm_jobs_refuses_to_publish(tmp_path: Path,
                                                                           udit_here: Callable) -> None:
    """The refusals of udit grid --publish, before any run; what it publishes as each run finishes is
    checked by test_a_killed_grid_run_again_completes_only_the_missing_runs."""
    path = grid_file(tmp_path, cells=[{"block": "adaln", "decoder": "asymmetric"}])
    (tmp_path / "page").mkdir()
    (tmp_path / "page" / "study.yaml").write_text(yaml.safe_dump({
        "title": "Tiny", "sections": [{"grid": "tiny", "title": "Tiny grid", "seeds": 2}]}))
    page = tmp_path / "page.md"
    for flags, why in [(["--dry_run"], "--dry_run runs nothing to publish"),
                       (["--status"], "--status runs nothing to publish"),
                       (["--executor", "slurm"], "SLURM's runs end in their jobs: run udit grid report GRID "
                                                 "--publish PAGE once they have")]:
        refused = udit_here("grid", str(path), "--publish", str(page), *flags, cwd=tmp_path)
        assert refused.returncode == 2 and refused.stderr.splitlines() == [f"udit: error: --publish: {why}"]
    assert not page.exists()


def run_notebook(grid: Path) -> None:
    """notebooks/grid_results.ipynb, executed in a real kernel on ``grid``'s results."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / "grid_results.ipynb", as_version=4)
    parameters = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    parameters.source = f"GRID = {str(grid)!r}\nROOT = None"
    # From notebooks/, where Jupyter starts it.
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "tiny: 4 of 4 runs finished" in text and "adaln-asymmetric" in text and "cross_attn-symmetric" in text
    assert "nan" not in text
    assert any("image/png" in o.get("data", {}) for o in nb.cells[-1].outputs)  # the two plots


@pytest.mark.slow
def test_the_grid_runs_through_submitits_local_executor(lift_hdf5: Path, tmp_path: Path) -> None:
    path = grid_file(tmp_path, lift_hdf5, cells=[{"block": "cross_attn", "decoder": "asymmetric"}], seeds=[1])
    run_grid(load_grid(path), executor="submitit-local", jobs=2)
    grid = load_grid(path)
    assert [status(r) for r in grid.runs] == ["done"] and completed_fits(grid.runs[0].folder) == 1
    assert list((tmp_path / "runs" / ".submitit").glob("*/*_result.pkl"))  # submitit ran it
    config = yaml.safe_load((grid.runs[0].folder / "version_0" / "config.yaml").read_text())
    assert config["model"]["init_args"]["block"] == "cross_attn" and config["seed_everything"] == 1


@pytest.mark.slow
def test_a_grid_runs_wandb_run_holds_its_whole_config_group_and_cell_tags(lift_hdf5: Path, tmp_path: Path) -> None:
    from udit.training.cli import UditCLI

    path = grid_file(tmp_path, lift_hdf5, cells=[{"block": "cross_attn", "decoder": "symmetric"}], seeds=[4])
    run = load_grid(path).runs[0]
    cli = UditCLI([*run.args, "--wandb.mode", "offline"])
    experiment = cli.trainer.logger.experiment
    assert experiment.group == "tiny" and experiment.name == "tiny/cross_attn-symmetric/seed4"
    assert experiment.tags == ("block=cross_attn", "decoder=symmetric", "seed=4")
    config = dict(experiment.config)
    assert config["data"]["path"] == str(lift_hdf5) and config["data"]["batch_size"] == 32
    assert config["trainer"]["max_steps"] == 10 and config["seed_everything"] == 4
    assert config["rollout"]["max_steps"] == 20 and config["ema"]["power"] == 0.75
    assert config["model"]["init_args"]["decoder"] == "symmetric"
    assert cli.trainer.callback_metrics["rollout/best_success_rate"] >= cli.trainer.callback_metrics[
        "rollout/success_rate"]


def test_a_runs_score_is_the_mean_of_its_top_checkpoints_by_rollout_success(tmp_path: Path) -> None:
    from udit.study.report import Scored, run_score
    from udit.study.stats import interval95

    run = load_grid(grid_file(tmp_path)).runs[0]

    def ckpt(name: str, kind: str, step: int, success: float) -> Scored:
        return Scored(run, name, kind, step, [success, success], 4)

    scored = [ckpt("best-epoch0001-step000010-success0.90.ckpt", "best", 10, 0.5),
              ckpt("best-epoch0003-step000020-success1.00.ckpt", "best", 20, 0.7),
              ckpt("best-epoch0005-step000030-success0.90-v1.ckpt", "best", 30, 0.9),  # Lightning's -vN
              ckpt("last.ckpt", "last", 40, 0.2)]
    assert run_score(scored, top_k=2) == (pytest.approx(0.6), 0.2)  # 1.00 then the earlier 0.90
    assert run_score(scored, top_k=3) == (pytest.approx(0.7), 0.2)
    assert run_score(scored[3:], top_k=3) == (0.2, 0.2)  # no rollouts: the last checkpoint alone
    # The paper's rule ranks by the fresh scores themselves: never below udit's, which they do not pick.
    assert run_score(scored, top_k=2, rank="own") == (pytest.approx(0.8), 0.2)  # 0.9 and 0.7
    assert run_score(scored, top_k=1, rank="own")[0] >= run_score(scored, top_k=1)[0]
    assert interval95([0.5, 0.7, 0.9]) == pytest.approx(4.302653 * 0.2 / 3 ** 0.5)


def test_the_shipped_grids_run_only_cells_udit_fit_accepts(tmp_path: Path) -> None:
    from udit.study.grid import check_run

    grids = sorted((ROOT / "configs" / "grid").rglob("*.yaml"))
    assert [g.relative_to(ROOT / "configs" / "grid").as_posix() for g in grids] == [
        "ablations.yaml", "action_signal.yaml", "backbones.yaml", "data_scaling.yaml", "diagnostics.yaml",
        "paired_pilot.yaml", "paper/ablations.yaml", "paper/backbones.yaml", "paper/data_scaling.yaml", "pilot.yaml",
        "robustness.yaml"]
    cells = {}
    for path in grids:
        grid = load_grid(path, root=tmp_path / path.stem)
        for run in {r.cell: r for r in grid.runs}.values():
            check_run(run)  # parses as udit fit would, and refuses a knob that would not take effect
        cells[path.relative_to(ROOT / "configs" / "grid").as_posix()] = sorted({r.cell for r in grid.runs})
        one_seed = path.name in ("pilot.yaml", "diagnostics.yaml", "paired_pilot.yaml", "action_signal.yaml")
        assert {r.seed for r in grid.runs} == ({0} if one_seed else {0, 1, 2})
    variants = ["adaln", "causal", "cross_attn", "film_extra", "symmetric"]
    assert cells["paper/ablations.yaml"] == variants
    assert cells["ablations.yaml"] == [*(f"lift_d10-{v}" for v in variants), "stack-adaln", "stack-causal"]
    assert cells["backbones.yaml"] == [f"{b}-lr{lr}-k{k}" for b in ("act", "dit", "transformer", "udit", "unet")
                                       for lr in ("0.0003", "0.001") for k in (1, 2)]
    assert cells["paper/backbones.yaml"] == ["act", "dit", "transformer", "udit", "unet", "unet_93m"]
    assert cells["data_scaling.yaml"] == [f"{b}-d{n}" for b in ("dit", "udit") for n in (10, 100)]
    assert cells["paired_pilot.yaml"] == cells["action_signal.yaml"] == ["dit", "udit", "unet"]
    assert cells["pilot.yaml"] == [f"{t}-{b}" for t in ("can", "door", "lift_d10", "lift_d10_h32", "square", "stack")
                                   for b in ("udit", "unet")]
    assert cells["diagnostics.yaml"] == ["dit-h32", "dit-h32_padded", "dit-long", "dit-table", "udit-deep", "udit-h32",
                                         "udit-h32_padded", "udit-long", "udit-table"]
    paper = load_grid(ROOT / "configs" / "grid" / "paper" / "ablations.yaml").protocol
    assert paper.episodes == 100 and paper.seed_blocks == 3
    conditions = ["normal", "weak_light", "dark", "distractors", "similar_distractors", "table", "camera"]
    assert cells["robustness.yaml"] == sorted(f"{b}-{c}" for b in ("udit", "unet") for c in conditions)
    robustness = load_grid(grids[-1], root=tmp_path / "robustness")
    assert sorted({r.training for r in robustness.runs}) == ["udit", "unet"]  # trained once per backbone and seed


def test_a_cells_config_does_not_undo_the_grids_flags() -> None:
    """data_scaling's cells name a config (its base sets demo_episodes 100); the grid's 112 still holds."""
    from udit.training.cli import UditCLI

    run = next(r for r in load_grid(ROOT / "configs" / "grid" / "data_scaling.yaml").runs if r.cell == "dit-d100")
    args = run.args[1:run.args.index("--ckpt_path")]
    config = UditCLI(args, run=False, instantiate=False).config
    assert (config.data.demo_episodes, config.data.n_demos, config.model.init_args.backbone) == (112, 100, "dit")


def test_a_run_held_by_a_live_process_or_done_is_not_started_again(tmp_path: Path) -> None:
    import json
    import socket

    from udit.study.grid import run_one

    run = load_grid(grid_file(tmp_path)).runs[0]
    run.folder.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        mark = {"host": socket.gethostname(), "pid": 999999999, "fit_pid": holder.pid}  # its grid died, its fit runs
        (run.folder / "running.json").write_text(json.dumps(mark))
        assert status(run) == "running" and run_one(run.args, str(run.folder), 1) is None
    finally:
        holder.kill()
        holder.wait()
    assert status(run) == "pending"  # the mark of dead processes counts for nothing
    (run.folder / "done.json").write_text("{}")
    assert run_one(run.args, str(run.folder), 1) is None and not (run.folder / "fit.log").exists()


def test_slurm_runs_take_one_gpu_each(tmp_path: Path) -> None:
    from udit.study.grid import Slurm

    with pytest.raises(UditError, match=r"^--gpus 2: a grid run is one SLURM task on one GPU"):
        run_grid(load_grid(grid_file(tmp_path)), executor="slurm", slurm=Slurm(gpus_per_node=2))


def test_cells_runs_only_the_cells_named(tmp_path: Path, udit_here: Callable) -> None:
    path = grid_file(tmp_path)
    done = udit_here("grid", str(path), "--cells", "cross_attn-symmetric", "adaln-asymmetric", "--dry_run",
                     cwd=tmp_path)
    assert done.returncode == 0
    assert [line.split()[2] for line in done.stdout.splitlines()] == [
        "adaln-asymmetric/seed0", "adaln-asymmetric/seed1", "cross_attn-symmetric/seed0", "cross_attn-symmetric/seed1"]
    by_value = udit_here("grid", str(path), "--cells", "symmetric", "--dry_run", cwd=tmp_path)
    assert [line.split()[2] for line in by_value.stdout.splitlines()] == [
        "adaln-symmetric/seed0", "adaln-symmetric/seed1", "cross_attn-symmetric/seed0", "cross_attn-symmetric/seed1"]
    refused = udit_here("grid", str(path), "--cells", "adaln-asym", "--dry_run", cwd=tmp_path)
    assert refused.returncode == 2 and refused.stderr.splitlines() == [
        f"udit: error: --cells adaln-asym: neither a cell of {path} nor an axis value of one; its cells are "
        "adaln-asymmetric, adaln-symmetric, cross_attn-asymmetric, cross_attn-symmetric"]
    assert not (tmp_path / "runs").exists()


def fake_finished(run, grid, successes: dict[str, float]) -> None:
    """A finished run whose kept checkpoints (name -> eval success) are already evaluated and cached."""
    import json

    folder = run.folder / "version_0"
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "eval").mkdir()
    for name, success in successes.items():
        ckpt = folder / "checkpoints" / name
        ckpt.write_bytes(b"weights")
        stamp = {"size": ckpt.stat().st_size, "mtime_ns": ckpt.stat().st_mtime_ns}
        for block in range(grid.protocol.seed_blocks):
            seeds = grid.protocol.seeds(block)
            cache = folder / "eval" / f"{ckpt.stem}-seed{seeds[0]}-n{len(seeds)}-steps{grid.protocol.max_steps}.json"
            cache.write_text(json.dumps({"checkpoint": stamp, "step": 10, "success_rate": success}))
    (run.folder / "done.json").write_text(json.dumps({"exit": 0, "minutes": 1.0}))


def test_every_scored_episode_is_recorded_published_and_pairs_two_methods_by_start_seed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every method is scored on the same start states, so the record keeps each episode: the report's
    episodes.csv and the page's <grid>.episodes.csv, from which a paired difference is a few lines."""
    import json

    import udit.checkpoints
    from udit.study.publish import copy_results
    from udit.study.report import report

    grid = load_grid(grid_file(tmp_path, protocol={"episodes": 3, "seed_blocks": 1, "top_k": 1, "last": False}))
    adaln, causal = grid.runs[0], next(r for r in grid.runs if r.cell != grid.runs[0].cell)
    wins = {adaln.cell: [True, True, False], causal.cell: [True, False, False]}
    for run in (adaln, causal):
        name = "best-epoch0001-step000010-success1.00.ckpt"
        fake_finished(run, grid, {name: sum(wins[run.cell]) / 3})
        (run.folder / "version_0" / "checkpoints" / "last.ckpt").write_bytes(b"weights, never evaluated")
        cache = next((run.folder / "version_0" / "eval").glob("*.json"))
        record = json.loads(cache.read_text())
        record["episodes"] = [{"seed": 200000 + i, "success": w, "length": 90 if w else 400}
                              for i, w in enumerate(wins[run.cell])]
        cache.write_text(json.dumps(record))
    monkeypatch.setattr(udit.checkpoints, "load_policy", lambda path: pytest.fail(f"evaluated {path}"))
    folder = report(grid, progress=False)
    rows = list(csv.DictReader(open(folder / "episodes.csv")))
    assert [(r["cell"], r["episode_seed"], r["success"], r["length"]) for r in rows] == [
        (run.cell, str(200000 + i), str(int(w)), "90" if w else "400")
        for run in (adaln, causal) for i, w in enumerate(wins[run.cell])]
    assert {r["counted"] for r in rows} == {"1"}  # each run's one best checkpoint is its score
    copy_results(folder, grid, tmp_path / "results.md")
    published = tmp_path / "results" / "tiny.episodes.csv"
    assert published.read_bytes() == (folder / "episodes.csv").read_bytes()
    # The paired difference the page's readers recompute: per start seed, one method's success minus the other's.
    by = {}
    for r in csv.DictReader(open(published)):
        by.setdefault(r["cell"], {})[int(r["episode_seed"])] = int(r["success"])
    shared = sorted(set(by[adaln.cell]) & set(by[causal.cell]))
    assert [by[adaln.cell][s] - by[causal.cell][s] for s in shared] == [0, 1, 0]


def test_a_report_of_runs_that_measured_their_sampled_action_error_ranks_it_against_success(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 37's question, answered by the report: per cell, Spearman's rho between each signal a
    run without a simulator has and the success of the rollout after it, as a CSV, a table and a plot."""
    import json

    import udit.checkpoints
    from udit.study.report import report

    grid = load_grid(grid_file(tmp_path, protocol={"episodes": 3, "seed_blocks": 1, "top_k": 1, "last": False}))
    first, other = grid.runs[0], next(r for r in grid.runs if r.cell != grid.runs[0].cell)
    # first: the error falls as success rises (a useful signal), its loss does not follow; other: no errors recorded
    records = [(100, 0.30, 0.10, 0.0), (200, 0.20, 0.08, 0.3), (300, 0.10, 0.09, 0.6), (400, 0.05, 0.07, 0.9)]
    for run in (first, other):
        fake_finished(run, grid, {"best-epoch0001-step000010-success1.00.ckpt": 1.0})
        folder = run.folder / "version_0"
        (folder / "checkpoints" / "last.ckpt").write_bytes(b"weights, never evaluated")
        (folder / "rollouts.jsonl").write_text("".join(
            json.dumps({"step": step, "success_rate": ok, "n_episodes": 10}) + "\n" for step, _, _, ok in records))
    (first.folder / "version_0" / "val_action.jsonl").write_text("".join(
        json.dumps({"step": step, "val_action/min_mse": e, "val_action/mse": 2 * e, "val_loss": loss}) + "\n"
        for step, e, loss, _ in records))
    monkeypatch.setattr(udit.checkpoints, "load_policy", lambda path: pytest.fail(f"evaluated {path}"))
    folder = report(grid, progress=False)
    rows = list(csv.DictReader(open(folder / "signals.csv")))
    assert rows == [{"grid": "tiny", "cell": first.cell, "pairs": "4", "rho_min_mse": "-1.0000", "rho_mse": "-1.0000",
                     "rho_val_loss": "-0.8000"}]
    markdown = (folder / "results.md").read_text()
    assert f"| {first.cell} | 4 | -1.00 | -1.00 | -0.80 |" in markdown and other.cell + " | 4" not in markdown
    assert (folder / "signals.png").read_bytes()[:4] == b"\x89PNG"


def test_a_protocol_without_the_last_checkpoint_scores_the_top_ones_alone(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """protocol last: false evaluates only the best checkpoints (a run without any still scores its
    last), and the tables say the last checkpoint was not scored instead of printing a number."""
    import udit.checkpoints
    from udit.study.report import cell_table, report, run_score, score_kept

    grid = load_grid(grid_file(tmp_path, protocol={"episodes": 2, "seed_blocks": 2, "top_k": 3, "last": False}))
    assert grid.protocol.last is False
    with_best, without = grid.runs[0], next(r for r in grid.runs if r.cell != grid.runs[0].cell)
    fake_finished(with_best, grid, {"best-epoch0001-step000010-success1.00.ckpt": 0.5})
    (with_best.folder / "version_0" / "checkpoints" / "last.ckpt").write_bytes(b"weights, never evaluated")
    fake_finished(without, grid, {"last.ckpt": 0.25})

    def no_evaluation(path: Path) -> None:
        raise AssertionError(f"evaluated {path.name}")

    monkeypatch.setattr(udit.checkpoints, "load_policy", no_evaluation)
    scored = {r.name: score_kept(r, grid, progress=False) for r in (with_best, without)}
    assert [s.checkpoint for s in scored[with_best.name]] == ["best-epoch0001-step000010-success1.00.ckpt"]
    assert [s.checkpoint for s in scored[without.name]] == ["last.ckpt"]
    top, last = run_score(scored[with_best.name], grid.protocol.top_k)
    assert top == 0.5 and last != last  # NaN: not scored, not a number
    assert run_score(scored[without.name], grid.protocol.top_k) == (0.25, 0.25)

    folder = report(grid, progress=False)
    rows = list(csv.DictReader(open(folder / "results.csv")))
    assert [(r["cell"], r["checkpoint"]) for r in rows] == [
        (with_best.cell, "best-epoch0001-step000010-success1.00.ckpt"), (without.cell, "last.ckpt")]
    page = (folder / "results.md").read_text()
    assert "the last checkpoint is not scored (protocol last: false)" in page
    assert f"| {with_best.cell} | 0.500 | n/a | n/a (one seed) | n/a | 0.500 | 1 of 2 | 4 | 1.0 |" in page
    assert f"| {without.cell} | 0.250 | n/a | n/a (one seed) | 0.250 | 0.250 | 1 of 2 | 4 | 1.0 |" in page
    cells = cell_table(grid.runs, 3, scored)
    assert [c["top"] for c in cells] == [[0.5], [0.25]]


def test_a_cached_report_shows_the_runs_already_evaluated_and_evaluates_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    """udit grid report --cached: what a grid has scored so far, while it still evaluates the rest
    (a study in pieces publishes each finished cell); a run not yet evaluated is left out."""
    import torch

    import udit.checkpoints
    from udit.cli import report_main

    path = grid_file(tmp_path)
    grid = load_grid(path)
    scored, unscored = grid.runs[0], next(r for r in grid.runs if r.cell != grid.runs[0].cell)
    fake_finished(scored, grid, {"best-epoch0001-step000010-success1.00.ckpt": 0.5, "last.ckpt": 0.25})
    fake_finished(unscored, grid, {})
    torch.save({"state_dict": {}, "hyper_parameters": {}}, unscored.folder / "version_0" / "checkpoints" / "last.ckpt")

    def no_evaluation(path: Path) -> None:
        raise AssertionError(f"evaluated {path.name}")

    monkeypatch.setattr(udit.checkpoints, "load_policy", no_evaluation)
    report_main([str(path), "--cached", "--wandb.mode", "disabled"])
    rows = list(csv.DictReader(open(grid.root / "report" / "results.csv")))
    assert {(r["cell"], r["seed"]) for r in rows} == {(scored.cell, "0")}
    assert "1 of 8 runs finished and scored" in capsys.readouterr().out
    with pytest.raises(AssertionError, match="evaluated last.ckpt"):  # without --cached, it evaluates
        report_main([str(path), "--wandb.mode", "disabled"])
    (scored.folder / "done.json").unlink()
    with pytest.raises(UditError, match="no finished run has its evaluations cached yet; run udit grid report "
                                        "without --cached"):
        report_main([str(path), "--cached", "--wandb.mode", "disabled"])


def test_each_method_runs_its_other_seeds_only_at_the_tuning_pick(tmp_path: Path, udit_here: Callable) -> None:
    """The same tuning budget for every method: each cell's seed 0 first, then seeds 1 and 2 of each
    method's best cell at seed 0 alone (a tie keeps the cell listed first)."""
    from udit.study.report import tuning_picks, tuning_scores

    axes = {"block": {"adaln": [], "cross_attn": ["--model.block=cross_attn"]},
            "lr": {"fast": ["--model.lr", "0.001"], "slow": ["--model.lr", "0.0003"]}}
    path = grid_file(tmp_path, axes=axes, tune={"axes": ["lr"], "seed": 0}, seeds=[0, 1, 2])
    first = udit_here("grid", str(path), "--dry_run", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert [line.split()[2] for line in first.stdout.splitlines() if line.startswith("would run")] == [
        "adaln-fast/seed0", "adaln-slow/seed0", "cross_attn-fast/seed0", "cross_attn-slow/seed0"]
    assert ("the other seeds of adaln, cross_attn wait for all of the method's tuning runs (seed 0) to be done and "
            "scored; then run udit grid") in first.stdout
    waiting = udit_here("grid", str(path), "--status", cwd=tmp_path).stdout.splitlines()
    assert "waiting  adaln-fast/seed1" in waiting and waiting[-1].endswith("4 pending, 8 waiting, 0 unpicked")

    grid = load_grid(path)
    runs = {r.name: r for r in grid.runs}
    (runs["cross_attn-slow/seed0"].folder).mkdir(parents=True)
    (runs["cross_attn-slow/seed0"].folder / "failed.json").write_text('{"last_line": "udit: error: loss is NaN"}')
    blocked = udit_here("grid", str(path), "--seeds", "1", "--dry_run", cwd=tmp_path)
    assert blocked.stdout.splitlines() == [
        "the other seeds of adaln, cross_attn wait for all of the method's tuning runs (seed 0) to be done and scored; "
        "cross_attn-slow/seed0 failed (udit: error: loss is NaN); then run udit grid " f"{path} again"]
    (runs["cross_attn-slow/seed0"].folder / "failed.json").unlink()
    for cell, top, last in [("adaln-fast", 0.5, 0.9), ("adaln-slow", 0.8, 0.1), ("cross_attn-fast", 0.6, 0.6),
                            ("cross_attn-slow", 0.6, 0.7)]:
        fake_finished(runs[f"{cell}/seed0"], grid, {"best-epoch0001-step000010-success1.00.ckpt": top,
                                                    "last.ckpt": last})
    # Picked by the protocol's score (the top checkpoints'), not by the last checkpoint's.
    assert tuning_picks(grid, tuning_scores(grid)) == {
        "adaln-fast": "not picked", "adaln-slow": "picked",
        "cross_attn-fast": "picked", "cross_attn-slow": "not picked"}
    second = udit_here("grid", str(path), "--dry_run", cwd=tmp_path)
    assert [line.split()[2] for line in second.stdout.splitlines() if line.startswith("would run")] == [
        "adaln-slow/seed1", "adaln-slow/seed2", "cross_attn-fast/seed1", "cross_attn-fast/seed2"]
    assert "wait" not in second.stdout
    one_method = udit_here("grid", str(path), "--cells", "cross_attn", "--seeds", "2", "--dry_run", cwd=tmp_path)
    assert [line.split()[2] for line in one_method.stdout.splitlines()] == ["cross_attn-fast/seed2"]
    # one cell of a method: the pick is still made over all of the method's cells
    assert udit_here("grid", str(path), "--cells", "cross_attn-slow", "--dry_run", cwd=tmp_path).stdout == ""
    part = udit_here("grid", str(path), "--cells", "adaln-slow", "--seeds", "1", "--dry_run", cwd=tmp_path)
    assert [line.split()[2] for line in part.stdout.splitlines()] == ["adaln-slow/seed1"]
    state = udit_here("grid", str(path), "--status", cwd=tmp_path)
    assert state.stdout.splitlines()[-1] == ("tiny: 12 runs: 4 done, 0 running, 0 queued, 0 failed, 4 pending, "
                                             "0 waiting, 4 unpicked")
    refused = udit_here("grid", str(path), "--seeds", "3", "--dry_run", cwd=tmp_path)
    assert refused.returncode == 2 and refused.stderr.splitlines() == [
        f"udit: error: --seeds 3: not seeds of {path}; its seeds are 0, 1, 2"]


def test_a_grid_carried_to_another_machine_by_its_results_csv_runs_only_what_the_csv_lacks(
        tmp_path: Path, udit_here: Callable) -> None:
    """Run folders stay where they were made (a study run in sessions loses its machine): with the
    committed results CSV as --record, a fresh machine trains only the runs the CSV lacks, and each
    method's pick is made over the recorded scores, so its other seeds run where it left off."""
    from udit.study.report import report

    axes = {"block": {"adaln": [], "cross_attn": ["--model.block=cross_attn"]},
            "lr": {"fast": ["--model.lr", "0.001"], "slow": ["--model.lr", "0.0003"]}}
    path = grid_file(tmp_path, axes=axes, tune={"axes": ["lr"], "seed": 0}, seeds=[0, 1, 2])
    first = load_grid(path)
    runs = {r.name: r for r in first.runs}
    for cell, top in [("adaln-fast", 0.5), ("adaln-slow", 0.8), ("cross_attn-fast", 0.6)]:
        fake_finished(runs[f"{cell}/seed0"], first, {"best-epoch0001-step000010-success1.00.ckpt": top,
                                                      "last.ckpt": top})
    report(first, progress=False)
    record = first.root / "report" / "results.csv"
    elsewhere = ["--root", str(tmp_path / "fresh"), "--record", str(record)]

    planned = udit_here("grid", str(path), *elsewhere, "--dry_run", cwd=tmp_path)
    assert planned.returncode == 0, planned.stderr
    assert [line.split()[2] for line in planned.stdout.splitlines() if line.startswith("would run")] == [
        "cross_attn-slow/seed0", "adaln-slow/seed1", "adaln-slow/seed2"]
    assert planned.stdout.splitlines()[-1] == (
        "the other seeds of cross_attn wait for all of the method's tuning runs (seed 0) to be done and scored; "
        f"then run udit grid {path} --record {record} again")
    state = udit_here("grid", str(path), *elsewhere, "--status", cwd=tmp_path).stdout.splitlines()
    assert "recorded adaln-slow/seed0  (1.0 min, from the record)" in state
    assert state[-1] == ("tiny: 12 runs: 0 done, 0 running, 0 queued, 0 failed, 3 pending, 3 recorded, 4 waiting, "
                         "2 unpicked")
    # Without the record the fresh machine starts over: nothing is skipped unless asked.
    fresh = udit_here("grid", str(path), "--root", str(tmp_path / "fresh"), "--dry_run", cwd=tmp_path)
    assert len([line for line in fresh.stdout.splitlines() if line.startswith("would run")]) == 4

    def refused(text: str) -> list[str]:
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        out = udit_here("grid", str(path), "--root", str(tmp_path / "fresh"), "--record", str(bad), "--status",
                        cwd=tmp_path)
        assert out.returncode == 2
        return out.stderr.splitlines()

    lines = record.read_text().splitlines()
    assert refused(lines[0] + "\n" + lines[1].replace("tiny,", "other,", 1) + "\n") == [
        f"udit: error: --record {tmp_path / 'bad.csv'}: holds runs of grid other, not of tiny ({path})"]
    assert refused("\n".join([lines[0], *(line.replace(",4,", ",100,") for line in lines[1:])]) + "\n") == [
        f"udit: error: --record {tmp_path / 'bad.csv'}: scored over 100 episodes a checkpoint, and {path}'s protocol "
        "scores 4: a record of another protocol"]
    assert refused("cell,seed\nadaln-fast,0\n")[0].startswith(f"udit: error: --record {tmp_path / 'bad.csv'}: not "
                                                              "a grid's results CSV (no column block_successes")
    missing = udit_here("grid", str(path), "--record", "docs/results/tiny.csv", "--status", cwd=tmp_path)
    assert missing.stderr.splitlines() == ["udit: error: --record docs/results/tiny.csv: no such file; it is the "
                                           "results CSV that udit grid report --publish writes for this grid "
                                           "(docs/results/tiny.csv) or for a grid it reuses"]


def test_the_report_of_a_carried_grid_holds_the_recorded_runs_and_a_reusing_grid_takes_them_seed_for_seed(
        tmp_path: Path, udit_here: Callable, capsys: pytest.CaptureFixture) -> None:
    """A grid carried by its record reports the recorded runs beside its own (so publishing it keeps
    them); a grid that reuses it takes, from the same CSV and its rollouts, the runs of exactly its
    own training, seed for seed, as reuse links them on one machine, and trains only the rest."""
    import json

    from udit.study.grid import grid_status
    from udit.study.report import read_records, report

    path = grid_file(tmp_path, seeds=[0, 1])
    first = load_grid(path)
    done = {r.name: r for r in first.runs}["adaln-asymmetric/seed0"]
    fake_finished(done, first, {"best-epoch0001-step000010-success1.00.ckpt": 0.75, "last.ckpt": 0.5})
    (done.folder / "version_0" / "rollouts.jsonl").write_text(
        json.dumps({"step": 10, "success_rate": 1.0, "n_episodes": 1}) + "\n")
    report(first, progress=False)
    record = tmp_path / "tiny.csv"
    record.write_bytes((first.root / "report" / "results.csv").read_bytes())
    (tmp_path / "tiny.rollouts.csv").write_bytes((first.root / "report" / "rollouts.csv").read_bytes())

    carried = read_records(load_grid(path, root=tmp_path / "fresh"), [record])
    report(carried, progress=False)
    rows = list(csv.DictReader(open(carried.root / "report" / "results.csv")))
    assert [(r["cell"], r["seed"], r["kind"], r["success"]) for r in rows] == [
        ("adaln-asymmetric", "0", "best", "0.7500"), ("adaln-asymmetric", "0", "last", "0.5000")]
    assert (carried.root / "report" / "rollouts.csv").read_text().splitlines()[1:] == [
        "tiny,adaln-asymmetric,0,10,1.0000,1"]

    (tmp_path / "reuser").mkdir()
    reuser = grid_file(tmp_path / "reuser", name="reuser",
                       axes={"variant": {"full": [], "causal": ["--model.mask=causal"]}},
                       seeds=[0, 1], reuse=[str(path)], root=str(tmp_path / "reuser" / "runs"))
    planned = udit_here("grid", str(reuser), "--record", str(record), "--dry_run", cwd=tmp_path)
    assert planned.returncode == 0, planned.stderr
    assert [line.split()[2] for line in planned.stdout.splitlines()] == ["causal/seed0", "causal/seed1", "full/seed1"]
    taken = read_records(load_grid(reuser), [record, record])  # a training in two CSVs counts once
    report(taken, progress=False)
    rows = list(csv.DictReader(open(taken.root / "report" / "results.csv")))
    assert {(r["grid"], r["cell"], r["seed"], r["success"]) for r in rows} == {
        ("reuser", "full", "0", "0.7500"), ("reuser", "full", "0", "0.5000")}
    assert (taken.root / "report" / "rollouts.csv").read_text().splitlines()[1:] == ["reuser,full,0,10,1.0000,1"]
    other = udit_here("grid", str(path), "--record", str(taken.root / "report" / "results.csv"), "--status",
                      cwd=tmp_path)
    assert other.stderr.splitlines() == [f"udit: error: --record {taken.root / 'report' / 'results.csv'}: holds runs "
                                         f"of grid reuser, not of tiny ({path})"]

    # A perturb grid's conditions share one training: the reused run stands for its unperturbed cell
    # alone, and the conditions the record lacks are named, not silently scored as that one.
    (tmp_path / "perturbed").mkdir()
    perturbed = grid_file(tmp_path / "perturbed", name="perturbed", seeds=[0, 1], reuse=[str(path)],
                          axes={"block": {"adaln": []}, "perturb": PERTURB_AXIS},
                          root=str(tmp_path / "perturbed" / "runs"))
    carried = read_records(load_grid(perturbed), [record])
    assert sorted(carried.recorded) == ["adaln-normal/seed0"]
    assert [grid_status(carried, r) for r in carried.runs if r.seed == 0] == ["recorded"] * 3
    assert "2 condition(s) of recorded trainings are not in it and are not scored: adaln-dark/seed0, adaln-mess/seed0" \
        in capsys.readouterr().err


@pytest.mark.parametrize("same", [True, False])
def test_a_last_checkpoint_with_the_weights_of_a_best_one_is_not_evaluated_twice(
        same: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The final rollout's best checkpoint and last.ckpt are saved at the same step: the same weights
    on the same seeds, one evaluation. A last.ckpt with other weights is evaluated for itself."""
    import json

    import torch

    import udit.checkpoints
    from udit.study.report import score_kept

    grid = load_grid(grid_file(tmp_path))
    run = grid.runs[0]
    best = "best-epoch0004-step000010-success1.00.ckpt"
    fake_finished(run, grid, {best: 0.75})
    checkpoints = run.folder / "version_0" / "checkpoints"
    weights = {"w": torch.arange(4.0)}
    torch.save({"state_dict": weights, "hyper_parameters": {}, "global_step": 10}, checkpoints / best)
    other = weights if same else {"w": torch.zeros(4)}
    torch.save({"state_dict": other, "hyper_parameters": {}, "global_step": 10}, checkpoints / "last.ckpt")
    for cache in (run.folder / "version_0" / "eval").glob("best-*.json"):  # re-stamped: the file was rewritten
        record = json.loads(cache.read_text())
        stat = (checkpoints / best).stat()
        cache.write_text(json.dumps({**record, "checkpoint": {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns}}))

    def no_evaluation(path: Path) -> None:
        raise AssertionError(f"evaluated {path.name}")

    monkeypatch.setattr(udit.checkpoints, "load_policy", no_evaluation)
    if not same:
        with pytest.raises(AssertionError, match="evaluated last.ckpt"):
            score_kept(run, grid, progress=False)
        return
    scored = score_kept(run, grid, progress=False)
    assert [(s.checkpoint, s.blocks) for s in scored] == [(best, [0.75, 0.75]), ("last.ckpt", [0.75, 0.75])]
    caches = sorted((run.folder / "version_0" / "eval").glob("last-*.json"))
    assert len(caches) == 2 and all(json.loads(c.read_text())["same_weights_as"] == best for c in caches)


def test_a_run_continued_after_a_kill_reports_the_minutes_of_all_its_pieces(tmp_path: Path) -> None:
    import json

    from udit.study.grid import DONE, FAILED, run_one

    (tmp_path / FAILED).write_text(json.dumps({"exit": -9, "minutes": 12.5, "last_line": "interrupted"}))
    record = run_one(["--help"], str(tmp_path), threads=1)  # a udit command that ends at once, exit 0
    assert record is not None and record["exit"] == 0 and 12.5 < record["minutes"] < 13.5
    assert json.loads((tmp_path / DONE).read_text())["minutes"] == record["minutes"]
    assert not (tmp_path / FAILED).exists()


@pytest.mark.slow
def test_a_sigterm_to_a_grid_stops_its_fits_with_their_last_checkpoints_and_starts_no_more(
        lift_hdf5: Path, tmp_path: Path) -> None:
    import json

    from udit.files import pid_alive
    from udit.study.grid import FAILED, RUNNING

    path = grid_file(tmp_path, lift_hdf5, cells=[{"block": "adaln", "decoder": "asymmetric"}], seeds=[0, 1, 2])
    spec = yaml.safe_load(path.read_text())
    spec["flags"][spec["flags"].index("--trainer.max_steps") + 1] = "100000"  # runs until stopped
    path.write_text(yaml.safe_dump(spec))
    grid = load_grid(path)
    proc = subprocess.Popen([sys.executable, "-m", "udit.cli", "grid", str(path), "--jobs", "2"], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and not all(
            (r.folder / "version_0" / "checkpoints" / "last.ckpt").is_file() for r in grid.runs[:2]):
        time.sleep(0.5)  # both fits are past their first epoch-end checkpoint
    fits = [json.loads((r.folder / RUNNING).read_text())["fit_pid"] for r in grid.runs[:2]]
    proc.send_signal(signal.SIGTERM)  # the grid alone, as a scheduler or `kill` would
    assert proc.wait(timeout=120) == 128 + signal.SIGTERM
    assert not any(pid_alive(pid) for pid in fits)
    assert [status(r) for r in grid.runs] == ["failed", "failed", "pending"]  # the third never started
    for run in grid.runs[:2]:
        failed = json.loads((run.folder / FAILED).read_text())
        assert failed["exit"] == 128 + signal.SIGTERM
        assert failed["last_line"] == "stopped by SIGTERM after saving last.ckpt; the next udit grid continues it"
    assert not (grid.runs[2].folder).exists()


def test_a_failed_runs_last_line_is_its_error_not_wandbs_sign_off(tmp_path: Path) -> None:
    from udit.study.grid import last_words

    log = tmp_path / "fit.log"
    log.write_text("Epoch 3: 100%|##| 2/2\nudit: error: --model.width=0: must be at least 1\n"
                   "\x1b[1;34mwandb\x1b[0m: \x1b[1mwandb sync runs/x\x1b[0m\nwandb: Find logs at: runs/x/logs\n")
    assert last_words(log, 2) == "udit: error: --model.width=0: must be at least 1"
    log.write_text("Traceback (most recent call last):\nRuntimeError: boom\n\x1b[1;34mwandb\x1b[0m: sync\n")
    assert last_words(log, 1) == "RuntimeError: boom"
    assert last_words(tmp_path / "none.log", -9) == "interrupted"
    assert last_words(log, 130) == "stopped by Ctrl+C after saving last.ckpt; the next udit grid continues it"


def wrote_config(run, *changed: str) -> None:
    """The config.yaml a finished run's fit would have written, with ``changed`` flags applied after its own."""
    import inspect
    import json

    from lightning.pytorch import Trainer

    from udit.training.cli import UditCLI

    args = run.args[1:]
    i = args.index("--ckpt_path")
    config = UditCLI([*args[:i], *args[i + 2:], *changed], run=False, instantiate=False).config.as_dict()
    # A fit's config.yaml also holds the fit subcommand's own arguments (Trainer.fit's, past the data):
    # where it continued from and how that was loaded, whichever this Lightning has.
    data = ("self", "model", "train_dataloaders", "val_dataloaders", "datamodule")
    config.update({p: None for p in inspect.signature(Trainer.fit).parameters if p not in data})
    (run.folder / "version_0" / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(config, default=str))))


def test_a_run_with_the_training_of_a_finished_run_of_a_reused_grid_is_linked_not_trained(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from udit.study.grid import share_finished, status_table
    from udit.study.report import report

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = load_grid(grid_file(tmp_path / "a", name="first", seeds=[0]))
    # The second grid spells the same training differently: another flag order, a config that only
    # names a root directory, its own runs folder and wandb names; its symmetric cells differ in one flag.
    second_path = grid_file(tmp_path / "b", name="second", seeds=[0, 1], reuse=[str(tmp_path / "a" / "grid.yaml")],
                            axes={"block": {"adaln": ["--config", str(ROOT / "configs" / "cpu" / "udit.yaml")],
                                            "cross_attn": ["--model.block=cross_attn"]},
                                  "decoder": {"asymmetric": ["--model.decoder", "asymmetric"],
                                              "symmetric": ["--model.decoder=symmetric"]}})
    second = load_grid(second_path)
    done = next(r for r in first.runs if r.cell == "adaln-asymmetric")
    fake_finished(done, first, {"best-epoch0001-step000010-success0.50.ckpt": 0.5, "last.ckpt": 0.75})
    wrote_config(done)
    running = next(r for r in first.runs if r.cell == "cross_attn-asymmetric")  # not finished: trained here
    running.folder.mkdir(parents=True)
    # Finished, but its grid file was edited after it ran: what it trained with is what counts.
    edited = next(r for r in first.runs if r.cell == "adaln-symmetric")
    fake_finished(edited, first, {"last.ckpt": 0.5})
    wrote_config(edited, "--model.lr", "0.0003")

    assert [r.name for r in share_finished(second, second.runs, dry_run=True)] == ["adaln-asymmetric/seed0"]
    assert not (tmp_path / "b" / "runs").exists()
    linked = share_finished(second, second.runs)
    assert [r.name for r in linked] == ["adaln-asymmetric/seed0"]
    assert f"shared adaln-asymmetric/seed0: the same training as {done.folder}" in capsys.readouterr().out
    mine = linked[0]
    assert mine.folder.is_symlink() and mine.folder.resolve() == done.folder.resolve()
    assert status(mine) == "done"
    assert [status(r) for r in second.runs].count("done") == 1  # seed 1 and the other cells are trained here
    assert "done     adaln-asymmetric/seed0  (1.0 min)  (shared: ../../../a/runs/adaln-asymmetric/seed0)" in (
        status_table(second))
    assert share_finished(second, second.runs) == []  # linked once; a folder that exists is never replaced
    # A link whose run was deleted since stops the grid in one line, before any run starts.
    dangling = next(r for r in second.runs if r.name == "adaln-symmetric/seed1")
    dangling.folder.parent.mkdir(parents=True, exist_ok=True)
    dangling.folder.symlink_to(tmp_path / "gone")
    with pytest.raises(UditError, match=r"adaln-symmetric/seed1: a link to the shared run .*gone, which no longer"):
        run_grid(second)
    dangling.folder.unlink()
    # The second grid's report scores the shared run from the evaluations cached beside it.
    rows = list(csv.DictReader(open(report(second, progress=False) / "results.csv")))
    assert {(r["cell"], r["seed"], r["checkpoint"], r["success"]) for r in rows} == {
        ("adaln-asymmetric", "0", "best-epoch0001-step000010-success0.50.ckpt", "0.5000"),
        ("adaln-asymmetric", "0", "last.ckpt", "0.7500")}


def test_the_studys_grids_share_the_backbone_tables_runs_of_the_same_training() -> None:
    """The ablations' full model on Lift, data scaling's 10-demo cells and the diagnostics' starting
    points are the backbone table's U-DiT and DiT at lr 1e-3 and 2000 steps, seed for seed: one set
    of runs, not two. The pilot's U-DiT at horizon 32 is the diagnostics' udit-h32, each grid reusing
    the other (whichever runs first trains it); DP-U's is the pilot's alone."""
    from udit.study.grid import training_config

    grids = {name: {r.name: r for r in load_grid(ROOT / "configs" / "grid" / f"{name}.yaml").runs}
             for name in ("backbones", "ablations", "data_scaling", "diagnostics", "pilot")}
    assert training_config(grids["pilot"]["lift_d10_h32-udit/seed0"]) == training_config(
        grids["diagnostics"]["udit-h32/seed0"])
    assert training_config(grids["pilot"]["lift_d10_h32-unet/seed0"]) != training_config(
        grids["diagnostics"]["dit-h32/seed0"])
    assert [p.name for p in load_grid(ROOT / "configs" / "grid" / "pilot.yaml").reuse] == ["diagnostics.yaml"]
    assert "pilot.yaml" in [p.name for p in load_grid(ROOT / "configs" / "grid" / "diagnostics.yaml").reuse]
    same = [("ablations", "lift_d10-adaln", "udit-lr0.001-k2"), ("data_scaling", "udit-d10", "udit-lr0.001-k2"),
            ("data_scaling", "dit-d10", "dit-lr0.001-k2"), ("diagnostics", "udit-table", "udit-lr0.001-k2"),
            ("diagnostics", "dit-table", "dit-lr0.001-k2")]
    for grid, cell, theirs in same:
        seed = 0 if grid == "diagnostics" else 1
        assert training_config(grids[grid][f"{cell}/seed{seed}"]) == training_config(
            grids["backbones"][f"{theirs}/seed{seed}"])
    assert training_config(grids["ablations"]["lift_d10-causal/seed1"]) != training_config(
        grids["backbones"]["udit-lr0.001-k2/seed1"])
    assert training_config(grids["ablations"]["lift_d10-adaln/seed0"]) != training_config(
        grids["backbones"]["udit-lr0.001-k2/seed1"])


PERTURB_AXIS = {"normal": [], "dark": ["lighting=dark"], "mess": ["distractors=2:similar", "table=red"]}


def test_a_perturb_axis_evaluates_one_training_under_each_condition(tmp_path: Path, capsys) -> None:
    path = grid_file(tmp_path, axes={"block": {"adaln": [], "cross_attn": ["--model.block=cross_attn"]},
                                     "perturb": PERTURB_AXIS})
    grid = load_grid(path)
    # (grid_file's YAML lists keys sorted: dark, mess, normal)
    assert [r.cell for r in grid.runs if r.seed == 0] == [
        "adaln-dark", "adaln-mess", "adaln-normal", "cross_attn-dark", "cross_attn-mess", "cross_attn-normal"]
    adaln = [r for r in grid.runs if r.training == "adaln" and r.seed == 1]
    assert [r.perturb for r in adaln] == [("lighting=dark",), ("distractors=2:similar", "table=red"), ()]
    # One training: the same folder and the same udit fit arguments, whatever the condition.
    assert {r.folder for r in adaln} == {tmp_path / "runs" / "adaln" / "seed1"}
    assert all(r.args == adaln[0].args for r in adaln) and "tiny/adaln/seed1" in adaln[0].args
    todo = run_grid(grid, dry_run=True)
    assert [r.training_name for r in todo] == ["adaln/seed0", "adaln/seed1", "cross_attn/seed0", "cross_attn/seed1"]
    assert capsys.readouterr().out.count("would run") == 4
    from udit.study.grid import status_table

    table = status_table(grid).splitlines()
    assert table[0] == "pending  adaln/seed0" and len(table) == 5
    assert table[-1] == ("tiny: 4 runs (each scored under 3 conditions): 0 done, 0 running, 0 queued, 0 failed, "
                         "4 pending")


def test_a_visual_condition_of_a_cell_that_sees_no_camera_stops_the_grid_before_training(tmp_path: Path) -> None:
    path = grid_file(tmp_path, axes={"block": {"adaln": []}, "perturb": {"dark": ["lighting=dark"]}})
    with pytest.raises(UditError, match=r"grid cell adaln-dark: axes.perturb lighting=dark: changes only camera "
                                        r"images, and grid cell adaln acts on no camera image"):
        run_grid(load_grid(path))
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("axes, tune, message", [
    ({"block": {"adaln": []}, "perturb": {"dim": ["lighting=dim"]}}, None,
     "axes.perturb.dim: --perturb lighting=dim: expected normal, weak, dark"),
    ({"block": {"adaln": []}, "perturb": {"dark": "lighting=dark"}}, None, "must be a list of conditions"),
    ({"perturb": {"dark": ["lighting=dark"]}}, None, "axes has only perturb"),
    ({"block": {"adaln": [], "film": ["--model.block=film"]}, "perturb": {"dark": ["lighting=dark"]}},
     {"axes": ["block"], "seed": 0}, "a grid with a perturb axis is not tuned"),
])
def test_a_bad_perturb_axis_is_one_line_naming_the_key(axes, tune, message: str, tmp_path: Path) -> None:
    with pytest.raises(UditError, match=message) as info:
        load_grid(grid_file(tmp_path, axes=axes, tune=tune))
    assert "\n" not in str(info.value) and str(tmp_path / "grid.yaml") in str(info.value)


@pytest.mark.slow
def test_a_perturbed_grid_trains_once_and_reports_each_condition(lift_hdf5: Path, tmp_path: Path,
                                                                 udit_here: Callable) -> None:
    import json

    from udit.sim.perturb import SCENE_VERSION

    path = grid_file(tmp_path, lift_hdf5, seeds=[0], protocol={"episodes": 2, "seed_blocks": 1, "top_k": 3,
                                                               "max_steps": 20},
                     axes={"block": {"adaln": []}, "perturb": {"normal": [], "boxes": ["distractors=2:box"]}})
    done = udit_here("grid", str(path), cwd=tmp_path)  # its fit is a process of its own all the same
    assert done.returncode == 0, done.stderr[-2000:]
    grid = load_grid(path)
    assert [status(r) for r in grid.runs] == ["done", "done"] and completed_fits(grid.runs[0].folder) == 1
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["adaln", "report"]  # one training folder
    cached = sorted(p.name for p in grid.runs[0].folder.glob("version_*/eval/*.json"))
    assert len(cached) == 4 and sum("distractors=2_box" in n for n in cached) == 2  # 2 checkpoints x 2 conditions
    under = [json.loads(p.read_text()) for p in grid.runs[0].folder.glob("version_*/eval/*distractors*.json")]
    assert all(r["perturb"] == ["distractors=2:box"] and r["scene"] == SCENE_VERSION for r in under)
    rows = list(csv.DictReader((tmp_path / "runs" / "report" / "results.csv").open()))
    assert [(r["cell"], r["perturb"]) for r in rows if r["kind"] == "last"] == [("adaln-boxes", "boxes"),
                                                                                  ("adaln-normal", "normal")]
    table = (tmp_path / "runs" / "report" / "results.md").read_text()
    assert "| training | boxes (distractors=2:box) | normal (unperturbed) |" in table and "| adaln | " in table
    curves = list(csv.DictReader((tmp_path / "runs" / "report" / "rollouts.csv").open()))
    assert [r["cell"] for r in curves] == ["adaln"]  # the one training's rollouts, once
    assert {r["condition"] for r in rows} == {"distractors=2:box", ""}

    # Published from the CSV alone: the same table of each training under each condition.
    (tmp_path / "page").mkdir()
    (tmp_path / "page" / "study.yaml").write_text(yaml.safe_dump({"title": "Tiny", "sections": [
        {"grid": "tiny", "title": "Robustness", "seeds": 1, "top_k": 3}]}))
    published = udit_here("grid", "report", str(path), "--publish", str(tmp_path / "page.md"), "--wandb.mode",
                          "disabled", cwd=tmp_path)
    assert published.returncode == 0 and "evaluating" not in published.stdout, published.stderr[-2000:]
    page = (tmp_path / "page.md").read_text()
    assert "| training | boxes (distractors=2:box) | normal (unperturbed) |" in page and "| adaln | " in page
    # And a picture of every condition: the unperturbed scene and the boxes, one row each.
    import imageio.v3 as iio

    sheet = iio.imread(tmp_path / "runs" / "report" / "conditions.png")
    assert sheet.shape[0] > 2 * 160 and sheet.shape[1] == 160  # low-dim Lift: agentview only
    assert (tmp_path / "page" / "tiny_conditions.png").read_bytes() == (
        tmp_path / "runs" / "report" / "conditions.png").read_bytes()
    assert "![Robustness: the conditions](page/tiny_conditions.png)" in page


def test_a_perturb_grid_is_evaluated_condition_by_condition_and_reported_in_grid_order(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every training under one condition before the next: a report stopped part way (or read with
    --cached) compares the trainings on the conditions it has, not one training on all of them."""
    import json

    import udit.study.report
    from udit.study.report import Scored

    grid = load_grid(grid_file(tmp_path, seeds=[0], axes={"block": {"adaln": [], "cross_attn": []},
                                                          "perturb": PERTURB_AXIS}))
    for run in grid.runs:
        run.folder.mkdir(parents=True, exist_ok=True)
        (run.folder / "done.json").write_text(json.dumps({"exit": 0, "minutes": 1.0}))
    evaluated = []

    def score_kept(run, grid, progress=True, cached_only=False, stop=None):
        evaluated.append(run.cell)
        return [Scored(run, "last.ckpt", "last", 10, [0.5, 0.5], 4)]

    monkeypatch.setattr(udit.study.report, "score_kept", score_kept)
    monkeypatch.setattr(udit.study.report, "conditions_sheet", lambda *args: None)
    folder = udit.study.report.report(grid, progress=False)
    assert evaluated == ["adaln-dark", "cross_attn-dark", "adaln-mess", "cross_attn-mess", "adaln-normal",
                         "cross_attn-normal"]
    rows = list(csv.DictReader(open(folder / "results.csv")))
    assert [r["cell"] for r in rows] == [r.cell for r in grid.runs]  # the CSV keeps the grid's order


def finished_run_with_last_ckpt(run) -> tuple[Path, dict]:
    """A grid run's folder as a finished fit leaves it, with a stand-in last.ckpt: (its version folder,
    the checkpoint's stamp), for tests of what the report takes from the evaluation cache."""
    import json

    folder = run.folder / "version_0"
    (folder / "checkpoints").mkdir(parents=True)
    ckpt = folder / "checkpoints" / "last.ckpt"
    ckpt.write_bytes(b"weights")
    (run.folder / "done.json").write_text(json.dumps({"exit": 0, "minutes": 1.0}))
    return folder, {"size": ckpt.stat().st_size, "mtime_ns": ckpt.stat().st_mtime_ns}


def test_a_cached_evaluation_counts_only_for_its_condition_and_scene_version(tmp_path: Path) -> None:
    import json

    from udit.sim.perturb import SCENE_VERSION
    from udit.study.report import _cache, score_kept

    grid = load_grid(grid_file(tmp_path, axes={"block": {"adaln": []}, "perturb": PERTURB_AXIS}))
    dark = next(r for r in grid.runs if r.cell == "adaln-dark" and r.seed == 0)
    folder, stamp = finished_run_with_last_ckpt(dark)

    def cached(**record) -> list:
        for block in range(grid.protocol.seed_blocks):
            path = _cache(folder, "last.ckpt", grid.protocol.seeds(block), grid.protocol, dark.perturb)
            path.parent.mkdir(exist_ok=True)
            path.write_text(json.dumps({"checkpoint": stamp, "step": 10, "success_rate": 0.5, **record}))
        return score_kept(dark, grid, progress=False, cached_only=True)

    assert cached(perturb=["lighting=dark"], scene=SCENE_VERSION)  # this condition, this scene: scored
    assert not cached(perturb=["lighting=dark"], scene=SCENE_VERSION - 1)  # drawn by older code: again
    assert not cached(perturb=["lighting=weak"], scene=SCENE_VERSION)  # another condition's record
    normal = next(r for r in grid.runs if r.cell == "adaln-normal" and r.seed == 0)
    assert not score_kept(normal, grid, progress=False, cached_only=True)  # its own evaluation is not there


def test_an_evaluation_cached_before_the_observation_check_widened_is_scored_again_only_where_it_refused(
        tmp_path: Path) -> None:
    """The check now refuses less (udit.policy.OBS_RANGE_FLOOR): an episode an older check let run
    runs the same, but one it ended refused would now run on, so only such an evaluation is stale."""
    import json

    from udit.policy import OBS_CHECK_VERSION
    from udit.study.report import _cache, score_kept

    grid = load_grid(grid_file(tmp_path))
    run = grid.runs[0]
    folder, stamp = finished_run_with_last_ckpt(run)
    refused = {"seed": 100000, "success": False, "return": 0.0, "length": 31, "error": "the policy refused to act "
               "at step 31: observation 'object' is far outside the range the policy was trained on (normalised 102; "
               "the training data spans [-1, 1] and beyond 100 is refused): no action is computed from it"}
    ran = {**refused, "length": 400, "error": None}

    def cached(episode: dict, **record) -> list:
        for block in range(grid.protocol.seed_blocks):
            path = _cache(folder, "last.ckpt", grid.protocol.seeds(block), grid.protocol)
            path.parent.mkdir(exist_ok=True)
            path.write_text(json.dumps({"checkpoint": stamp, "step": 10, "success_rate": 0.0, "perturb": [],
                                        "episodes": [episode], **record}))
        return score_kept(run, grid, progress=False, cached_only=True)

    assert not cached(refused)  # refused by the older check: scored again
    assert cached(ran)  # no episode refused: what the older check let run runs the same
    assert cached(refused, obs_check=OBS_CHECK_VERSION)  # refused by this check
