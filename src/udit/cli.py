"""The ``udit`` command: it only dispatches. LightningCLI's fit / validate / test run through
:class:`udit.training.cli.UditCLI`; collect, eval and params parse their flags here and call the
function that does the work."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from udit import __version__
from udit.errors import ArgumentError, UditError, flag_suggestion, flags_given
from udit.training.quiet import quiet


def __getattr__(name: str) -> Any:
    # udit.cli.load_policy, as README once showed; loaded on use, so that `udit --help` imports no torch.
    if name == "load_policy":
        from udit.checkpoints import load_policy

        return load_policy
    raise AttributeError(f"module 'udit.cli' has no attribute {name!r}")


class Defaults(argparse.HelpFormatter):
    """Each flag's default beside its help, as argparse's ArgumentDefaultsHelpFormatter does, but none
    for an unset flag or a switch (``(default: None)`` says nothing)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return text
        if "%(default)" in text or action.option_strings == []:
            return text
        return f"{text} (default: %(default)s)".lstrip()


class ToolParser(argparse.ArgumentParser):
    """argparse for the tools: a bad flag is one line (no usage block), exit 2, no flag is taken for a
    longer one it abbreviates, and ``--help`` shows every flag's default."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(allow_abbrev=False, formatter_class=Defaults, **kwargs)

    def error(self, message: str) -> None:
        sys.stderr.write(f"{self.prog}: error: {message}{flag_suggestion(self, message)} (see {self.prog} --help)\n")
        raise SystemExit(2)


def collect_main(argv: list[str]) -> None:
    """udit collect: scripted demonstrations in robosuite, written in the robomimic layout."""
    from udit.sim.tasks import TASKS  # the task table: numpy only

    p = ToolParser(prog="udit collect", description=collect_main.__doc__)
    p.add_argument("--task", default="Lift", choices=list(TASKS), help="a task of udit's task table")
    p.add_argument("--n_episodes", type=int, default=100, help="episodes to run (the successful ones are kept)")
    p.add_argument("--out", required=True, help="output .hdf5 (never overwritten unless --overwrite)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed; episode i uses seed + i")
    p.add_argument("--max_steps", type=int, default=None, help="control steps per episode (default: the task's)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--cameras", nargs="+", default=None, metavar="CAMERA",
                   help="also record obs/<camera>_image, e.g. --cameras agentview robot0_eye_in_hand")
    p.add_argument("--image_size", type=int, default=84, help="camera image height and width in pixels")
    p.add_argument("--n_workers", type=int, default=0,
                   help="0: run episodes in this process; N: in N worker processes (the same file)")
    a = p.parse_args(argv)
    from udit.sim.collect import collect

    report = collect(a.task, a.n_episodes, a.out, seed=a.seed, max_steps=a.max_steps, overwrite=a.overwrite,
                     cameras=a.cameras, image_size=a.image_size, n_workers=a.n_workers)
    print(f"kept {report['n_kept']}/{report['n_attempted']} episodes (expert success rate "
          f"{report['success_rate']:.2f}, mean length {report['mean_length']:.0f}) -> {report['path']}")


def data_main(argv: list[str]) -> None:
    """udit data info DATA: what a robomimic HDF5 file or a LeRobot v3.0 dataset folder holds; udit data
    play DATA --demo N --out demo.mp4: one demo's stored simulator states replayed into a video (or a
    LeRobot episode's recorded camera); udit data convert SRC DST: robomimic HDF5 <-> LeRobot v3.0."""
    p = ToolParser(prog="udit data", description=data_main.__doc__)
    commands = p.add_subparsers(dest="command", required=True, metavar="{info,play,convert}")
    info = commands.add_parser("info", help="demos, lengths, keys and shapes, action ranges, filter keys, environment",
                               description="demos and their lengths, every observation key with its shape and dtype, "
                                           "the actions' per-dimension range, filter keys, the environment and "
                                           "whether simulator states are stored")
    info.add_argument("file", help="a robomimic HDF5 file or a LeRobot v3.0 dataset folder")
    info.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    play = commands.add_parser("play", help="replay a demo's stored states into an mp4",
                               description="replay a demo's stored simulator states (data/demo_N/states) in its "
                                           "robosuite environment and film them from one camera; of a LeRobot "
                                           "dataset, write episode N as its --camera recorded it")
    play.add_argument("file", help="a robomimic HDF5 file with states and env_args, or a LeRobot v3.0 dataset folder")
    play.add_argument("--demo", type=int, default=0, help="replay data/demo_N (of a LeRobot dataset: episode N)")
    play.add_argument("--out", required=True, help="the mp4 to write (an existing file is never overwritten)")
    play.add_argument("--camera", default="agentview", help="a camera of the environment's scene")
    play.add_argument("--size", type=int, help="frame height and width in pixels (even; default: 256, or a LeRobot "
                      "camera's recorded size)")
    play.add_argument("--fps", type=int, help="frames per second (default: 20, as robomimic's tasks step, or a "
                      "LeRobot dataset's rate)")
    convert = commands.add_parser("convert", help="a robomimic HDF5 file to a LeRobot v3.0 dataset folder, or back",
                                  description="convert a robomimic HDF5 file to a LeRobot v3.0 dataset folder (cameras "
                                              "as H.264 videos; env_args, filter keys and models kept under udit's "
                                              "own keys), or a LeRobot v3.0 folder to a robomimic HDF5 file; the "
                                              "direction is SRC's kind (docs/data.md)")
    convert.add_argument("src", help="a robomimic HDF5 file or a LeRobot v3.0 dataset folder")
    convert.add_argument("dst", help="the folder or file to write (never overwritten)")
    convert.add_argument("--fps", type=float, help="robomimic to LeRobot: the data's rate (default: env_args' "
                         "control_freq, else 20)")
    convert.add_argument("--video", choices=["lossless", "compact"], help="robomimic to LeRobot: cameras as "
                         "H.264 4:4:4 at crf 0, off by RGB-YUV rounding only (lossless, the default), or 4:2:0 at "
                         "crf 18, which browsers play, about 4 times smaller (compact)")
    a = p.parse_args(argv)
    if a.command == "convert":
        from udit.data.convert import convert as convert_data

        done = convert_data(a.src, a.dst, a.fps, a.video)
        cameras = f", cameras {', '.join(done['cameras'])}" if done["cameras"] else ""
        print(f"wrote {done['path']}: {done['format']}, {done['episodes']} episodes, {done['frames']} frames at "
              f"{done['fps']:g} fps{cameras}")
        return
    if a.command == "info":
        from udit.data.info import dataset_info, format_info

        summary = dataset_info(a.file)
        print(json.dumps(summary) if a.json else format_info(summary))
        return
    from udit.sim.replay import replay

    done = replay(a.file, a.demo, a.out, a.camera, a.size, a.fps)
    print(f"wrote {done['path']}: {done['frames']} frames of {done['demo']} from {done['camera']} "
          f"({done['size']} px, {done['fps']} fps)")


ACTING_HELP = ("frozen: each chunk from one ONNX Runtime graph of the checkpoint's fixed weights, traced once "
               "(a sampler that draws noise at every step, ddpm, or a GPU acts eagerly, and says so); eager: "
               "PyTorch, op by op, as training's rollouts act")


def eval_main(argv: list[str]) -> None:
    """udit eval: success rate of a checkpoint (or of a policy udit serve serves) over seeded robosuite episodes."""
    p = ToolParser(prog="udit eval", description=eval_main.__doc__)
    p.add_argument("--ckpt_path",
                   help="a checkpoint (.ckpt), a folder from udit export, or a Hub model (hf://owner/name[@revision])")
    p.add_argument("--server", metavar="URL", help="instead of --ckpt_path: act through udit serve at "
                   "tcp://HOST:PORT (the environment is the served policy's)")
    server = p.add_argument_group("server", "with --server: how to reach it")
    server.add_argument("--token", help="the --server's token, if it was started with one (visible in ps: prefer "
                        "--token_file or UDIT_TOKEN)")
    server.add_argument("--token_file", metavar="PATH", help="a file holding the --server's token (default: the "
                        "UDIT_TOKEN environment variable, if set)")
    server.add_argument("--curve_keys", metavar="DIR", help="a folder with udit serve keygen's client.key_secret and "
                        "server.key, for a server started with --curve_keys (encrypted traffic)")
    p.add_argument("--n_episodes", type=int, default=50, help="episodes, each from its own seed")
    p.add_argument("--seed", type=int, default=100000, help="episode i starts from seed + i")
    p.add_argument("--max_steps", type=int, default=None, help="control steps per episode (default: the task's)")
    p.add_argument("--n_workers", type=int, default=0,
                   help="0: run episodes in this process; N: in N single-threaded worker processes")
    p.add_argument("--n_envs", type=int, default=1,
                   help="N: step N environments in lockstep here, the policy acting for all in one call")
    p.add_argument("--device", default="auto", help="auto: cuda where torch sees a GPU, else cpu")
    p.add_argument("--out", help="write a JSON result here (an existing file is never overwritten)")
    p.add_argument("--out_of_range", choices=["clip", "report"], default="clip",
                   help="action values outside the training data's range: clip them to it, or send them as they "
                        "are and count them (report)")
    p.add_argument("--acting", choices=["frozen", "eager"], default="frozen", help=ACTING_HELP)
    videos = p.add_argument_group("videos", "film the first N episodes")
    videos.add_argument("--video", type=int, default=0, metavar="N",
                   help="film the first N episodes as mp4 files in --video_dir")
    videos.add_argument("--video_dir", help="default: videos/ in the checkpoint's run directory")
    videos.add_argument("--video_camera", default="agentview", help="a camera of the task's scene")
    videos.add_argument("--video_size", type=int, default=128, help="frame height and width in pixels")
    videos.add_argument("--video_fps", type=int, default=10,
                   help="frames per second, played in real time: a frame every 20 / fps steps of a 20 Hz task")
    sampling = p.add_argument_group("sampling", "a checkpoint's sampling, changed for this evaluation")
    sampling.add_argument("--sampler", "--model.sampler", dest="sampler",
                   help="sample with another sampler of the checkpoint's objective (epsilon: ddpm, ddim, "
                        "dpmsolver++, unipc; flow: euler); default: the one it was trained with")
    sampling.add_argument("--num_inference_steps", "--model.num_inference_steps", dest="num_inference_steps", type=int,
                   help="sampling steps per action chunk; default: the checkpoint's")
    sampling.add_argument("--timestep_spacing", "--model.timestep_spacing", dest="timestep_spacing",
                   choices=["leading", "linspace", "trailing"],
                   help="which training steps an epsilon sampler visits (trailing: from the noisiest); "
                        "default: the checkpoint's")
    p.add_argument("--perturb", action="append", metavar="KIND=VALUE",
                   help="evaluate under a robustness condition; repeat (or join with +) to combine: "
                        "lighting=normal|weak|dark|F, distractors=N[:random|similar|COLOUR][:box|cylinder|ball], "
                        "table=COLOUR|random, floor=COLOUR|random, camera=small|large|METRES")
    p.add_argument("--contact_sheet", metavar="PNG",
                   help="first write the first frame of each --perturb condition and of the unperturbed scene, "
                        "from each camera, to this image (with --n_episodes 0: only that)")
    a = p.parse_args(argv)
    if (a.ckpt_path is None) == (a.server is None):
        p.error("give exactly one of --ckpt_path (evaluate a checkpoint here) and --server URL (through udit serve)")
    given = flags_given(argv, ("--token", "--token_file", "--curve_keys"))
    if given and a.server is None:
        p.error(f"{given[0]} is the --server's: a checkpoint evaluated here needs none")
    # Filming flags without --video would be recorded in the shell history and change nothing.
    filming = flags_given(argv, ("--video_dir", "--video_camera", "--video_size", "--video_fps"))
    if filming and a.video == 0:
        p.error(f"{filming[0]} sets how episodes are filmed, and none is: give --video N to film the first N")
    if a.server is not None:
        _eval_through_server(p, a, argv)
        return
    from udit.evaluation import evaluate_checkpoint

    evaluate_checkpoint(a.ckpt_path, _eval_spec(a))


def _eval_spec(a: argparse.Namespace) -> Any:
    from udit.evaluation import EvalSpec

    return EvalSpec(n_episodes=a.n_episodes, seed=a.seed, max_steps=a.max_steps, n_workers=a.n_workers,
                    n_envs=a.n_envs, out=a.out, n_videos=a.video, video_dir=a.video_dir, video_camera=a.video_camera,
                    video_size=a.video_size, video_fps=a.video_fps, perturb=a.perturb or [],
                    contact_sheet=a.contact_sheet, device=a.device if a.server else _device(a.device),
                    sampler=a.sampler, num_inference_steps=a.num_inference_steps, timestep_spacing=a.timestep_spacing,
                    out_of_range=a.out_of_range, acting=a.acting)


def _eval_through_server(p: ToolParser, a: argparse.Namespace, argv: list[str]) -> None:
    from udit.serve.evaluate import evaluate_server

    # The served policy samples as the server loaded it, one request at a time: these flags have no say here.
    local = flags_given(argv, ("--n_workers", "--n_envs", "--device", "--sampler", "--model.sampler",
                               "--num_inference_steps", "--model.num_inference_steps", "--timestep_spacing",
                               "--model.timestep_spacing", "--out_of_range", "--acting"))
    if local:
        p.error(f"{local[0]} applies to a policy evaluated here, not to --server (the server samples as its "
                "checkpoint was trained, clips or reports as its --out_of_range says, and answers one request at "
                "a time)")
    evaluate_server(a.server, _token(a, "udit eval"), _eval_spec(a), curve=a.curve_keys)


def _token(a: argparse.Namespace, prog: str) -> str | None:
    """The token of --token, --token_file or UDIT_TOKEN; --token is said to be visible to every local user."""
    from udit.serve.protocol import read_token

    if a.token is not None:
        sys.stderr.write(f"{prog}: warning: --token is visible to every user of this machine (ps); give it with "
                         "--token_file PATH or the UDIT_TOKEN environment variable\n")
    return read_token(a.token, a.token_file)


def serve_main(argv: list[str]) -> None:
    """udit serve: a policy behind a ZeroMQ socket, for PolicyClient and udit eval --server (localhost by default)."""
    if argv[:1] == ["keygen"]:
        return keygen_main(argv[1:])
    p = ToolParser(prog="udit serve", description=serve_main.__doc__, epilog="udit serve keygen DIR: make the "
                   "key pairs for --curve_keys (udit serve keygen --help)")
    p.add_argument("--ckpt_path", required=True,
                   help="a checkpoint (.ckpt), a folder from udit export, or a Hub model (hf://owner/name[@revision])")
    p.add_argument("--host", default="127.0.0.1",
                   help="the address to listen on; any but loopback needs a token or --curve_keys")
    p.add_argument("--port", type=int, default=5555, help="the TCP port (0: a free one, printed)")
    p.add_argument("--token", help="a secret of at least 16 characters every request must carry (visible in ps: "
                   "prefer --token_file or UDIT_TOKEN)")
    p.add_argument("--token_file", metavar="PATH", help="a file holding the token (default: the UDIT_TOKEN "
                   "environment variable, if set)")
    p.add_argument("--curve_keys", metavar="DIR", help="encrypt the traffic with ZeroMQ CURVE, with udit serve "
                   "keygen DIR's server key; only clients holding a secret key whose public half (*.key) is in DIR "
                   "may connect")
    p.add_argument("--device", default="auto", help="auto: cuda where torch sees a GPU, else cpu")
    p.add_argument("--max_message_mb", type=float, default=16.0, help="a larger request is refused")
    p.add_argument("--max_sessions", type=int, default=1024, help="client sessions kept (then the oldest of the "
                   "client holding the most is dropped)")
    p.add_argument("--max_sessions_per_client", type=int, default=16,
                   help="sessions each connection keeps (then its own oldest is dropped)")
    p.add_argument("--out_of_range", choices=["clip", "report"], default="clip",
                   help="action values outside the training data's range: clip them to it, or send them as they "
                        "are (report); each reply counts them")
    p.add_argument("--acting", choices=["frozen", "eager"], default="frozen", help=ACTING_HELP)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1: the arithmetic of in-process udit eval)")
    a = p.parse_args(argv)
    from udit.serve.server import serve_checkpoint

    serve_checkpoint(a.ckpt_path, a.host, a.port, _token(a, "udit serve"), _device(a.device), a.max_message_mb,
                     a.max_sessions, a.threads, a.max_sessions_per_client, a.out_of_range, a.curve_keys, a.acting)


def keygen_main(argv: list[str]) -> None:
    """udit serve keygen DIR: a server and a client CURVE key pair for udit serve --curve_keys DIR (the
    server keeps server.key_secret and client.key; the robot side client.key_secret and server.key)."""
    p = ToolParser(prog="udit serve keygen", description=keygen_main.__doc__)
    p.add_argument("dir", metavar="DIR", help="the folder to write them to (made if absent; keys are never replaced)")
    a = p.parse_args(argv)
    from udit.serve.protocol import write_curve_keys

    written = write_curve_keys(a.dir)
    print(f"wrote {', '.join(written)} (the *.key_secret files are secrets: readable by you only)")


def _device(device: str) -> str:
    """--device auto: cuda where torch sees a GPU, else cpu (torch is imported only once the flags parse)."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def export_main(argv: list[str]) -> None:
    """udit export: a checkpoint's policy as a folder of JSON and safetensors (and a model card) that
    udit.load_policy and udit eval --ckpt_path read with no pickle; optionally pushed to the Hub."""
    p = ToolParser(prog="udit export", description=export_main.__doc__)
    p.add_argument("--ckpt_path", required=True, help="a udit checkpoint (.ckpt)")
    p.add_argument("--out", required=True, help="the new folder to write (never an existing one)")
    p.add_argument("--evaluation", nargs="+", default=[], metavar="FILE",
                   help="udit eval --out results of this checkpoint, for the model card (the run's own rollouts "
                        "and udit grid report evaluations are found by themselves)")
    p.add_argument("--push_to_hub", metavar="REPO_ID", help="also upload the folder to this Hub model repo")
    p.add_argument("--private", action="store_true", help="create the Hub repo private")
    a = p.parse_args(argv)
    if a.private and not a.push_to_hub:
        p.error("--private applies to the Hub repo that --push_to_hub creates; give --push_to_hub REPO_ID")
    from udit.serve.export import export_checkpoint, push_to_hub

    folder = export_checkpoint(a.ckpt_path, a.out, a.evaluation)
    sizes = ", ".join(f"{f.name} {f.stat().st_size / 1e6:.1f} MB" for f in sorted(folder.glob("*.safetensors")))
    print(f"exported {a.ckpt_path} -> {folder} ({sizes})")
    if a.push_to_hub:
        print(f"pushed to {push_to_hub(folder, a.push_to_hub, a.private)}")


def configs_main(argv: list[str]) -> None:
    """udit configs: the configs shipped with udit, which --config and udit grid take by name from any
    directory (udit fit --config cpu/dit.yaml); udit configs copy NAME... copies them out to edit."""
    from udit import shipped

    p = ToolParser(prog="udit configs", description=configs_main.__doc__)
    commands = p.add_subparsers(dest="command", metavar="{list,copy}")
    commands.add_parser("list", help="each shipped config's name and first comment line (the default)")
    copy = commands.add_parser("copy", help="copy configs, with the configs they are deltas of, to --to",
                               description="copy shipped configs into a folder in their relative layout, each "
                                           "with the configs its base names, so that the copies compose as the "
                                           "originals do")
    copy.add_argument("names", nargs="*", metavar="NAME", help="configs to copy, e.g. cpu/dit.yaml (default: all)")
    copy.add_argument("--to", default="configs", help="the folder to copy into")
    copy.add_argument("--overwrite", action="store_true", help="replace copies that exist (else nothing is copied)")
    a = p.parse_args(argv)
    if a.command == "copy":
        written = shipped.copy_out(a.names, Path(a.to), a.overwrite)
        print(f"copied {len(written)} configs to {a.to}: {', '.join(str(w.relative_to(a.to)) for w in written)}")
        return
    found = shipped.names()
    width = max(map(len, found))
    print(f"udit's configs ({shipped.folder()}); --config NAME and udit grid NAME find them from any directory:")
    for name in found:
        print(f"  {name:<{width}}  {shipped.description(name)}")


def params_main(argv: list[str]) -> None:
    """udit params: parameter counts per component and inference FLOPs for a config (same flags as udit fit)."""
    from udit.training.cli import UditCLI

    as_json = "--json" in argv
    cli = UditCLI(args=[a for a in argv if a != "--json"], run=False)
    counts, flops = cli.model.parameter_counts(), cli.model.inference_flops()
    if as_json:
        print(json.dumps({"params": counts, "flops": flops}))
        return
    width = max(len(k) for k in counts)
    for name, n in counts.items():
        print(f"{name:<{width}}  {n:>12,d}  ({n / 1e6:.2f}M)")
    if "noise_net" in flops:
        print(f"FLOPs, one noise prediction (batch 1): {flops['noise_net'] / 1e9:.3f} G")
    print(f"FLOPs, one action chunk (batch 1, encoder included): {flops['per_chunk'] / 1e9:.3f} G")


def grid_main(argv: list[str]) -> None:
    """udit grid: run a grid file's cells x seeds as udit fit runs, resumably (see udit.study.grid);
    udit grid report GRID: score the finished runs under the grid's protocol (tables and plots)."""
    if argv[:1] == ["report"]:
        return report_main(argv[1:])
    p = ToolParser(prog="udit grid", description=grid_main.__doc__)
    p.add_argument("grid", help="a grid file, or a shipped grid's name (grid/ablations.yaml; udit configs)")
    p.add_argument("--status", action="store_true", help="show done / running / queued / failed / pending and exit")
    p.add_argument("--jobs", type=int, default=1, help="runs at a time (local executors); torch threads are split")
    p.add_argument("--executor", choices=["local", "submitit-local", "slurm"], default="local",
                   help="local processes, submitit's local executor, or SLURM jobs")
    p.add_argument("--dry_run", action="store_true", help="print what would run or be submitted, run nothing")
    p.add_argument("--root", help="where the runs go (default: the grid file's root, else runs/grid/<name>)")
    slurm_flags = p.add_argument_group("SLURM", "with --executor slurm (submitit)")
    slurm_flags.add_argument("--partition", help="SLURM partition")
    slurm_flags.add_argument("--timeout_min", type=int, default=24 * 60, help="time limit per run, minutes")
    slurm_flags.add_argument("--gpus", type=int, default=1, help="GPUs per SLURM job")
    slurm_flags.add_argument("--cpus", type=int, default=8, help="CPUs per SLURM job")
    slurm_flags.add_argument("--mem_gb", type=float, default=None, help="memory per SLURM job")
    p.add_argument("--cells", nargs="+", metavar="CELL", help="run only these cells (their seeds), named "
                   "in full (udit-d10) or by an axis value (d10: every cell with it); the report at the end still "
                   "scores every finished run")
    p.add_argument("--seeds", nargs="+", type=int, metavar="SEED", help="run only these of the grid's seeds")
    p.add_argument("--record", nargs="+", metavar="CSV", help=RECORD_HELP)
    p.add_argument("--publish", metavar="PAGE", help="after each run finishes, score it and merge it into PAGE's "
                   "CSVs and PAGE (e.g. docs/results.md; as udit grid report --publish), so a machine that goes "
                   "away loses only unfinished runs")
    a = p.parse_args(argv)
    from udit.study.grid import Slurm, load_grid, run_grid, select_runs, status_table
    from udit.study.tuned import picks_now, run_tuned, waiting_message

    if a.jobs < 1:
        raise UditError(f"--jobs {a.jobs}: must be at least 1")
    if a.publish and (a.status or a.dry_run or a.executor == "slurm"):
        why = ("SLURM's runs end in their jobs: run udit grid report GRID --publish PAGE once they have"
               if a.executor == "slurm" else f"{'--status' if a.status else '--dry_run'} runs nothing to publish")
        raise UditError(f"--publish: {why}")
    grid = _with_record(load_grid(a.grid, a.root), a.record)
    selected = select_runs(grid, a.cells, a.seeds)
    if a.status:
        print(status_table(replace(grid, runs=selected), picks_now(grid, cached_only=True)))
        return
    slurm = Slurm(a.partition, a.timeout_min, a.gpus, a.cpus, a.mem_gb)
    if a.publish:
        from udit.study.publish import publisher

        after = publisher(grid, a.publish)
    else:
        after = None
    if grid.tune is None:
        run_grid(replace(grid, runs=selected), a.executor, a.jobs, a.dry_run, slurm, after=after)
    else:
        waiting = run_tuned(grid, selected, a.executor, a.jobs, a.dry_run, slurm, after)
        if waiting:
            print(waiting_message(grid, waiting, a.record, a.executor))
    if a.dry_run:
        return
    print(status_table(replace(grid, runs=selected), picks_now(grid, cached_only=True)))
    if a.executor != "slurm":  # the runs have ended: score what finished (SLURM: udit grid report, later)
        _report(grid, page=a.publish)


RECORD_HELP = ("committed results of this grid, or of a grid it reuses (docs/results/<grid>.csv, from udit grid "
               "report --publish, with its .rollouts.csv): their runs were trained and scored on another machine, "
               "so they are not run again, they count toward the tuning picks, and the report includes them")


def _with_record(grid: Any, record: list[str] | None) -> Any:
    from udit.study.report import read_records

    return read_records(grid, record) if record else grid


def report_main(argv: list[str]) -> None:
    """udit grid report: evaluate each finished run's kept checkpoints under the grid's protocol and
    write results.csv, rollouts.csv, results.md and plots to <root>/report (evaluations are cached);
    with --publish PAGE, also copy the CSVs beside PAGE and rewrite it (without a grid: only rewrite
    it, from the CSVs already there)."""
    p = ToolParser(prog="udit grid report", description=report_main.__doc__)
    p.add_argument("grid", nargs="?", help="the grid file the runs came from")
    p.add_argument("--root", help="where the runs are (default: the grid file's root)")
    p.add_argument("--publish", metavar="PAGE", help="a results page, e.g. docs/results.md: its CSVs, layout "
                   "(study.yaml) and plots are in the folder of the same name")
    p.add_argument("--wandb.mode", dest="wandb_mode", choices=["auto", "online", "offline", "disabled"],
                   default="auto", help="the table and plots as a wandb run of the grid's group")
    p.add_argument("--cached", action="store_true", help="evaluate nothing: report the runs whose evaluations "
                   "are all cached (what is done while a grid still evaluates the rest)")
    p.add_argument("--record", nargs="+", metavar="CSV", help=RECORD_HELP)
    a = p.parse_args(argv)
    from udit.study.grid import load_grid
    from udit.study.publish import publish

    if a.grid is None:
        if a.publish is None:
            p.error("name a grid file, or --publish PAGE to rewrite a results page from its CSVs")
        if a.cached or a.record:
            p.error(f"{'--cached' if a.cached else '--record'}: reports a grid's runs; name the grid file")
        print(f"wrote {publish(a.publish)}")
        return
    _report(_with_record(load_grid(a.grid, a.root), a.record), a.cached, a.wandb_mode, a.publish)


def _report(grid: Any, cached: bool = False, wandb_mode: str = "auto", page: str | None = None) -> None:
    """udit grid report of a loaded grid (its record read already): tables, plots, wandb, the page."""
    from udit.study.publish import copy_results, page_lock, publish
    from udit.study.report import log_to_wandb, report

    out = report(grid, cached_only=cached)
    log_to_wandb(grid, out, wandb_mode)
    print((out / "results.md").read_text().rstrip())
    print(f"report: {out}/results.csv, rollouts.csv, episodes.csv, results.md, success_per_cell.png, "
          "success_vs_step.png")
    if page:
        with page_lock(page):  # the merged CSVs and the page made from them, as one
            kept, dropped = copy_results(out, grid, Path(page))
            if kept:
                print(f"kept {len(kept)} runs of the committed results that this machine does not have: "
                      f"{', '.join(kept)}")
            if dropped:
                print(f"dropped {len(dropped)} runs of the committed results whose cell left the grid or that were "
                      f"scored under another protocol (git keeps them): {', '.join(dropped)}")
            print(f"wrote {publish(page)}")


def fit_main(argv: list[str] | None) -> None:
    """fit / validate / test, through LightningCLI (``argv`` None: the process's own arguments)."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from udit.training.cli import UditCLI
    from udit.training.runs import ctrl_c_as_sigterm, discard_unused_runs, stop_code

    try:
        with ctrl_c_as_sigterm():
            UditCLI(args=argv)
    except BaseException as e:
        discard_unused_runs()
        if isinstance(e, SIGTERMException):
            raise SystemExit(stop_code()) from None  # as if ended by the signal, after saving last.ckpt
        if stop_code() == 128 + signal.SIGINT:
            # Ctrl+C before the Trainer's loops (Lightning answers its KeyboardInterrupt with exit 1).
            raise KeyboardInterrupt from None
        raise


TOOLS = {"collect": collect_main, "configs": configs_main, "data": data_main, "eval": eval_main,
         "export": export_main, "params": params_main, "grid": grid_main, "serve": serve_main}
# LightningCLI's subcommands that udit's policies support (not predict: a policy acts, it has no forward).
LIGHTNING = ("fit", "validate", "test")
# For `udit --help`: LightningCLI's own help knows only its subcommands.
SUBCOMMANDS = {
    "fit": "train a policy on a robomimic or LeRobot dataset (LightningCLI: --config, --model.*, --data.*, "
           "--trainer.*)",
    "validate": "one pass of a checkpoint over the validation split (--ckpt_path)",
    "test": "one pass of a checkpoint over the test split (--ckpt_path)",
    "eval": "success rate of a checkpoint over seeded robosuite episodes",
    "export": "a checkpoint's policy as a folder of JSON and safetensors, loadable with no pickle (and the Hub)",
    "serve": "serve a policy over ZeroMQ for a robot-side PolicyClient and udit eval --server",
    "serve keygen": "a server and a client CURVE key pair for udit serve --curve_keys (encrypted traffic)",
    "collect": "scripted-expert demonstrations in robosuite, written as a robomimic HDF5 file",
    "data info": "what a robomimic HDF5 file or LeRobot dataset holds: demos, lengths, keys and shapes, action "
                 "ranges, filter keys",
    "data play": "replay a demo's stored simulator states into an mp4 (--demo N --out demo.mp4)",
    "data convert": "a robomimic HDF5 file to a LeRobot v3.0 dataset folder, or back (SRC DST)",
    "configs": "the configs shipped with udit (--config takes them by name anywhere); copy them out to edit",
    "params": "parameter counts per component and inference FLOPs for a config (udit fit's flags)",
    "grid": "run a grid file's cells x seeds as udit fit runs, resumably (locally or on SLURM)",
    "grid report": "score a grid's finished runs under its protocol: results tables and plots",
}


def print_help() -> None:
    width = max(map(len, SUBCOMMANDS))
    print(f"udit {__version__}\nusage: udit SUBCOMMAND [flags]\n\nsubcommands (udit SUBCOMMAND --help lists its "
          "flags; udit --version prints the version):")
    for name, text in SUBCOMMANDS.items():
        print(f"  {name:<{width}}  {text}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``udit`` console script."""
    args = sys.argv[1:] if argv is None else list(argv)
    quiet()
    try:
        if args[:1] in (["-h"], ["--help"]):
            print_help()
        elif args[:1] in (["-V"], ["--version"]):
            print(f"udit {__version__}")
        elif args and not args[0].startswith("-") and args[0] not in (*TOOLS, *LIGHTNING):
            known = ", ".join(dict.fromkeys(c.split()[0] for c in SUBCOMMANDS))
            raise UditError(f"{args[0]!r} is not a udit command; the commands are {known} (udit --help says what "
                            "each does)")
        elif args and args[0] in TOOLS:
            with _sigterm_raises(args[0] in STOPPED_BY_SIGTERM):
                TOOLS[args[0]](args[1:])
        elif args[:1] and args[0] in LIGHTNING and ("--help" in args or "-h" in args):
            from udit.training.flags import fit_help  # read from the source: no torch, no Lightning

            print(fit_help(args[0]), end="")
        else:
            # --help_full: LightningCLI's own help, every flag with the Trainer's documentation.
            fit_main([a if a != "--help_full" else "--help" for a in args])
    except UditError as e:
        # A policy's argument errors name the argument; here it was a --model.<name> flag (or --sampler's alias).
        sys.stderr.write(f"udit: error: {e.as_flags() if isinstance(e, ArgumentError) else e}\n")
        raise SystemExit(2) from None
    except BrokenPipeError:
        # `udit configs | head`: the reader left. Python would print a traceback when it flushes stdout
        # at exit; point stdout at /dev/null and end as a process killed by SIGPIPE does.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(128 + 13) from None
    except KeyboardInterrupt:
        _stopped(args, "interrupted by Ctrl+C", signal.SIGINT)
    except Terminated:
        _stopped(args, "stopped by SIGTERM", signal.SIGTERM)


class Terminated(BaseException):
    """A SIGTERM to a tool that runs worker pools or writes a file (:data:`STOPPED_BY_SIGTERM`), raised
    where the tool is, as Ctrl+C's KeyboardInterrupt is: its pools end their workers and a file being
    written is removed on the way out. Killed where it stood, ``udit collect --n_workers 2`` left its
    workers writing episodes into a closed pipe, each printing a BrokenPipeError traceback."""


STOPPED_BY_SIGTERM = ("collect", "data", "eval")  # grid handles its own (its fits save last.ckpt first)


@contextlib.contextmanager
def _sigterm_raises(on: bool) -> Iterator[None]:
    """Within the block, a SIGTERM raises :class:`Terminated` (``on``, in the main thread, which alone
    sets handlers); the handler before it is put back after, for a caller of main() in-process."""
    from udit.files import handling

    with handling(signal.SIGTERM, _terminated) if on else contextlib.nullcontext():
        yield


def _terminated(signum: int, frame: Any) -> None:
    raise Terminated


def _stopped(args: list[str], what: str, signum: int) -> None:
    """End a command that a signal stopped: one line (no traceback), and the shell's exit code for it."""
    command = " ".join(args[:2]) if args[:1] == ["data"] or args[:2] == ["grid", "report"] else " ".join(args[:1])
    sys.stderr.write(f"udit {command}: {what}\n")
    raise SystemExit(128 + signum) from None


if __name__ == "__main__":
    main()
