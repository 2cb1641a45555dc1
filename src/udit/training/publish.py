"""The study's published page: ``docs/results.md`` and its plots, made from committed CSVs alone.

``udit grid report GRID --publish docs/results.md`` scores a grid as ``udit grid report`` does, copies
its ``results.csv`` and ``rollouts.csv`` to ``docs/results/<grid>.csv`` and ``<grid>.rollouts.csv``,
and rewrites the page. ``udit grid report --publish docs/results.md`` rewrites the page from the
committed CSVs alone (no checkpoint, no evaluation): the same CSVs always give the same bytes. The
page's layout, the paper's numbers and the orderings the paper claims are data, in
``docs/results/study.yaml``::

    title: udit's study
    intro: text under the title
    sections:
      - grid: backbones                   # docs/results/backbones.csv
        title: Backbones at matched parameters
        seeds: 3                          # planned per cell (default 3)
        text: text under the heading
        paper: {udit: 0.82, dit: 0.74}    # the paper's number per cell, where it has one
        paper_note: RLBench, mean over 6 tasks
        claims: [[udit, dit], [dit, unet]]   # the paper's orderings: first above second

An ordering is decided by the 95% Welch interval of the difference between the two cells' mean
scores over training seeds: above zero agrees with the paper, below zero disagrees, and an interval
holding zero cannot decide it.
"""

from __future__ import annotations

import csv
import math
import shutil
import statistics
from pathlib import Path
from typing import Any

import yaml

from udit.errors import UditError
from udit.training.grid import Run
from udit.training.report import cell_table, interval95, plot_cells, plot_curves, read_scored, save_plot


def folder_of(page: Path) -> Path:
    """``docs/results.md`` keeps its CSVs, layout and plots in ``docs/results/``."""
    return page.with_suffix("")


def copy_results(report_dir: Path, grid_name: str, page: Path) -> None:
    """A grid report's CSVs into the page's folder, under the grid's name."""
    folder = folder_of(page)
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(report_dir / "results.csv", folder / f"{grid_name}.csv")
    shutil.copyfile(report_dir / "rollouts.csv", folder / f"{grid_name}.rollouts.csv")


def read_results(path: Path, top_k: int) -> tuple[list[dict[str, Any]], str]:
    """A committed results CSV as ``cell_table`` rows, and the protocol line that scored it."""
    runs: dict[str, Run] = {}

    def run_of(row: dict[str, str]) -> Run:
        return runs.setdefault(f"{row['cell']}/seed{row['seed']}", Run(row["cell"], {}, int(row["seed"]), Path(), []))

    by_run = read_scored(path, run_of)
    if not runs:
        raise UditError(f"{path}: holds no scored run")
    blocks = len(next(iter(by_run.values()))[0].blocks)
    cells = cell_table(list(runs.values()), top_k, by_run)
    episodes = cells[0]["episodes"]
    return cells, f"{blocks} block(s) of {episodes // blocks} episodes per checkpoint"


def read_curves(path: Path) -> dict[str, dict[int, list[float]]]:
    out: dict[str, dict[int, list[float]]] = {}
    if path.is_file():
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                out.setdefault(row["cell"], {}).setdefault(int(row["step"]), []).append(float(row["success"]))
    return out


def welch95(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """mean(a) - mean(b) and its 95% Welch t interval (NaN bounds with fewer than two seeds a side)."""
    diff = statistics.mean(a) - statistics.mean(b)
    if len(a) < 2 or len(b) < 2:
        return diff, math.nan, math.nan
    va, vb = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    if va + vb == 0:
        return diff, diff, diff
    from scipy import stats

    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    half = float(stats.t.ppf(0.975, dof) * math.sqrt(va + vb))
    return diff, diff - half, diff + half


def verdict(low: float, high: float) -> str:
    if math.isnan(low):
        return "undecided (fewer than 2 seeds)"
    if low > 0:
        return "agrees"
    if high < 0:
        return "disagrees"
    return "undecided"


def wilson95(p: float, n: int) -> tuple[float, float]:
    """The 95% Wilson interval of a success rate ``p`` over ``n`` episodes."""
    z = 1.959964
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def _mean_ci(values: list[float], episodes: int) -> tuple[str, str]:
    """The mean over seeds and its 95% t interval; with one seed, the Wilson interval over the episodes of
    one checkpoint (the conservative count: a top-k mean reuses the same episode seeds)."""
    mean, half = statistics.mean(values), interval95(values)
    if math.isnan(half):
        low, high = wilson95(mean, episodes)
        return f"{mean:.3f}", f"[{low:.3f}, {high:.3f}] (one seed: over its {episodes} episodes)"
    return f"{mean:.3f}", f"[{mean - half:.3f}, {mean + half:.3f}]"


def publish(page: str | Path) -> Path:
    """Rewrite ``page`` and its plots from the CSVs in its folder; returns the page."""
    page = Path(page)
    folder = folder_of(page)
    layout_path = folder / "study.yaml"
    if not layout_path.is_file():
        raise UditError(f"{layout_path}: no such file (the page's layout: title, intro and sections)")
    layout = yaml.safe_load(layout_path.read_text())
    if not isinstance(layout, dict) or not isinstance(layout.get("sections"), list):
        raise UditError(f"{layout_path}: expected a mapping with title, intro and a list of sections")
    lines = [f"# {layout.get('title', 'Results')}", "", str(layout.get("intro", "")).strip(), ""]
    summary: list[str] = []
    body: list[str] = []
    for i, section in enumerate(layout["sections"]):
        if not isinstance(section, dict) or "grid" not in section:
            raise UditError(f"{layout_path}: sections[{i}] must name its grid")
        body += _section(section, folder, page, summary)
    if summary:
        lines += ["## The paper's orderings, here", "",
                  "| section | paper: above | paper: below | here: difference | 95% interval | verdict |",
                  "|---|---|---|---:|---|---|", *summary, ""]
    page.write_text("\n".join(lines + body).rstrip() + "\n")
    return page


def _section(section: dict[str, Any], folder: Path, page: Path, summary: list[str]) -> list[str]:
    name, title = str(section["grid"]), str(section.get("title", section["grid"]))
    top_k, planned = int(section.get("top_k", 3)), int(section.get("seeds", 3))
    out = [f"## {title}", "", str(section.get("text", "")).strip(), ""]
    csv_path = folder / f"{name}.csv"
    if not csv_path.is_file():
        return out + [f"Not run yet (no `{folder.name}/{csv_path.name}`).", ""]
    cells, protocol = read_results(csv_path, top_k)
    paper = section.get("paper") or {}
    out += [f"Each run's score is the mean of its top {top_k} checkpoints by in-training rollout success, each "
            f"evaluated over {protocol}; mean and 95% t interval over training seeds. Data: "
            f"[`{csv_path.name}`]({folder.name}/{csv_path.name}).", "",
            f"| cell | top-{top_k} mean | 95% interval | last ckpt mean | seeds | episodes per ckpt | train min "
            f"(this CPU) |" + (" paper |" if paper else ""),
            "|---|---:|---|---:|---:|---:|---:|" + ("---:|" if paper else "")]
    for c in cells:
        mean, ci = _mean_ci(c["top"], c["episodes"])
        seeds = str(c["seeds"]) if c["seeds"] >= planned else f"{c['seeds']} of {planned}"
        row = (f"| {c['cell']} | {mean} | {ci} | {statistics.mean(c['last']):.3f} | {seeds} | {c['episodes']} | "
               f"{c['minutes']:.1f} |")
        if paper:
            row += f" {paper[c['cell']]} |" if c["cell"] in paper else " |"
        out.append(row)
    if section.get("paper_note"):
        out += ["", f"Paper: {str(section['paper_note']).strip()}"]
    by_cell = {c["cell"]: c for c in cells}
    for above, below in section.get("claims") or []:
        if above in by_cell and below in by_cell:
            diff, low, high = welch95(by_cell[above]["top"], by_cell[below]["top"])
            ci = "n/a" if math.isnan(low) else f"[{low:+.3f}, {high:+.3f}]"
            summary.append(f"| {title} | {above} | {below} | {diff:+.3f} | {ci} | {verdict(low, high)} |")
        else:
            summary.append(f"| {title} | {above} | {below} | | | not run yet |")
    save_plot(folder / f"{name}_cells.png", plot_cells, title, top_k, cells)
    out += ["", f"![{title}: per cell]({folder.name}/{name}_cells.png)"]
    by_step = read_curves(folder / f"{name}.rollouts.csv")
    if by_step:
        save_plot(folder / f"{name}_curves.png", plot_curves, title, by_step)
        out.append(f"![{title}: in-training rollouts]({folder.name}/{name}_curves.png)")
    return out + [""]
