"""``udit grid report``: a grid's finished runs scored under its protocol, as tables and plots.

Each kept checkpoint of each finished run (the ``best-*`` ones chosen by in-training rollout success,
and ``last.ckpt``) is evaluated over the protocol's seed blocks; a run's score is the mean of its top
``top_k`` checkpoints (the paper's number), with the last checkpoint's beside it. Evaluations are
cached beside the checkpoint they score (``<run>/eval/``), so a report run again, or after more runs
finished, evaluates only what is new. Written to ``<root>/report/``:

- ``results.csv``: one row per run and checkpoint (a grid with a ``perturb`` axis: per condition,
  each scored under its own, the cached evaluation named after it);
- ``rollouts.csv``: one row per run and in-training rollout (the curves);
- ``episodes.csv``: one row per scored episode (run, checkpoint, start seed, success, steps, and
  whether the run's score counts the checkpoint), which pairs two methods on the start states both
  were scored on;
- ``results.md``: per cell, mean, standard deviation and 95% interval over seeds, seeds, episodes
  and training minutes (with a ``perturb`` axis, also a table of each training under each condition);
- ``success_per_cell.png`` and ``success_vs_step.png`` (from each run's ``rollouts.jsonl``);
- with a ``perturb`` axis, ``conditions.png``: the first frame of the protocol's first seed under
  every condition, from each camera the policies observe (a contact sheet);
- where runs measured their sampled-action error (``val_action.jsonl``), ``signals.csv`` and
  ``signals.png``: per cell, Spearman's rho between each signal a run without a simulator has (that
  error, and the denoising validation loss) and the success of the rollout that followed it
  (:mod:`udit.study.signals`), also a table in ``results.md``.
"""

from __future__ import annotations

import csv
import math
import re
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from udit.errors import UditError
from udit.evaluation import file_stamp, refused_by_an_older_check
from udit.files import atomic_path, exclusive, write_json, write_text
from udit.policy import OBS_CHECK_VERSION
from udit.sim.perturb import SCENE_VERSION, condition_name, perturbed
from udit.study.grid import DONE, PERTURB, Grid, Protocol, Run, grid_status, read_json, run_dir, status, trainings
from udit.study.signals import correlation, paired
from udit.study.stats import interval95, success_interval
from udit.training.runs import VAL_ACTION, read_rollouts


@dataclass
class Scored:
    """One evaluated checkpoint of one run."""

    run: Run
    checkpoint: str  # file name
    kind: str  # best | last
    step: int
    blocks: list[float]  # success rate per seed block
    episodes: int
    train_minutes: float = math.nan  # the run's fit, from its done.json
    # Every episode it was scored on, (start seed, success, steps), in seed order: what pairs two
    # methods scored on the same start states. Empty where only the rates were kept (a results CSV).
    outcomes: tuple[tuple[int, bool, int], ...] = ()

    @property
    def success(self) -> float:
        return sum(self.blocks) / len(self.blocks)


def kept_checkpoints(folder: Path, last: bool = True) -> list[tuple[Path, str]]:
    """The best checkpoints, and last.ckpt where ``last`` (the protocol's) or there is no best one."""
    checkpoints = folder / "checkpoints"
    best = [(p, "best") for p in sorted(checkpoints.glob("best-*.ckpt"))]
    return best + ([(checkpoints / "last.ckpt", "last")] if last or not best else [])


def score_kept(run: Run, grid: Grid, progress: bool = True, cached_only: bool = False,
                  stop: Any = None) -> list[Scored]:
    """Every kept checkpoint of a finished run over every seed block, from the cache where it holds
    (``cached_only``: nothing when an evaluation is not cached). ``stop()`` true ends an evaluation
    within an episode (``udit.sim.rollouts.EvaluationStopped``); what was cached stays."""
    from udit.checkpoints import load_policy
    from udit.sim.rollouts import roll_out

    folder = run_dir(run)
    if folder is None:
        return []
    protocol, scored = grid.protocol, []
    minutes = (read_json(run.folder / DONE) or {}).get("minutes", math.nan)
    for ckpt, kind in kept_checkpoints(folder, protocol.last):
        stamp = file_stamp(ckpt)
        blocks = [protocol.seeds(b) for b in range(protocol.seed_blocks)]
        records = [read_json(_cache(folder, ckpt.name, seeds, protocol, run.perturb)) for seeds in blocks]
        stale = [r is None or r.get("checkpoint") != stamp or r.get("perturb", []) != list(run.perturb)
                 or (run.perturb and r.get("scene") != SCENE_VERSION) or refused_by_an_older_check(r)
                 for r in records]
        if any(stale) and cached_only:
            return []
        # The same weights score the same on the same seeds: a twin's evaluation, not a second one.
        twin = _same_weights(ckpt, scored, folder) if any(stale) and kind == "last" else None
        policy = None
        for b, seeds in enumerate(blocks):
            if not stale[b]:
                continue
            if twin is not None:
                record = {**read_json(_cache(folder, twin, seeds, protocol, run.perturb)), "same_weights_as": twin}
            else:
                if policy is None:
                    policy = load_policy(ckpt)
                    if not policy.hparams.get("env_args"):
                        raise UditError(f"{ckpt}: the checkpoint has no env_args to build its environment")
                    # roll_out() refuses a condition the policy cannot see
                    env_args = perturbed(policy.hparams["env_args"], run.perturb)
                if progress:
                    under = f" under {condition_name(env_args)}" if run.perturb else ""
                    print(f"evaluating {run.name} {ckpt.name}, seeds {seeds[0]}..{seeds[-1]}{under}", flush=True)
                result = roll_out(policy, env_args, seeds, protocol.max_steps, n_workers=protocol.n_workers,
                                  stop=stop)
                record = {"step": _step(ckpt), "perturb": list(run.perturb), "acting": policy.acting,
                          "obs_check": OBS_CHECK_VERSION, **result.to_dict()}
                if run.perturb:
                    record["scene"] = SCENE_VERSION
            records[b] = {**record, "checkpoint": stamp}
            write_json(_cache(folder, ckpt.name, seeds, protocol, run.perturb), records[b])
        outcomes = tuple((int(e["seed"]), bool(e["success"]), int(e["length"]))
                         for r in records for e in r.get("episodes", []))
        scored.append(Scored(run, ckpt.name, kind, int(records[0]["step"]), [r["success_rate"] for r in records],
                             protocol.episodes * protocol.seed_blocks, minutes, outcomes))
    return scored


def _cache(folder: Path, checkpoint: str, seeds: list[int], protocol: Protocol, perturb: tuple[str, ...] = ()) -> Path:
    """Where the evaluation of one kept checkpoint on one seed block (under a condition) is kept."""
    under = "-" + re.sub(r"[^A-Za-z0-9=+.]", "_", "+".join(perturb)) if perturb else ""
    stem = f"{Path(checkpoint).stem}-seed{seeds[0]}-n{len(seeds)}-steps{protocol.max_steps}"
    return folder / "eval" / f"{stem}{under}.json"


def _same_weights(last: Path, scored: list[Scored], folder: Path) -> str | None:
    """The best checkpoint already scored that holds exactly ``last``'s weights (the final rollout's
    best is saved at the same step as last.ckpt), or None."""
    import torch

    from udit.checkpoints import read_checkpoint

    step = _step(last)
    same_step = [s for s in scored if s.kind == "best" and s.step == step]
    if not same_step:
        return None
    weights = read_checkpoint(last, mmap=True)["state_dict"]
    for s in same_step:
        other = read_checkpoint(folder / "checkpoints" / s.checkpoint, mmap=True)["state_dict"]
        if other.keys() == weights.keys() and all(torch.equal(other[k], weights[k]) for k in weights):
            return s.checkpoint
    return None


def _step(ckpt: Path) -> int:
    from udit.checkpoints import read_checkpoint

    return int(read_checkpoint(ckpt, mmap=True).get("global_step", -1))


def run_score(scored: list[Scored], top_k: int, rank: str = "rollouts") -> tuple[float, float]:
    """(mean eval success of the top ``top_k`` kept checkpoints, the last checkpoint's: NaN where a
    protocol with ``last: false`` did not score it). ``rank`` rollouts (udit's rule): top by the
    in-training rollout success that kept them, and without best checkpoints the last alone; own
    (the paper's rule, optimistic): top by the eval scores themselves, over every scored checkpoint."""
    last = next((s for s in scored if s.kind == "last"), None)
    counted = chosen(scored, top_k, rank)
    return sum(s.success for s in counted) / len(counted), math.nan if last is None else last.success


def chosen(scored: list[Scored], top_k: int, rank: str = "rollouts") -> list[Scored]:
    """The scored checkpoints a run's score averages (:func:`run_score`)."""
    if rank == "own":
        return sorted(scored, key=lambda s: (-s.success, s.step))[:top_k]  # ties keep the earlier step
    best = [s for s in scored if s.kind == "best"]
    # best-...-successX.XX[-vN]: the rollout score that ranked them; ties keep the earlier step.
    best.sort(key=lambda s: (-_rollout_score(s.checkpoint), s.step))
    return best[:top_k] or [s for s in scored if s.kind == "last"]


def last_mean(values: list[float]) -> str:
    """The table's last-checkpoint column: the mean, or n/a where the protocol did not score it."""
    mean = statistics.mean(values)
    return "n/a" if math.isnan(mean) else f"{mean:.3f}"


def _rollout_score(name: str) -> float:
    found = re.search(r"-success(\d+(?:\.\d+)?)", name)
    if found is None:
        raise UditError(f"{name}: not a best-...-successX.XX checkpoint name")
    return float(found.group(1))


def tuning_picks(grid: Grid, scored: dict[str, list[Scored]]) -> dict[str, str]:
    """In a tuned grid, each cell -> "picked", "not picked" or "undecided" (a cell of its group has no
    scored tuning run yet): the pick of a group is its cell with the highest top-k score at the tuning
    seed, the first listed on a tie. ``grid`` must hold all of its runs (not a --cells selection):
    a method's pick needs every one of its cells."""
    if grid.tune is None:
        return {}
    groups: dict[tuple[str, ...], list[Run]] = {}
    for run in grid.runs:
        if run.seed == grid.tune.seed:
            groups.setdefault(grid.tune.group(run), []).append(run)
    picks = {}
    for runs in groups.values():
        if not all(scored.get(r.name) for r in runs):
            picks.update({r.cell: "undecided" for r in runs})
            continue
        # max keeps the first
        best = max(runs, key=lambda r: run_score(scored[r.name], grid.protocol.top_k, grid.protocol.rank)[0])
        picks.update({r.cell: "picked" if r is best else "not picked" for r in runs})
    return picks


def tuning_scores(grid: Grid, cached_only: bool = False, progress: bool = True) -> dict[str, list[Scored]]:
    """The scored tuning runs of a tuned grid that have finished (evaluating what is not cached)."""
    if grid.tune is None:
        return {}
    tuning = [r for r in grid.runs if r.seed == grid.tune.seed]
    here = {r.name: score_kept(r, grid, progress, cached_only) for r in tuning if status(r) == "done"}
    recorded = {r.name: grid.recorded[r.name] for r in tuning if r.name in grid.recorded}
    return {**recorded, **{name: s for name, s in here.items() if s or name not in recorded}}


def report(grid: Grid, progress: bool = True, cached_only: bool = False, stop: Any = None) -> Path:
    """Evaluate what is new, then write the tables and plots; returns the report folder.
    ``cached_only``: evaluate nothing, and leave out a finished run whose evaluations are not all
    cached yet (a report of what is done while a grid still evaluates the rest); ``stop``: as
    :func:`score_kept`'s."""
    finished = [r for r in grid.runs if status(r) == "done"]
    recorded = {r.name for r in grid.runs if grid_status(grid, r) == "recorded" and r.name in grid.recorded}
    if not finished and not recorded:
        raise UditError(f"{grid.path}: no run of the grid has finished yet (udit grid {grid.path} --status)")
    # A perturb grid evaluates condition by condition, every training under one before the next, so
    # a report stopped part way (or read with --cached) compares the trainings on the same conditions.
    order = sorted(finished, key=lambda r: _condition_index(grid, r))
    by_name = {r.name: score_kept(r, grid, progress, cached_only, stop) for r in order}
    # Scored on another machine (--record), and where this machine has no evaluation of its own to report.
    by_name.update({name: s for name, s in grid.recorded.items() if name in recorded or not by_name.get(name, True)})
    scored = {r.name: by_name[r.name] for r in grid.runs if by_name.get(r.name)}
    if not scored and cached_only:
        raise UditError(f"{grid.path}: no finished run has its evaluations cached yet; run udit grid report "
                        "without --cached to evaluate them")
    finished = [r for r in finished if r.name in scored]
    out = grid.root / "report"
    out.mkdir(parents=True, exist_ok=True)
    # Each file is atomic, the folder is not: two reports of one grid (udit grid report beside a
    # udit grid --publish) would otherwise interleave into a results.csv of one and a results.md of the other.
    with exclusive(out / LOCK, f"waiting for another process writing {out}"):
        picks = tuning_picks(grid, scored)
        _write_csv(out / "results.csv", grid, scored, picks)
        _write_rollouts_csv(out / "rollouts.csv", grid)
        _write_episodes_csv(out / EPISODES, grid, scored)
        cells = cell_table(grid.runs, grid.protocol.top_k, scored, grid.protocol.rank)
        signals = signal_table(finished)
        text = _markdown(grid, cells, len(scored), picks)
        if signals:
            _write_signals_csv(out / SIGNALS, grid, signals)
            save_plot(out / "signals.png", plot_signals, grid.name, signals)
            text = text.rstrip("\n") + "\n\n" + signals_markdown(signals)
        write_text(out / "results.md", text)
        save_plot(out / "success_per_cell.png", plot_cells, grid.name, grid.protocol.top_k, cells)
        save_plot(out / "success_vs_step.png", plot_curves, grid.name, curves(grid))
        if PERTURB in grid.runs[0].values and finished:  # drawn from a checkpoint here
            conditions_sheet(out / CONDITIONS, grid, finished)
    return out


LOCK = ".lock"  # held by the process writing a report folder or a results page's folder (udit.files.exclusive)


CONDITIONS = "conditions.png"
EPISODES = "episodes.csv"  # every scored episode: the record a paired analysis reads
# counted: 1 where the checkpoint is one of those its run's score averages (its top k under the protocol)
EPISODE_COLUMNS = ["grid", "cell", "seed", "checkpoint", "kind", "step", "episode_seed", "success", "length", "counted"]


def _condition_index(grid: Grid, run: Run) -> int:
    """Where the run's perturb value comes in its axis (0 for a grid without one)."""
    if PERTURB not in run.values:
        return 0
    values = list(dict.fromkeys(r.values[PERTURB] for r in grid.runs))
    return values.index(run.values[PERTURB])


def conditions_sheet(path: Path, grid: Grid, finished: list[Run]) -> None:
    """The contact sheet of a perturb grid's conditions, in the environment its first finished run
    was evaluated in (every run of such a grid evaluates in the scene its data was recorded in)."""
    import imageio.v3 as iio

    from udit.checkpoints import read_checkpoint
    from udit.sim.preview import contact_sheet

    folder = next((d for d in map(run_dir, finished) if d is not None), None)
    if folder is None:
        return
    env_args = read_checkpoint(folder / "checkpoints" / "last.ckpt", mmap=True)["hyper_parameters"]["env_args"]
    conditions = [list(c) for c in dict.fromkeys(r.perturb for r in grid.runs) if c]
    sheet = contact_sheet(env_args, conditions, grid.protocol.seeds(0)[0])
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, sheet, extension=".png")


def load_results(grid: Grid) -> dict[str, list[Scored]]:
    """The scored checkpoints of a report already written (``results.csv``), by run name, for a
    notebook: ``cell_table``, ``plot_cells`` and ``plot_curves`` take them."""
    by_name = {r.name: r for r in grid.runs}
    return read_scored(grid.root / "report" / "results.csv", lambda row: by_name[row_run_name(row)])


def read_records(grid: Grid, paths: list[str | Path]) -> Grid:
    """``--record``: ``grid`` with the runs that committed results CSVs hold (``udit grid report
    --publish``'s ``docs/results/<grid>.csv``, and its ``<grid>.rollouts.csv`` beside it), trained and
    scored on another machine. A CSV is this grid's, or one of a grid it reuses: that grid's runs
    stand for this grid's runs of exactly their training (as ``reuse`` links them on one machine, but
    resolved from both grid files as they read now, having no config.yaml to read), seed for seed. A
    CSV of any other grid, or scored under another protocol, is refused; the rows of cells the grid
    no longer has (or, on a perturb axis, whose condition changed) are left out, with a line saying
    so, as are the conditions of a recorded training that its record lacks."""
    import sys

    from udit.study.grid import load_grid

    def say(path: Path, text: str) -> None:
        print(f"--record {path}: {text}", file=sys.stderr)

    reused = {g.name: g for g in (load_grid(p) for p in grid.reuse)}
    scored: dict[str, list[Scored]] = {}
    curves: dict[str, list[tuple[int, float, int]]] = {}
    mine: dict[str, Any] | None = None  # my run name -> training config, resolved once if a reused grid needs it
    for path in map(Path, paths):
        rows = _record_rows(grid, path, set(reused))
        source = reused.get(rows[0]["grid"], grid)
        theirs = {r.name: r for r in source.runs}
        conditions = {r.cell: "+".join(r.perturb) for r in source.runs}
        fit = [row for row in rows if row_run_name(row) in theirs
               and row.get("condition", "") == conditions[row["cell"]]]
        left = sorted({row_run_name(row) for row in rows} - {row_run_name(row) for row in fit})
        if left:
            say(path, f"{len(left)} run(s) that {source.path} no longer has (or scores under another condition) "
                      f"are left out: {', '.join(left)}")
        wanted = sorted({row_run_name(row) for row in fit})
        if source is grid:
            as_mine = {name: theirs[name] for name in wanted}
        else:  # the reused grid's run -> this grid's run of the same training, under the same condition
            from udit.study.grid import training_config

            if mine is None:
                mine = {r.name: training_config(r) for r in grid.runs}
            as_mine = {}
            for name in wanted:
                config = training_config(theirs[name])
                twin = next((r for r in grid.runs if mine[r.name] == config and r.perturb == theirs[name].perturb),
                            None)
                if twin is not None:
                    as_mine[name] = twin
            # Which of the reused grid's runs stand for which of this grid's, so it can be checked.
            say(path, f"{source.name}'s " + ", ".join(f"{n} for {r.name}" for n, r in sorted(as_mine.items()))
                + " (the same training)" if as_mine else
                f"none of {source.name}'s runs it holds has the training of a run of {grid.name}")
        scored.update(scored_rows([row for row in fit if row_run_name(row) in as_mine],
                                  lambda row, runs=as_mine: runs[row_run_name(row)]))
        trained_as = {theirs[name].training_name: run.training_name for name, run in as_mine.items()}
        rollouts = path.with_name(path.name.removesuffix(".csv") + ".rollouts.csv")
        if not rollouts.is_file():
            say(path, f"no {rollouts.name} beside it: the recorded runs have no in-training curves")
            continue
        with open(rollouts, newline="") as f:
            points: dict[str, list[tuple[int, float, int]]] = {}
            for row in csv.DictReader(f):
                name = trained_as.get(row_run_name(row))
                if name is not None:
                    points.setdefault(name, []).append((int(row["step"]), float(row["success"]),
                                                        int(row["episodes"])))
        curves.update(points)  # a training recorded in two CSVs (its own grid's and a reused one's) once
    recorded = {s[0].run.training_name for s in scored.values()}
    lacking = [r.name for r in grid.runs if r.training_name in recorded and r.name not in scored]
    if lacking:
        say(Path(" ".join(map(str, paths))), f"{len(lacking)} condition(s) of recorded trainings are not in it and "
            f"are not scored: {', '.join(lacking)} (their checkpoints are on the machine that trained them)")
    from dataclasses import replace

    return replace(grid, recorded=scored, recorded_curves=curves)


def _record_rows(grid: Grid, path: Path, reused: set[str]) -> list[dict[str, str]]:
    """A --record CSV's rows, refused in one line unless they are this grid's (or a reused grid's) results
    scored under this grid's protocol."""
    if not path.is_file():
        raise UditError(f"--record {path}: no such file; it is the results CSV that udit grid report --publish "
                        f"writes for this grid (docs/results/{grid.name}.csv) or for a grid it reuses")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    needed = {"grid", "cell", "seed", "checkpoint", "kind", "step", "block_successes", "episodes", "train_minutes"}
    missing = sorted(needed - set(rows[0] if rows else needed))
    if missing or not rows:
        raise UditError(f"--record {path}: not a grid's results CSV (" +
                        (f"no column {', '.join(missing)})" if missing else "no rows)"))
    grids = sorted({row["grid"] for row in rows})
    if len(grids) > 1 or grids[0] not in {grid.name, *reused}:
        uses = f" or of a grid it reuses ({', '.join(sorted(reused))})" if reused else ""
        raise UditError(f"--record {path}: holds runs of grid {', '.join(grids)}, not of {grid.name} "
                        f"({grid.path}){uses}")
    episodes = grid.protocol.episodes * grid.protocol.seed_blocks
    other = sorted({row["episodes"] for row in rows} - {str(episodes)}
                   | {f"{row['episodes']} (in {len(row['block_successes'].split(';'))} blocks)" for row in rows
                      if len(row["block_successes"].split(";")) != grid.protocol.seed_blocks})
    if other:
        raise UditError(f"--record {path}: scored over {', '.join(other)} episodes a checkpoint, and {grid.path}'s "
                        f"protocol scores {episodes}: a record of another protocol")
    return rows


def row_run_name(row: dict[str, str]) -> str:
    """The name of the run a results or rollouts CSV row belongs to (``Run.name``)."""
    return f"{row['cell']}/seed{row['seed']}"


def read_scored(path: Path, run_of: Any) -> dict[str, list[Scored]]:
    """A results CSV's rows as scored checkpoints, by run name; ``run_of(row)`` gives each row's run."""
    with open(path, newline="") as f:
        return scored_rows(list(csv.DictReader(f)), run_of)


def scored_rows(rows: list[dict[str, str]], run_of: Any) -> dict[str, list[Scored]]:
    """Results rows (a CSV's, as dicts) as scored checkpoints, by run name."""
    scored: dict[str, list[Scored]] = {}
    for row in rows:
        run = run_of(row)
        blocks = [float(b) for b in row["block_successes"].split(";")]
        scored.setdefault(run.name, []).append(Scored(run, row["checkpoint"], row["kind"], int(row["step"]), blocks,
                                                      int(row["episodes"]), float(row["train_minutes"])))
    return scored


def _write_csv(path: Path, grid: Grid, scored: dict[str, list[Scored]], picks: dict[str, str]) -> None:
    """One row per run and checkpoint; a tuned grid's rows also say whether their cell is its group's pick."""
    axes = list(grid.runs[0].values)
    tuning = ["method", "tuning", "tuning_seed"] if grid.tune else []
    # A perturb axis names its conditions; the perturbations they are, for the page made from the CSV.
    conditions = ["training", "condition"] if PERTURB in axes else []
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["grid", "cell", *axes, "seed", "checkpoint", "kind", "step", "success", "block_successes",
                         "episodes", "train_minutes", *tuning, *conditions])
        for items in scored.values():
            for s in items:
                writer.writerow([grid.name, s.run.cell, *s.run.values.values(), s.run.seed, s.checkpoint, s.kind,
                                 s.step, f"{s.success:.4f}", ";".join(f"{b:.4f}" for b in s.blocks), s.episodes,
                                 f"{s.train_minutes:.2f}",
                                 *(["-".join(grid.tune.group(s.run)), picks[s.run.cell], grid.tune.seed]
                                   if grid.tune else []),
                                 *([s.run.training, "+".join(s.run.perturb)] if conditions else [])])


def _write_episodes_csv(path: Path, grid: Grid, scored: dict[str, list[Scored]]) -> None:
    """One row per scored episode: run, checkpoint and the episode's start seed, success and steps.
    Every method of a grid is scored on the same start seeds (the protocol's blocks), so two cells'
    rows pair by checkpoint rank and ``episode_seed``."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(EPISODE_COLUMNS)
        for items in scored.values():
            counted = {id(s) for s in chosen(items, grid.protocol.top_k, grid.protocol.rank)}
            for s in items:
                for seed, success, length in s.outcomes:
                    writer.writerow([grid.name, s.run.cell, s.run.seed, s.checkpoint, s.kind, s.step, seed,
                                     int(success), length, int(id(s) in counted)])


def rollout_records(run: Run) -> list[dict[str, Any]]:
    """The run's in-training rollouts (``rollouts.jsonl``), oldest first; none before its first."""
    return read_rollouts(run_dir(run))


def _write_rollouts_csv(path: Path, grid: Grid) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["grid", "cell", "seed", "step", "success", "episodes"])
        for run, step, success, episodes in _curve_points(grid):
            writer.writerow([grid.name, run.training, run.seed, step, f"{success:.4f}", episodes])


def _curve_points(grid: Grid) -> list[tuple[Run, int, float, int]]:
    """Every in-training rollout of every finished training (run, step, success rate, episodes), from its
    folder, or from the record where another machine trained it."""
    points = []
    for run in trainings(grid.runs):
        state = grid_status(grid, run)
        if state == "done":
            points += [(run, r["step"], r["success_rate"], r["n_episodes"]) for r in rollout_records(run)]
        elif state == "recorded":
            points += [(run, *point) for point in grid.recorded_curves.get(run.training_name, [])]
    return points


def cell_table(runs: list[Run], top_k: int, scored: dict[str, list[Scored]],
               rank: str = "rollouts") -> list[dict[str, Any]]:
    """Per cell of ``runs``: each seed's top-k score under ``rank`` (and ``own``: under the paper's
    rule), last-checkpoint score, seeds, episodes and minutes."""
    cells: list[dict[str, Any]] = []
    for cell in dict.fromkeys(r.cell for r in runs):
        scored_runs = [r for r in runs if r.cell == cell and scored.get(r.name)]
        if not scored_runs:
            continue
        tops, lasts = zip(*(run_score(scored[r.name], top_k, rank) for r in scored_runs))
        cells.append({"cell": cell, "seeds": len(scored_runs), "of": sum(r.cell == cell for r in runs),
                      "top": list(tops), "last": list(lasts),
                      "own": [run_score(scored[r.name], top_k, "own")[0] for r in scored_runs],
                      "minutes": statistics.mean(scored[r.name][0].train_minutes for r in scored_runs),
                      "episodes": scored[scored_runs[0].name][0].episodes})
    return cells


def _fmt(values: list[float]) -> tuple[str, str, str]:
    mean = statistics.mean(values)
    std = statistics.stdev(values) if len(values) > 1 else math.nan
    half = interval95(values)
    ci = success_interval(mean, half) if not math.isnan(half) else "n/a (one seed)"
    return f"{mean:.3f}", "n/a" if math.isnan(std) else f"{std:.3f}", ci


def _markdown(grid: Grid, cells: list[dict[str, Any]], n_finished: int, picks: dict[str, str]) -> str:
    p = grid.protocol
    lines = [
        f"# {grid.name}",
        "",
        f"Each run's score is the mean evaluation success of its top {p.top_k} checkpoints by "
        + ("in-training rollout success (udit's rule)" if p.rank == "rollouts" else
           "those same evaluation scores (the paper's rule, protocol rank: own; optimistic, as the scores both pick "
           "and measure)")
        + f"; each checkpoint is evaluated over {p.seed_blocks} seed block(s) of {p.episodes} episodes "
        f"(seeds from 200000), max steps {p.max_steps or 'the task budget'}"
        + ("" if p.last else "; the last checkpoint is not scored (protocol last: false)")
        + ". Mean, standard deviation and "
        f"95% t interval (clipped to [0, 1]) are over training seeds. {n_finished} of {len(grid.runs)} runs "
        "finished and scored.",
        *([f"Tuned over {', '.join(grid.tune.axes)} at seed {grid.tune.seed}: only each method's pick (marked) "
           "runs the other seeds."] if grid.tune else []),
        "",
        f"| cell | top-{p.top_k} mean | std | 95% interval | last ckpt mean | "
        + (f"top-{p.top_k} by own score | " if p.rank == "rollouts" else "")
        + "seeds | episodes per ckpt | train min |",
        "|---|---|---|---|---|---|---|---|" + ("---|" if p.rank == "rollouts" else ""),
    ]
    for c in cells:
        mean, std, ci = _fmt(c["top"])
        seeds = f"{c['seeds']}" if c["seeds"] == c["of"] else f"{c['seeds']} of {c['of']}"
        name = c["cell"] + {"picked": " (picked)", "undecided": " (tuning)"}.get(picks.get(c["cell"], ""), "")
        own = f"{statistics.mean(c['own']):.3f} | " if p.rank == "rollouts" else ""
        lines.append(f"| {name} | {mean} | {std} | {ci} | {last_mean(c['last'])} | {own}{seeds} | "
                     f"{c['episodes']} | {c['minutes']:.1f} |")
    if grid.runs and PERTURB in grid.runs[0].values:
        lines += ["", *robustness_table(with_conditions(cells, grid.runs), p.top_k)]
    return "\n".join(lines) + "\n"


def robustness_table(cells: list[dict[str, Any]], top_k: int) -> list[str]:
    """Markdown lines: a row per training, a column per condition of a perturb axis, each the top-k
    mean and standard deviation over seeds (blank where nothing is scored yet); ``cells`` carry their
    ``training``, ``perturb`` (the axis value) and ``condition`` (its perturbations)."""
    conditions = list(dict.fromkeys(c["perturb"] for c in cells))
    spelled = {c["perturb"]: c["condition"] or "unperturbed" for c in cells}
    table: dict[str, dict[str, str]] = {c["training"]: {} for c in cells}
    for c in cells:
        mean, std, _ = _fmt(c["top"])
        table[c["training"]][c["perturb"]] = f"{mean} ± {std}" if std != "n/a" else mean
    return [f"Top-{top_k} success under each condition (mean ± std over seeds):", "",
            "| training | " + " | ".join(f"{c} ({spelled[c]})" for c in conditions) + " |",
            "|---|" + "---|" * len(conditions),
            *(f"| {t} | " + " | ".join(row.get(c, "") for c in conditions) + " |" for t, row in table.items())]


def with_conditions(cells: list[dict[str, Any]], runs: list[Run]) -> list[dict[str, Any]]:
    """``cell_table`` rows of a grid with a perturb axis, each with its training and condition."""
    by_cell = {r.cell: r for r in runs}
    return [{**c, "training": by_cell[c["cell"]].training, "perturb": by_cell[c["cell"]].values[PERTURB],
             "condition": "+".join(by_cell[c["cell"]].perturb)} for c in cells]


def save_plot(path: Path, plot: Any, *args: Any) -> None:
    """``plot(ax, *args)`` as a PNG that the same inputs always write byte for byte (no timestamps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    plot(ax, *args)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=120, metadata={"Software": None})
    finally:
        plt.close(fig)


def plot_cells(ax: Any, title: str, top_k: int, cells: list[dict[str, Any]]) -> None:
    """Each cell's mean top-k score with its 95% interval over seeds, and the last checkpoint's mean."""
    x = range(len(cells))
    means = [statistics.mean(c["top"]) for c in cells]
    errors = [0.0 if math.isnan(interval95(c["top"])) else interval95(c["top"]) for c in cells]
    ax.bar(x, means, yerr=errors, capsize=4, color="tab:blue", label=f"top-{top_k} mean")
    lasts = [statistics.mean(c["last"]) for c in cells]
    if not all(math.isnan(v) for v in lasts):  # a protocol with last: false scores none
        ax.scatter(x, lasts, color="black", zorder=3, label="last checkpoint")
    ax.set_xticks(list(x), [c["cell"] for c in cells], rotation=30, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"{title}: mean and 95% interval over seeds")
    ax.legend(loc="lower right", fontsize=8)


def curves(grid: Grid) -> dict[str, dict[int, list[float]]]:
    """Per cell, each in-training rollout step's success rates over the finished seeds."""
    out: dict[str, dict[int, list[float]]] = {}
    for run, step, success, _ in _curve_points(grid):
        out.setdefault(run.training, {}).setdefault(step, []).append(success)
    return out


def plot_curves(ax: Any, title: str, by_cell: dict[str, dict[int, list[float]]]) -> None:
    """In-training rollout success against step, per cell, averaged over seeds."""
    for cell, by_step in by_cell.items():
        steps = sorted(by_step)
        ax.plot(steps, [statistics.mean(by_step[s]) for s in steps], marker="o", label=cell)
    ax.set_xlabel("training step")
    ax.set_ylabel("rollout success (mean over seeds)")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"{title}: in-training rollouts")
    ax.legend(fontsize=8)


SIGNALS = "signals.csv"
# What a run without a simulator can rank its checkpoints by: the sampled-action error (the nearest of
# K chunks, and one chunk) and the denoising validation loss; a useful one correlates negatively.
SIGNAL_KEYS = ("val_action/min_mse", "val_action/mse", "val_loss")


def signal_table(finished: list[Run]) -> list[dict[str, Any]]:
    """Per trained cell whose runs recorded sampled-action errors: the pairs of a measurement and the
    rollout after it, over the cell's seeds, and each signal's Spearman rho against that success."""
    by_cell: dict[str, list[Path]] = {}
    for run in trainings(finished):
        folder = run_dir(run)
        if folder is not None and read_rollouts(folder, VAL_ACTION):
            by_cell.setdefault(run.training, []).append(folder)
    table = []
    for cell, folders in by_cell.items():
        pairs = [p for f in folders for p in paired(f)]
        table.append({"cell": cell, "pairs": pairs, **correlation(pairs, SIGNAL_KEYS)})
    return table


def _write_signals_csv(path: Path, grid: Grid, signals: list[dict[str, Any]]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["grid", "cell", "pairs", *(f"rho_{k.split('/')[-1]}" for k in SIGNAL_KEYS)])
        for row in signals:
            writer.writerow([grid.name, row["cell"], row["n"],
                             *("" if row[k] is None else f"{row[k]:.4f}" for k in SIGNAL_KEYS)])


def signals_markdown(signals: list[dict[str, Any]]) -> str:
    def rho(value: float | None) -> str:
        return "n/a" if value is None else f"{value:+.2f}"

    lines = ["### Does a signal without a simulator predict success?", "",
             "Spearman's rho between each signal and the success of the in-training rollout that followed it, "
             "over the cell's measurements (negative: less error, more success).", "",
             "| cell | pairs | sampled-action error, nearest of K | one sample | denoising val loss |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['cell']} | {r['n']} | " + " | ".join(rho(r[k]) for k in SIGNAL_KEYS) + " |" for r in signals]
    return "\n".join(lines) + "\n"


def plot_signals(ax: Any, title: str, signals: list[dict[str, Any]]) -> None:
    """Each measurement's sampled-action error (nearest of K) against the next rollout's success, per cell."""
    for row in signals:
        points = [(m["val_action/min_mse"], r["success_rate"]) for m, r in row["pairs"]
                  if m.get("val_action/min_mse") is not None]
        if points:
            x, y = zip(*points)
            rho = row["val_action/min_mse"]
            ax.scatter(x, y, label=f"{row['cell']} (rho {'n/a' if rho is None else f'{rho:+.2f}'})", alpha=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("sampled-action error, nearest of K (normalised MSE)")
    ax.set_ylabel("next rollout's success")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{title}: sampled-action error against success")
    ax.legend(fontsize=8)


def log_to_wandb(grid: Grid, out: Path, mode: str = "auto") -> None:
    """The results table and plots as one wandb run of the grid's group (job type ``report``)."""
    import wandb

    from udit.training.runs import wandb_mode

    mode = wandb_mode(mode)
    if mode == "disabled":
        return
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))
    run = wandb.init(project="udit", group=grid.name, job_type="report", name=f"{grid.name}/report", dir=str(out),
                     mode=mode)
    run.log({"results": wandb.Table(columns=rows[0], data=rows[1:]),
             **{p.stem: wandb.Image(str(p)) for p in sorted(out.glob("*.png"))}})
    run.finish()
