"""A tuned grid, run in two phases: every selected cell's tuning seed first, then the other seeds of
each method's pick, once all of that method's tuning runs are done and scored (see the ``tune`` key in
:mod:`udit.study.grid`). The picks are made over the whole grid, never over what ``--cells`` and
``--seeds`` select: a method's pick needs every one of its tuning runs."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from udit.study.grid import FAILED, Grid, Run, Slurm, grid_status, read_json, run_grid
from udit.study.report import tuning_picks, tuning_scores


def picks_now(grid: Grid, cached_only: bool = False) -> dict[str, str]:
    """Each cell of a tuned grid: "picked", "not picked" or "undecided", from the scores there are now."""
    return tuning_picks(grid, tuning_scores(grid, cached_only))


def run_tuned(grid: Grid, selected: list[Run], executor: str = "local", jobs: int = 1, dry_run: bool = False,
              slurm: Slurm = Slurm(), after: Any = None) -> list[Run]:
    """Run the selected runs of a tuned grid in its two phases; returns the selected runs still waiting
    for their method's pick (SLURM and ``dry_run`` pick from cached scores, so theirs wait for
    ``udit grid report``)."""
    seed = grid.tune.seed
    tuning = [r for r in selected if r.seed == seed]
    if tuning:
        run_grid(replace(grid, runs=tuning), executor, jobs, dry_run, slurm, after=after)
    chosen = picks_now(grid, cached_only=dry_run or executor == "slurm")
    picked = [r for r in selected if r.seed != seed and chosen.get(r.cell) == "picked"]
    if picked:
        run_grid(replace(grid, runs=picked), executor, jobs, dry_run, slurm, after=after)
    return [r for r in selected if r.seed != seed and chosen.get(r.cell) == "undecided"]


def waiting_message(grid: Grid, waiting: list[Run], record: list[str] | None, executor: str) -> str:
    """One line on the runs :func:`run_tuned` left waiting: which methods, which of their tuning runs
    failed and why, and the commands that go on."""
    seed = grid.tune.seed
    groups = {grid.tune.group(r) for r in waiting}
    methods = ", ".join("-".join(g) for g in sorted(groups))
    again = " --record " + " ".join(record) if record else ""
    failed = [r for r in grid.runs if r.seed == seed and grid.tune.group(r) in groups
              and grid_status(grid, r) == "failed"]
    why = "".join(f"; {r.name} failed ({(read_json(r.folder / FAILED) or {}).get('last_line', '')})" for r in failed)
    score = f"udit grid report {grid.path}{again} (it scores them) and " if executor == "slurm" else ""
    return (f"the other seeds of {methods} wait for all of the method's tuning runs (seed {seed}) to be done and "
            f"scored{why}; then run {score}udit grid {grid.path}{again} again")
