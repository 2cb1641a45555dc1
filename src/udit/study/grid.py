"""``udit grid``: a grid of ``udit fit`` runs from one YAML file, run by an established engine.

A grid file names the configs every run starts from, named axes of flag sets, the seeds, and where
the runs go::

    name: ablations_cpu
    base: ../udit.yaml                 # one config or a list, relative to this file (or shipped: udit.yaml)
    flags: [--trainer.max_steps, "2000"]
    axes:
      block:
        adaln: []                      # the base config as it is
        cross_attn: [--model.block=cross_attn]
      mask:
        bidirectional: []
        causal: [--model.mask=causal]
    cells: cross                       # the cross product (default), or a list of {axis: value}
    seeds: [0, 1, 2]
    tune: {axes: [mask], seed: 0}      # optional: see below
    root: runs/grid/ablations_cpu      # default: runs/grid/<name>, relative to where udit runs

A run is one cell and one seed, in ``<root>/<cell>/seed<S>`` (``udit fit``'s run directory is the
``version_N`` inside). Its state is on disk, so the grid resumes from any machine that sees the
folder: ``done.json`` when its fit exited 0 (never run again), ``failed.json`` when it did not (run
again next time), ``running.json`` while a process holds it. A run started again continues from its
own ``last.ckpt`` (``--ckpt_path last``). Run folders stay on the machine that made them; what
carries a grid to another machine is its committed results CSV (``udit grid report --publish``):
``udit grid GRID --record docs/results/<name>.csv`` does not run again the runs that CSV holds, and
counts their scores toward the tuning picks (``recorded`` in ``--status``). Runs execute as local
processes (``--jobs N``, torch threads split between them) or through submitit (its local
executor, or SLURM).

``reuse: [other_grid.yaml, ...]`` names grids whose finished runs this grid may share: a run whose
training is exactly one of theirs (the same resolved ``udit fit`` config, apart from where it is
written and what wandb calls it) is not trained again; its folder becomes a link to that run.

An axis named ``perturb`` holds robustness conditions (``udit.sim.perturb``), not flags::

    perturb:
      normal: []                       # the unperturbed scene
      dark: [lighting=dark]
      distractors: [distractors=3:similar, table=random]   # a list combines them into one condition

It is evaluation only: the cells that differ only in it share one training (one run folder, named
by the other axes' values), and ``udit grid report`` scores each of them under its own condition.

``tune`` gives every method the same tuning budget: the cells that differ only in the tuning axes
(a learning rate, a training length) form a group; each cell runs the tuning seed first, and only the
group's pick (the highest score under the protocol at that seed; ties keep the cell listed first)
runs the other seeds. Run locally, ``udit grid`` does both phases in one command; with SLURM, the
picks come from ``udit grid report``'s scores, by the next ``udit grid`` (``udit.study.report`` picks).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from udit import shipped
from udit.errors import UditError
from udit.files import pid_alive, read_json, write_json
from udit.training.runs import read_run_config

GRID_KEYS = {"name", "base", "flags", "axes", "cells", "seeds", "root", "protocol", "tune", "reuse"}
PERTURB = "perturb"  # the axis of robustness conditions: evaluated, never trained
NAME = re.compile(r"[A-Za-z0-9_.]+")
NAME_MAX = 255  # bytes in a file or folder name (ext4, xfs, btrfs, APFS)
# What a name becomes on disk: a cell is a folder of the grid's root; a grid's name is the stem of the
# files --publish writes beside a page, the longest of them its conditions picture, each first written
# under a temporary name (udit.files.tmp_path) with a host of up to 64 bytes, a pid of up to 7 digits.
GRID_FILE_SUFFIX = "_conditions.png"
TMP_NAME_EXTRA = len("." + "." + "h" * 64 + ".4194304" + ".0123abcd" + ".tmp")


@dataclass(frozen=True)
class Run:
    """One cell of the grid at one seed."""

    cell: str
    values: dict[str, str]  # axis -> value
    seed: int
    folder: Path
    args: list[str]  # udit fit's arguments, "fit" first
    perturb: tuple[str, ...] = ()  # the robustness condition the report evaluates it under (a perturb axis)
    trained_as: str = ""  # a perturb axis's cells share the training of this name (its folder's)

    @property
    def name(self) -> str:
        return f"{self.cell}/seed{self.seed}"

    @property
    def training(self) -> str:
        """The cell whose training this run is (itself, unless a perturb axis shares one over conditions)."""
        return self.trained_as or self.cell

    @property
    def training_name(self) -> str:
        """``name`` of the training: what is trained, linked, submitted or listed by ``--status``."""
        return f"{self.training}/seed{self.seed}"


@dataclass(frozen=True)
class Protocol:
    """How ``udit grid report`` scores a run. udit's rule (``rank: rollouts``): each kept checkpoint
    (the best ``top_k`` by in-training rollout success, and the last) is evaluated over
    ``seed_blocks`` blocks of ``episodes`` fresh episodes, and the run scores the mean of the top
    ``top_k`` by the rollouts that kept them. The blocks start at seed 200000 + 10000 * b, away from
    the rollout seeds (100000 on) that chose the checkpoints, so the selection does not inflate the
    score. The paper's rule (``rank: own``) ranks the scored checkpoints by those same fresh scores
    and averages the top ``top_k``: the scores both pick and measure, which is optimistic (the paper
    scores every checkpoint, about 30 a run, on 100 episodes; here only the kept ones)."""

    episodes: int = 50
    seed_blocks: int = 3
    top_k: int = 3
    max_steps: int | None = None  # None: the task's step budget
    n_workers: int = 0
    # False: the top_k alone are scored, and last.ckpt only for a run that kept no best checkpoint
    # (a robustness grid, whose table is the top-k under each condition, halves its evaluations).
    last: bool = True
    rank: str = "rollouts"  # rollouts (udit's rule) | own (the paper's rule: by the fresh scores themselves)

    def seeds(self, block: int) -> list[int]:
        return [200000 + 10000 * block + i for i in range(self.episodes)]


@dataclass(frozen=True)
class Tune:
    """The axes each method is tuned over, and the seed whose score picks a cell of each group."""

    axes: tuple[str, ...]
    seed: int

    def group(self, run: Run) -> tuple[str, ...]:
        """The run's method: its values on the other axes."""
        return tuple(v for a, v in run.values.items() if a not in self.axes)


@dataclass
class Grid:
    name: str
    path: Path
    root: Path
    runs: list[Run] = field(default_factory=list)
    protocol: Protocol = Protocol()
    tune: Tune | None = None
    reuse: list[Path] = field(default_factory=list)  # grid files whose finished runs this grid shares
    # --record: run name -> its scored checkpoints (report.Scored), trained and scored on another machine
    recorded: dict[str, list[Any]] = field(default_factory=dict)
    recorded_curves: dict[str, list[tuple[int, float, int]]] = field(default_factory=dict)  # training name -> rollouts


def load_grid(path: str | Path, root: str | Path | None = None) -> Grid:
    """The runs of a grid file, checked: every problem is a one-line error naming the file and key.
    ``path`` may name a shipped grid (``grid/ablations.yaml``, udit configs lists them)."""
    path = Path(shipped.resolve(str(path)))
    if not path.is_file():
        raise UditError(f"{path}: no such grid file")
    try:
        spec = yaml.safe_load(path.read_text())
    except UnicodeDecodeError:
        raise UditError(f"{path}: not a grid file (expected YAML text, found binary data)") from None
    except yaml.YAMLError as e:
        raise UditError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    if not isinstance(spec, dict):
        got = "an empty file" if spec is None else f"a YAML {type(spec).__name__}"
        raise UditError(f"{path}: a grid file is a mapping with base, axes and seeds; got {got}")
    unknown = sorted(set(spec) - GRID_KEYS)
    if unknown:
        raise UditError(f"{path}: unknown key(s) {', '.join(unknown)}; a grid file takes "
                        f"{', '.join(sorted(GRID_KEYS))}")
    name = str(spec.get("name", path.stem))
    check_name(path, "name", "the grid's name", name, NAME_MAX - len(GRID_FILE_SUFFIX) - TMP_NAME_EXTRA)
    bases = spec.get("base")
    bases = [bases] if isinstance(bases, str) else bases
    if not bases or not all(isinstance(b, str) for b in bases):
        raise UditError(f"{path}: base must be a config path or a list of them, relative to the grid file (or a "
                        "shipped config's name)")
    bases = [_config(path, "base", base) for base in bases]
    flags = _flag_list(path, "flags", spec.get("flags", []))
    axes = spec.get("axes")
    if not isinstance(axes, dict) or not axes:
        raise UditError(f"{path}: axes must map each axis name to {{value: [flags]}}")
    for axis, values in axes.items():
        if not isinstance(values, dict) or not values:
            raise UditError(f"{path}: axes.{axis} must map each value name to a list of flags")
        for value, value_flags in values.items():
            check_name(path, f"axes.{axis}", "value name", str(value), NAME_MAX)
            if axis == PERTURB:
                _conditions(path, value, value_flags)
            else:
                _flag_list(path, f"axes.{axis}.{value}", value_flags)
    axes = {str(axis): {str(value): flags for value, flags in values.items()} for axis, values in axes.items()}
    if PERTURB in axes and len(axes) == 1:
        raise UditError(f"{path}: axes has only {PERTURB}, which evaluates runs; add an axis that trains them "
                        "(one value with [] trains the base config as it is)")
    if PERTURB in axes and spec.get("tune") is not None:
        # Picks made per condition would tune on the test condition itself.
        raise UditError(f"{path}: a grid with a {PERTURB} axis is not tuned: tune its methods in a grid without "
                        "one, and evaluate their picks under the conditions here")
    seeds = spec.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and s >= 0 for s in seeds):
        raise UditError(f"{path}: seeds must be a list of integers >= 0, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise UditError(f"{path}: seeds lists a seed twice: {seeds}")
    root = Path(root or spec.get("root") or Path("runs") / "grid" / name)
    grid = Grid(name, path, root, protocol=_protocol(path, spec.get("protocol", {})),
                tune=_tune(path, spec.get("tune"), axes, seeds), reuse=_reuse(path, spec.get("reuse", [])))
    for values in _cells(path, axes, spec.get("cells", "cross")):
        cell = "-".join(values.values())
        # The runs of one training, whatever the condition they are evaluated under, share its folder.
        training = "-".join(v for a, v in values.items() if a != PERTURB)
        if len(cell.encode()) > NAME_MAX:  # its folder's name (a perturb axis's cells: their training's, shorter)
            raise UditError(f"{path}: cells: the cell {_shown(cell)!r} of "
                            f"{', '.join(f'{a}={_shown(v)}' for a, v in values.items())} is {len(cell.encode())} "
                            f"bytes, longer than a folder name can be ({NAME_MAX}): shorten its values' names")
        conditions = _conditions(path, values[PERTURB], axes[PERTURB][values[PERTURB]]) if PERTURB in values else ()
        cell_flags = [f for axis, value in values.items() if axis != PERTURB
                      for f in _flag_list(path, f"axes.{axis}.{value}", axes[axis][value])]
        # Configs first (the base's, then a cell's), then the grid's flags, then the cell's: a cell's
        # --config must not undo a grid-wide flag (it re-applies its own base), and a cell's flag is
        # the most specific of all.
        cell_configs, cell_flags = _split_configs(cell_flags)
        tags = [f"{a}={v}" for a, v in values.items() if a != PERTURB]
        for seed in seeds:
            folder = root / training / f"seed{seed}"
            args = ["fit", *[a for b in bases for a in ("--config", b)], *cell_configs, *flags,
                    *cell_flags,
                    "--seed_everything", str(seed), "--trainer.default_root_dir", str(folder),
                    "--wandb.name", f"{name}/{training}/seed{seed}", "--wandb.group", name,
                    "--wandb.tags", json.dumps([*tags, f"seed={seed}"]),
                    "--ckpt_path", "last"]
            grid.runs.append(Run(cell, dict(values), seed, folder, args, conditions,
                                 training if PERTURB in values else ""))
    names = [r.cell for r in grid.runs]
    twice = sorted({n for n in names if names.count(n) > len(seeds)})
    if twice:
        raise UditError(f"{path}: cells lists {', '.join(twice)} more than once")
    return grid


def check_name(path: Path, key: str, what: str, name: str, limit: int) -> None:
    """Refuse a grid or axis-value name that is not a plain folder name (``..`` put a run and its
    done.json beside the grid's root, ``.`` or an empty name in the root itself), or that is too long
    for the file names udit makes of it (``limit`` bytes). A cell joins its values with ``-``, so the
    values' names keep every cell folder inside the root."""
    if not name:
        raise UditError(f"{path}: {key}: {what} may not be empty")
    if not NAME.fullmatch(name):
        raise UditError(f"{path}: {key}: {what} {_shown(name)!r} may hold only letters, digits, '_' and '.'")
    if name.startswith("."):
        # '.' and '..' are the folder itself and its parent; any other leading dot hides the folder.
        raise UditError(f"{path}: {key}: {what} {name!r} starts with '.'; start it with a letter, digit or '_'")
    if len(name.encode()) > limit:
        raise UditError(f"{path}: {key}: {what} {_shown(name)!r} is {len(name.encode())} bytes; at most {limit} "
                        "fit the file names udit makes of it")


def _shown(text: str) -> str:
    """``text`` as an error line shows it: a name too long to fit a file name is too long for a line too."""
    return text if len(text) <= 40 else f"{text[:20]}...{text[-8:]}"


def _conditions(path: Path, value: str, spec: Any) -> tuple[str, ...]:
    """A perturb axis value: a list of perturbations, [] for the unperturbed scene, checked."""
    from udit.sim.perturb import parse

    if not isinstance(spec, list) or not all(isinstance(v, str) for v in spec):
        raise UditError(f"{path}: axes.{PERTURB}.{value} must be a list of conditions, e.g. [lighting=dark]")
    try:
        return tuple(p.spec for p in parse(spec))
    except UditError as e:
        raise UditError(f"{path}: axes.{PERTURB}.{value}: {e}") from None


RANKS = ("rollouts", "own")  # Protocol.rank


def _protocol(path: Path, spec: Any) -> Protocol:
    fields = {f: getattr(Protocol(), f) for f in ("episodes", "seed_blocks", "top_k", "max_steps", "n_workers", "last",
                                                   "rank")}
    if not isinstance(spec, dict) or set(spec) - set(fields):
        unknown = sorted(set(spec) - set(fields)) if isinstance(spec, dict) else spec
        raise UditError(f"{path}: protocol takes {', '.join(fields)}; got {unknown}")
    for key, value in spec.items():
        if key == "rank":
            if value not in RANKS:
                raise UditError(f"{path}: protocol.rank must be one of {', '.join(RANKS)}, got {value!r}")
            continue
        if key == "last":
            if not isinstance(value, bool):
                raise UditError(f"{path}: protocol.last must be true or false, got {value!r}")
            continue
        least = 0 if key == "n_workers" else 1
        whole = isinstance(value, int) and not isinstance(value, bool)  # YAML's true is no count
        if not (whole and value >= least) and not (key == "max_steps" and value is None):
            raise UditError(f"{path}: protocol.{key} must be an integer >= {least}, got {value!r}")
    return Protocol(**spec)


def _reuse(path: Path, spec: Any) -> list[Path]:
    if not isinstance(spec, list) or not all(isinstance(g, str) for g in spec):
        raise UditError(f"{path}: reuse must be a list of grid files, relative to this one; got {spec!r}")
    others = [path.parent / g for g in spec]
    for g, other in zip(spec, others):
        if not other.is_file():
            raise UditError(f"{path}: reuse {g!r}: no such grid file ({other})")
        if other.resolve() == path.resolve():
            raise UditError(f"{path}: reuse {g!r} names this grid itself")
    return others


def _tune(path: Path, spec: Any, axes: dict[str, Any], seeds: list[int]) -> Tune | None:
    if spec is None:
        return None
    if not isinstance(spec, dict) or set(spec) != {"axes", "seed"}:
        raise UditError(f"{path}: tune must be {{axes: [axis, ...], seed: S}}, got {spec!r}")
    tuned = spec["axes"]
    if not isinstance(tuned, list) or not tuned or not all(str(a) in axes for a in tuned):
        raise UditError(f"{path}: tune.axes must list axes of the grid ({', '.join(axes)}), got {tuned!r}")
    if len(tuned) == len(axes):
        raise UditError(f"{path}: tune.axes names every axis; one must be left for the methods compared")
    if spec["seed"] not in seeds:
        raise UditError(f"{path}: tune.seed {spec['seed']!r} is not one of the grid's seeds {seeds}")
    return Tune(tuple(map(str, tuned)), spec["seed"])


def _config(path: Path, key: str, given: str) -> str:
    """A config a grid file names: relative to the grid file where such a file is, else a shipped
    config of that name (``udit.yaml``, ``cpu/dit``), as ``--config`` finds them from any directory."""
    if (path.parent / given).is_file():
        return str(path.parent / given)
    found = shipped.resolve(given)  # given itself where it names no shipped config
    if found != given:
        return found
    raise UditError(f"{path}: {key} {given!r}: no such config ({path.parent / given}, nor a shipped one: udit "
                    "configs lists them)")


def _flag_list(path: Path, key: str, value: Any) -> list[str]:
    """A flag set, with each ``--config`` path taken relative to the grid file, as ``base`` is."""
    if not isinstance(value, list) or not all(isinstance(v, (str, int, float)) for v in value):
        raise UditError(f"{path}: {key} must be a list of udit fit flags, e.g. [--model.block=cross_attn]")
    flags = [str(v) for v in value]
    for i, flag in enumerate(flags):
        config = flags[i + 1] if flag == "--config" and i + 1 < len(flags) else flag.removeprefix("--config=")
        if config != flag or flag == "--config":
            resolved = _config(path, f"{key}: --config", config)
            if flag == "--config":
                flags[i + 1] = resolved
            else:
                flags[i] = f"--config={resolved}"
    return flags


def _split_configs(flags: list[str]) -> tuple[list[str], list[str]]:
    """(the --config flags with their values, the other flags), each in their order."""
    configs, others, i = [], [], 0
    while i < len(flags):
        if flags[i] == "--config" and i + 1 < len(flags):
            configs += flags[i:i + 2]
            i += 2
            continue
        (configs if flags[i].startswith("--config=") else others).append(flags[i])
        i += 1
    return configs, others


def _cells(path: Path, axes: dict[str, dict[str, Any]], cells: Any) -> list[dict[str, str]]:
    """Every cell as {axis: value}, in the order of the axes."""
    if cells == "cross":
        return [dict(zip(axes, combo)) for combo in itertools.product(*(list(map(str, v)) for v in axes.values()))]
    if not isinstance(cells, list) or not cells or not all(isinstance(c, dict) for c in cells):
        raise UditError(f"{path}: cells must be 'cross' or a list of {{axis: value}}")
    out = []
    for i, cell in enumerate(cells):
        if set(cell) != set(axes):
            raise UditError(f"{path}: cells[{i}] must give a value for each axis ({', '.join(axes)}), got {cell}")
        for axis, value in cell.items():
            if str(value) not in map(str, axes[axis]):
                raise UditError(f"{path}: cells[{i}].{axis}: {value!r} is not one of {', '.join(map(str, axes[axis]))}")
        out.append({axis: str(cell[axis]) for axis in axes})
    return out


def trainings(runs: list[Run]) -> list[Run]:
    """The first of ``runs`` of each training folder: the runs to train (a perturb axis gives one
    training several runs, one per condition)."""
    first: dict[Path, Run] = {}
    for run in runs:
        first.setdefault(run.folder, run)
    return list(first.values())


# ---- the state of a run, on disk --------------------------------------------------------------------

DONE, FAILED, RUNNING, QUEUED = "done.json", "failed.json", "running.json", "queued.json"


def select_runs(grid: Grid, cells: list[str] | None, seeds: list[int] | None) -> list[Run]:
    """The grid's runs that ``--cells`` (a cell's full name, or an axis value: every cell with it) and
    ``--seeds`` select; a name or seed that selects nothing is refused in one line."""
    def named(c: str, r: Run) -> bool:
        return c == r.cell or c in r.values.values()

    runs = grid.runs
    if cells:
        names = list(dict.fromkeys(r.cell for r in grid.runs))
        unknown = [c for c in cells if not any(named(c, r) for r in grid.runs)]
        if unknown:
            raise UditError(f"--cells {' '.join(unknown)}: neither a cell of {grid.path} nor an axis value of one; "
                            f"its cells are {', '.join(names)}")
        runs = [r for r in runs if any(named(c, r) for c in cells)]
    if seeds:
        known = sorted({r.seed for r in grid.runs})
        unknown = [s for s in seeds if s not in known]
        if unknown:
            raise UditError(f"--seeds {' '.join(map(str, unknown))}: not seeds of {grid.path}; its seeds are "
                            f"{', '.join(map(str, known))}")
        runs = [r for r in runs if r.seed in seeds]
    return runs


def status(run: Run) -> str:
    """done, running, queued (submitted to SLURM, not started), failed or pending, from the run's folder."""
    if (run.folder / DONE).is_file():
        return "done"
    holder = read_json(run.folder / RUNNING)
    if holder and _holder_alive(holder):
        return "running"
    if (run.folder / FAILED).is_file():
        return "failed"
    queued = read_json(run.folder / QUEUED)
    if queued and not holder and _slurm_job_waiting(str(queued.get("slurm_job_id"))):
        return "queued"
    return "pending"


def grid_status(grid: Grid, run: Run) -> str:
    """``status``, or "recorded" where the grid's record (``--record``) holds the run's training and this
    machine has not finished it or is running it: done elsewhere, so not run again here."""
    state = status(run)
    if state in ("done", "running") or not grid.recorded:
        return state
    # Over the whole record, whatever runs a --cells selection leaves: a perturb axis's conditions share one training.
    recorded = {scored[0].run.training_name for scored in grid.recorded.values()}
    return "recorded" if run.training_name in recorded else state


def _slurm_job_waiting(job_id: str) -> bool:
    """Whether SLURM still holds the job (pending or running); True when squeue cannot be asked."""
    try:
        out = subprocess.run(["squeue", "-h", "-j", job_id, "-o", "%T"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return True
    return out.returncode == 0 and bool(out.stdout.strip())


def _holder_alive(holder: dict[str, Any]) -> bool:
    """Whether the process that marked a run running, or the fit it started, still runs. A SLURM
    job's mark is checked with squeue; another host's without a job id is trusted."""
    if holder.get("host") != socket.gethostname():
        job = holder.get("slurm_job_id")
        return _slurm_job_waiting(str(job)) if job else True
    return any(pid_alive(holder[key]) for key in ("pid", "fit_pid") if key in holder)


# The fits this process runs. A SIGTERM to a local grid stops each as a SIGTERM to the fit would
# (last.ckpt saved, the run marked failed, continued by the next grid) and starts no more; without
# this the grid would die alone and leave its fits running with no one to record how they end.
_fits: set[subprocess.Popen] = set()
_stopping = threading.Event()
_stopped_by: list[int] = [signal.SIGTERM]  # the signal that set _stopping


def stopping() -> bool:
    """Whether a SIGTERM told this grid to stop: work after a run (its scoring) asks, and stops too."""
    return _stopping.is_set()


def _stop_fits(signum: int, frame: Any) -> None:
    if not _stopping.is_set():
        _stopped_by[:] = [signum]
    _stopping.set()
    for fit in list(_fits):
        fit.terminate()


def run_one(args: list[str], folder: str, threads: int) -> dict[str, Any] | None:
    """Run one grid run's ``udit fit`` to its end and record how it ended; None when the run is done
    or another live process holds it. The job function of every executor: a local thread, a
    submitit local process and a SLURM job all call this."""
    folder_path = Path(folder)
    if _stopping.is_set():
        return None
    folder_path.mkdir(parents=True, exist_ok=True)
    mark = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time(),
            "slurm_job_id": os.environ.get("SLURM_JOB_ID")}
    if (folder_path / DONE).is_file() or not _claim(folder_path / RUNNING, mark):
        return None
    # A run continued from its last.ckpt reports the minutes of all its pieces, not only the last one.
    earlier = (read_json(folder_path / FAILED) or {}).get("minutes", 0.0)
    (folder_path / FAILED).unlink(missing_ok=True)
    (folder_path / QUEUED).unlink(missing_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    start, code = time.perf_counter(), None
    try:
        with open(folder_path / "fit.log", "a") as log:
            fit = subprocess.Popen([sys.executable, "-m", "udit.cli", *args], stdout=log, stderr=subprocess.STDOUT,
                                   env=env)
            _fits.add(fit)
            if _stopping.is_set():  # a stop that came while this fit was starting
                fit.terminate()
            # The fit's own pid too: if this process dies, the fit it started still holds the run.
            write_json(folder_path / RUNNING, {**mark, "fit_pid": fit.pid})
            try:
                code = fit.wait()
            except BaseException:
                # A SLURM time limit (submitit's signal), Ctrl+C, a kill of this process: a SIGTERM
                # makes the fit save last.ckpt within one episode, from which the next grid continues.
                fit.terminate()
                try:
                    code = fit.wait(timeout=90)
                except subprocess.TimeoutExpired:
                    fit.kill()
                    code = fit.wait()
                raise
            finally:
                _fits.discard(fit)
    finally:
        record = {"exit": code, "minutes": earlier + (time.perf_counter() - start) / 60, "args": args, **mark}
        if code == 0:
            write_json(folder_path / DONE, record)
        else:
            write_json(folder_path / FAILED, {**record, "last_line": last_words(folder_path / "fit.log", code)})
        (folder_path / RUNNING).unlink(missing_ok=True)
    return record


ANSI = re.compile(r"\x1b\[[0-9;]*m")


def last_words(log: Path, code: int | None) -> str:
    """How a fit that did not succeed ended, in one line for ``--status``: a stop by SIGTERM says so,
    else its udit error, else its last line that is not wandb's sign-off (terminal colours removed)."""
    if code in (128 + signal.SIGTERM, 128 + signal.SIGINT):
        name = "SIGTERM" if code == 128 + signal.SIGTERM else "Ctrl+C"
        return f"stopped by {name} after saving last.ckpt; the next udit grid continues it"
    text = log.read_text(errors="replace") if log.is_file() else ""
    lines = [ANSI.sub("", line).strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    errors = [line for line in lines if line.startswith("udit: error:")]
    others = [line for line in lines if not line.startswith("wandb:")]
    return (errors or others or lines or ["interrupted"])[-1]


def _claim(path: Path, mark: dict[str, Any]) -> bool:
    """Take a run for this process, atomically: False when a live process holds it."""
    holder = read_json(path)
    if holder is not None and _holder_alive(holder):
        return False
    path.unlink(missing_ok=True)  # a dead process's mark
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False  # another process took it just now
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(mark) + "\n")
    return True


# ---- executors ----------------------------------------------------------------------------------------


@dataclass
class Slurm:
    """What each SLURM job asks for (submitit's parameters)."""

    partition: str | None = None
    timeout_min: int = 24 * 60
    gpus_per_node: int = 1
    cpus_per_task: int = 8
    mem_gb: float | None = None


def run_grid(grid: Grid, executor: str = "local", jobs: int = 1, dry_run: bool = False,
             slurm: Slurm = Slurm(), cores: int | None = None, after: Any = None) -> list[Run]:
    """Start every run that is not done, running or queued; returns them. ``local`` and
    ``submitit-local`` run ``jobs`` at a time and wait for them, calling ``after(run)`` in the run's
    thread once it has finished (not for a run that failed or was stopped); ``slurm`` returns once all
    are submitted."""
    if executor not in ("local", "submitit-local", "slurm"):
        raise UditError(f"--executor {executor}: choose local, submitit-local or slurm")
    if executor == "slurm" and slurm.gpus_per_node != 1:
        raise UditError(f"--gpus {slurm.gpus_per_node}: a grid run is one SLURM task on one GPU; launch a "
                        "multi-GPU run with srun udit fit ... --trainer.devices N")
    dangling = next((r for r in grid.runs if r.folder.is_symlink() and not r.folder.exists()), None)
    if dangling is not None:
        raise UditError(f"{dangling.folder}: a link to the shared run {os.readlink(dangling.folder)}, which no longer "
                        "exists; remove the link to train the run here")
    trained = trainings(grid.runs)
    shared = share_finished(grid, [r for r in trained if grid_status(grid, r) == "pending"], dry_run)
    todo = [r for r in trained if grid_status(grid, r) in ("pending", "failed") and r not in shared]
    threads = slurm.cpus_per_task if executor == "slurm" else max(1, (cores or os.cpu_count() or 1) // max(1, jobs))
    if dry_run:
        for run in todo:
            # Quoted as a shell reads it (the tags are JSON, a path may hold spaces), so a line can be pasted.
            print(f"would run {run.training_name} ({executor}): udit {shlex.join(run.args)}")
        if executor == "slurm":
            print(f"each as one SLURM job: {', '.join(f'{k}={v}' for k, v in vars(slurm).items())}")
        return todo
    for run in {r.training: r for r in todo}.values():
        check_run(run)  # one seed per cell: the seeds differ only in --seed_everything
    for run in {r.cell: r for r in grid.runs if r.perturb}.values():
        check_conditions(run)
    def finished(run: Run, record: dict[str, Any] | None) -> None:
        if after is not None and record is not None and record["exit"] == 0 and not _stopping.is_set():
            after(run)

    if executor == "local":
        def start(run: Run) -> None:
            finished(run, run_one(run.args, str(run.folder), threads))
    else:
        import submitit

        ex = submitit.AutoExecutor(folder=grid.root / ".submitit" / "%j", cluster=executor.removeprefix("submitit-"))
        if executor == "slurm":
            ex.update_parameters(timeout_min=slurm.timeout_min, gpus_per_node=slurm.gpus_per_node,
                                 cpus_per_task=slurm.cpus_per_task, slurm_partition=slurm.partition,
                                 slurm_signal_delay_s=120, **({"mem_gb": slurm.mem_gb} if slurm.mem_gb else {}))
            for run in todo:
                job = ex.submit(run_one, run.args, str(run.folder), threads)
                run.folder.mkdir(parents=True, exist_ok=True)
                write_json(run.folder / QUEUED, {"slurm_job_id": job.job_id, "submitted": time.time()})
                print(f"submitted {run.training_name}: SLURM job {job.job_id}")
            return todo
        ex.update_parameters(timeout_min=slurm.timeout_min)

        def start(run: Run) -> None:
            try:
                record = ex.submit(run_one, run.args, str(run.folder), threads).result()
            except Exception as e:  # submitit's own failure (a timeout): the run is marked failed, the grid goes on
                print(f"{run.training_name}: {' '.join(str(e).split())[:300]}", file=sys.stderr)
                return
            finished(run, record)
    main_thread = threading.current_thread() is threading.main_thread()
    # Ctrl+C as SIGTERM: a KeyboardInterrupt here would leave the fits to end on their own SIGINT (a
    # terminal's reaches them too; a `kill -INT` of the grid would not), while queued runs still start.
    stops = (signal.SIGTERM, signal.SIGINT)
    previous = {s: signal.signal(s, _stop_fits) for s in stops} if main_thread else {}
    try:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            list(pool.map(start, todo))
    finally:
        for s, handler in previous.items():  # None: a handler installed outside Python, which the default stands for
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
    if _stopping.is_set():
        _stopping.clear()
        name = "SIGTERM" if _stopped_by[0] == signal.SIGTERM else "Ctrl+C"
        print(f"udit grid: stopped by {name}: each fit it ran saved last.ckpt; the same command continues them",
              file=sys.stderr)
        raise SystemExit(128 + _stopped_by[0])  # as if ended by the signal, after every fit saved last.ckpt
    return todo


# Settings that say where a run is written and what wandb calls it, or that a run's config.yaml holds
# only once it ran (its checkpoint folder, the checkpoint it continued and how it loaded that) or never
# (what udit fit links from the model's chunk and from the dataset, which the settings compared already
# fix), or how its rollout videos are played or at what rate a robot plays it (no outcome depends on
# either): two runs that differ only in these are the same training.
NOT_TRAINING = ("config", "trainer.default_root_dir", "wandb.name", "wandb.group", "wandb.tags",
                "checkpoint.dirpath", "ckpt_path", "weights_only", "data.horizon", "data.n_obs_steps",
                "data.n_action_steps", "model.init_args.action_dim", "model.init_args.action_space",
                "model.init_args.obs_shapes", "model.init_args.env_args", "model.init_args.control_hz",
                "data.control_hz", "rollout.video_fps", "trainer.enable_model_summary",
                "trainer.enable_progress_bar")


def _training(config: dict[str, Any]) -> dict[str, Any]:
    """A resolved ``udit fit`` config, flat (``model.init_args.lr``: value) and as YAML holds it (tuples as
    lists), without :data:`NOT_TRAINING`."""
    def flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    plain = json.loads(json.dumps(config, default=str))
    return {k: v for k, v in flat(plain).items() if k not in NOT_TRAINING}


def training_config(run: Run) -> dict[str, Any]:
    """What a run will train with: its flags resolved as ``udit fit`` resolves them (see :func:`_training`)."""
    from udit.training.cli import UditCLI

    args = run.args[1:]
    i = args.index("--ckpt_path")
    return _training(UditCLI(args[:i] + args[i + 2:], run=False, instantiate=False).config.as_dict())


def run_dir(run: Run) -> Path | None:
    """The run's ``version_N`` holding its ``last.ckpt`` (the newest, if a run was restarted from scratch)."""
    found = sorted(run.folder.glob("*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)
    return found[-1].parent.parent if found else None


def trained_config(run: Run) -> dict[str, Any] | None:
    """What a finished run trained with: the config.yaml its fit wrote (not its grid file as it reads now,
    which may have been edited since), or None where there is none to read."""
    saved = read_run_config(run_dir(run))
    return _training(saved) if saved is not None else None


def share_finished(grid: Grid, runs: list[Run], dry_run: bool = False) -> list[Run]:
    """Link each of ``runs`` not started yet whose training equals what a finished run of a grid in
    ``grid.reuse`` trained with to that run's folder (``dry_run``: only say so); the runs linked."""
    fresh = [r for r in runs if not r.folder.exists() and not r.folder.is_symlink()]
    if not grid.reuse or not fresh:
        return []
    finished = [o for g in grid.reuse for o in load_grid(g).runs if status(o) == "done" and not o.folder.is_symlink()]
    theirs = [(o, config) for o in finished if (config := trained_config(o)) is not None]
    if not theirs:
        return []
    shared = []
    for run in fresh:
        mine = training_config(run)
        twin = next((o for o, config in theirs if config == mine), None)
        if twin is None:
            continue
        print(f"{'would share' if dry_run else 'shared'} {run.training_name}: the same training as {twin.folder}, "
              "finished there; not run again", flush=True)
        if not dry_run:
            run.folder.parent.mkdir(parents=True, exist_ok=True)
            try:
                run.folder.symlink_to(os.path.relpath(twin.folder.resolve(), run.folder.parent.resolve()),
                                      target_is_directory=True)
            except FileExistsError:  # another udit grid of this grid got there first: its folder stands
                continue
        shared.append(run)
    return shared


def check_conditions(run: Run) -> None:
    """Refuse, before any training, a condition of a perturb axis that the cell's policy could not see
    (a visual one for a cell that observes no camera: its ``data.obs_keys`` hold no ``<camera>_image``)."""
    from udit.sim.perturb import check_applies
    from udit.training.cli import UditCLI

    args = run.args[1:]
    i = args.index("--ckpt_path")
    keys = UditCLI(args[:i] + args[i + 2:], run=False, instantiate=False).config.as_dict()["data"]["obs_keys"]
    # udit.sim.env names every camera observation <camera>_image, as robomimic's files do.
    cameras = [k for k in keys if str(k).endswith("_image")]
    try:
        check_applies({"perturb": list(run.perturb)}, f"grid cell {run.training}", cameras, f"axes.{PERTURB}")
    except UditError as e:
        raise UditError(f"grid cell {run.cell}: {e}") from None


def check_run(run: Run) -> None:
    """Parse a run's flags and check its model arguments, as ``udit fit`` would before any work, so a
    bad cell stops the grid before it starts rather than fails later."""
    from udit.training.cli import UditCLI

    args = run.args[1:]
    i = args.index("--ckpt_path")
    try:
        UditCLI(args[:i] + args[i + 2:], run=False, instantiate=False)
    except UditError as e:
        raise UditError(f"grid cell {run.cell}: {e}") from None
    except SystemExit:
        raise UditError(f"grid cell {run.cell}: its flags do not parse (the line above says why)") from None


def status_table(grid: Grid, picks: dict[str, str] | None = None) -> str:
    """One line per run and a count of each state, for ``udit grid --status``. In a tuned grid, a
    run at another seed than the tuning one is "waiting" for its group's pick (``picks``: cell ->
    picked / not picked / undecided), or "unpicked": not needed."""
    lines, counts = [], {"done": 0, "running": 0, "queued": 0, "failed": 0, "pending": 0}
    if grid.recorded:
        counts["recorded"] = 0
    if grid.tune:
        counts.update(waiting=0, unpicked=0)
    trained = trainings(grid.runs)
    for run in trained:  # a perturb axis's conditions share one training: listed once
        state = grid_status(grid, run)
        if grid.tune and run.seed != grid.tune.seed and state == "pending":
            pick = (picks or {}).get(run.cell, "undecided")
            state = {"undecided": "waiting", "not picked": "unpicked"}.get(pick, state)
        counts[state] += 1
        detail = ""
        if state == "failed":
            detail = f"  ({(read_json(run.folder / FAILED) or {}).get('last_line', '')})"
        elif state == "done":
            detail = f"  ({(read_json(run.folder / DONE) or {}).get('minutes', 0):.1f} min)"
        elif state == "recorded":
            minutes = next(s[0].train_minutes for s in grid.recorded.values()
                           if s[0].run.training_name == run.training_name)
            detail = f"  ({'?' if math.isnan(minutes) else f'{minutes:.1f}'} min, from the record)"
        if run.folder.is_symlink():
            detail += f"  (shared: {os.readlink(run.folder)})"
        lines.append(f"{state:<8} {run.training_name}{detail}")
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    each = len(grid.runs) // len(trained) if trained else 0
    scored = f" (each scored under {each} conditions)" if each > 1 else ""
    return "\n".join([*lines, f"{grid.name}: {len(trained)} runs{scored}: {summary}"])
