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
        claims: [[udit, dit, 0.06], [udit, unet]]   # the paper's orderings: first above second, and
                                          # where the paper gives one, its margin (success rate)
        observations: [[dit, unet]]       # other orderings worth reading, which the paper does not claim
        relative_to: normal               # a perturb grid: compare each policy's change from its own
                                          # score under this condition, not the raw scores

A tuned grid (``tune`` in its grid file) is shown one row per method, at the cell its tuning picked,
and named by the method (``udit``, not ``udit-lr0.001-k2``: ``paper`` and ``claims`` name methods),
with a second table of every setting's score at the tuning seed.

An ordering is decided by the 95% Welch interval of the difference between the two cells' mean
scores over training seeds: above zero agrees with the paper, below zero disagrees, and an interval
holding zero cannot decide it. Where the paper gives its margin, the table also says whether the
interval holds it or rules it out: an undecided interval that lies below the paper's margin still
excludes an effect of the paper's size.

Each cell's score is udit's rule (top k by the in-training rollouts that kept them, scored on fresh
episodes); the paper's rule (top k by those fresh scores themselves, optimistic) is beside it.
"""

from __future__ import annotations

import contextlib
import csv
import math
import shutil
import statistics
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from udit.errors import UditError
from udit.files import atomic_path, exclusive, write_text
from udit.study.grid import PERTURB, Grid, Run
from udit.study.report import (
    CONDITIONS,
    EPISODES,
    LOCK,
    cell_table,
    last_mean,
    plot_cells,
    plot_curves,
    read_scored,
    robustness_table,
    row_run_name,
    run_score,
    save_plot,
    scored_rows,
    tuning_picks,
)
from udit.study.stats import (
    interval95,
    mover95,
    newcombe95,
    paired_bootstrap95,
    success_interval,
    verdict,
    welch95,
    wilson95,
)


def folder_of(page: Path) -> Path:
    """``docs/results.md`` keeps its CSVs, layout and plots in ``docs/results/``."""
    return page.with_suffix("")


def copy_results(report_dir: Path, grid: Grid, page: Path) -> tuple[list[str], list[str]]:
    """A grid report's CSVs into the page's folder, under the grid's name. Run folders stay on the
    machine that made them, so the committed CSV is the record: the runs it holds and the report
    does not (made on another machine) keep their rows, after the report's, unless their cell has
    left the grid or they were scored under another protocol (those are dropped: git keeps them).
    A tuned grid's picks are made again over the rows kept and new. Returns (kept, dropped) runs."""
    with page_lock(page):
        return _copy_results(report_dir, grid, page)


def _copy_results(report_dir: Path, grid: Grid, page: Path) -> tuple[list[str], list[str]]:
    folder = folder_of(page)
    target, curves_target = folder / f"{grid.name}.csv", folder / f"{grid.name}.rollouts.csv"
    header, new = _rows(report_dir / "results.csv")
    old_header, old = _rows(target) if target.is_file() else (header, [])
    if old and old_header != header:
        raise UditError(f"{target}: its columns ({', '.join(old_header)}) differ from the report's "
                        f"({', '.join(header)}), so its runs that are not on this machine cannot be kept beside "
                        "the new ones")
    names, episodes = {r.name for r in grid.runs}, {row["episodes"] for row in new}
    conditions = {r.cell: "+".join(r.perturb) for r in grid.runs}
    ran = {row_run_name(row) for row in new}
    elsewhere = dict.fromkeys(row_run_name(row) for row in old if row_run_name(row) not in ran)
    # Unfit: a cell that left the grid, another protocol, or (a perturb axis) another condition now.
    unfit = {row_run_name(row) for row in old if row_run_name(row) not in names or row["episodes"] not in episodes
             or row.get("condition", "") != conditions.get(row["cell"], "")}
    kept, dropped = [n for n in elsewhere if n not in unfit], [n for n in elsewhere if n in unfit]
    rows = [*new, *(row for row in old if row_run_name(row) in kept)]
    if grid.tune:  # this machine's picks saw only its own runs: decide them over every row
        by_name = {r.name: r for r in grid.runs}
        picks = tuning_picks(grid, scored_rows(rows, lambda row: by_name[row_run_name(row)]))
        rows = [{**row, "tuning": picks[row["cell"]]} for row in rows]
    _write_rows(target, header, rows)
    # A rollout row belongs to a training (a perturb axis shares one over its conditions' cells).
    _merge_rows(report_dir / "rollouts.csv", curves_target, {r.training_name for r in grid.runs if r.name in kept})
    if (report_dir / EPISODES).is_file():  # every scored episode, where this machine scored any
        _merge_rows(report_dir / EPISODES, folder / f"{grid.name}.{EPISODES}", set(kept), skip_empty=True)
    if (report_dir / CONDITIONS).is_file():  # a perturb grid's picture of its conditions
        with atomic_path(folder / f"{grid.name}_{CONDITIONS}") as tmp:
            shutil.copyfile(report_dir / CONDITIONS, tmp)
    return kept, dropped


@contextlib.contextmanager
def page_lock(page: str | Path) -> Iterator[None]:
    """Hold the results page's folder for this process while its CSVs, plots and page are rewritten:
    each file is atomic, but two publishers (two machines' udit grid --publish on a shared disk, a
    udit grid report beside them) would otherwise merge rows from a CSV the other is replacing."""
    folder = folder_of(Path(page))
    folder.mkdir(parents=True, exist_ok=True)
    with exclusive(folder / LOCK, f"waiting for another process publishing to {folder}"):
        yield


def _merge_rows(report: Path, target: Path, kept: set[str], skip_empty: bool = False) -> None:
    """``target`` rewritten as the report's rows, then its own rows of the ``kept`` runs (scored on
    another machine); ``skip_empty``: no file at all where both are empty."""
    header, rows = _rows(report)
    rows += [row for row in (_rows(target)[1] if target.is_file() else []) if row_run_name(row) in kept]
    if rows or not skip_empty:
        _write_rows(target, header, rows)


def publisher(grid: Grid, page: str | Path) -> Any:
    """``udit grid --publish PAGE``: a function that, after each finished run, scores what is new under
    the grid's protocol and merges it into the page's CSVs and the page, one run at a time, so a
    machine that goes away loses only the runs it had not finished. A SIGTERM to the grid stops a
    scoring within an episode; the next report scores what it left."""
    import threading

    from udit.sim.rollouts import EvaluationStopped
    from udit.study.grid import stopping
    from udit.study.report import report

    publish(page)  # the page's layout is checked before any run starts
    lock = threading.Lock()

    def after(run: Run) -> None:
        with lock:
            try:
                out = report(grid, stop=stopping)
            except EvaluationStopped:
                print(f"{run.training_name}: stopped while scoring; the next udit grid report scores it", flush=True)
                return
            with page_lock(page):  # the merged CSVs and the page made from them, as one
                copy_results(out, grid, Path(page))
                print(f"{run.training_name}: scored, and published to {publish(page)}", flush=True)

    return after


def _rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _write_rows(path: Path, header: list[str], rows: list[dict[str, str]]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, header)
        writer.writeheader()
        writer.writerows(rows)


def read_results(path: Path, top_k: int) -> tuple[list[dict[str, Any]], str]:
    """A committed results CSV as ``cell_table`` rows, and the protocol line that scored it. A tuned
    grid's rows also carry their method, whether the cell is its pick, and its tuning seed's score."""
    runs: dict[str, Run] = {}
    tuned: dict[str, tuple[str, str, int]] = {}  # cell -> (method, picked | not picked | undecided, tuning seed)
    perturbed: dict[str, dict[str, str]] = {}  # cell -> its training, perturb axis value and condition

    def run_of(row: dict[str, str]) -> Run:
        if "tuning" in row:
            tuned[row["cell"]] = (row["method"], row["tuning"], int(row["tuning_seed"]))
        if "condition" in row:
            perturbed[row["cell"]] = {"training": row["training"], "perturb": row[PERTURB],
                                      "condition": row["condition"]}
        return runs.setdefault(row_run_name(row), Run(row["cell"], {}, int(row["seed"]), Path(), []))

    by_run = read_scored(path, run_of)
    if not runs:
        raise UditError(f"{path}: holds no scored run")
    blocks = len(next(iter(by_run.values()))[0].blocks)
    cells = cell_table(list(runs.values()), top_k, by_run)
    for c in cells:
        c.update(perturbed.get(c["cell"], {}))
        if c["cell"] in tuned:
            c["method"], c["tuning"], c["tuning_seed"] = tuned[c["cell"]]
            first = by_run[f"{c['cell']}/seed{c['tuning_seed']}"]
            c["tuning_score"], c["tuning_last"] = run_score(first, top_k)
            c["tuning_minutes"] = first[0].train_minutes
    episodes = cells[0]["episodes"]
    return cells, f"{blocks} block(s) of {episodes // blocks} episodes per checkpoint"


def read_curves(path: Path) -> dict[str, dict[int, list[float]]]:
    out: dict[str, dict[int, list[float]]] = {}
    if path.is_file():
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                out.setdefault(row["cell"], {}).setdefault(int(row["step"]), []).append(float(row["success"]))
    return out


def _mean_ci(values: list[float], episodes: int) -> tuple[str, str]:
    """The mean over seeds and its 95% t interval; with one seed, the Wilson interval over the episodes of
    one checkpoint (the conservative count: a top-k mean reuses the same episode seeds)."""
    mean, half = statistics.mean(values), interval95(values)
    if math.isnan(half):
        low, high = wilson95(mean, episodes)
        return f"{mean:.3f}", f"[{low:.3f}, {high:.3f}] (one seed: over its {episodes} episodes)"
    return f"{mean:.3f}", success_interval(mean, half)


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
    with page_lock(page):  # the plots and the page of one set of CSVs
        _publish(page, layout, layout_path)
    return page


def _publish(page: Path, layout: dict[str, Any], layout_path: Path) -> None:
    folder = folder_of(page)
    lines = [f"# {layout.get('title', 'Results')}", "", str(layout.get("intro", "")).strip(), ""]
    summary: list[str] = []
    observed: list[str] = []
    body: list[str] = []
    for i, section in enumerate(layout["sections"]):
        if not isinstance(section, dict) or "grid" not in section:
            raise UditError(f"{layout_path}: sections[{i}] must name its grid")
        for key in ("claims", "observations"):
            section[key] = _orderings(layout_path, i, key, section.get(key))
        body += _section(section, folder, page, summary, observed)
    if summary:
        lines += ["## The paper's claims, here", "",
                  "| section | paper: above | paper: below | paper's margin | here: difference | 95% interval | "
                  "verdict | the interval and the paper's margin |",
                  "|---|---|---|---:|---:|---|---|---|", *summary, ""]
    if observed:
        lines += ["## Other orderings read here (not claims of the paper)", "",
                  "| section | above | below | difference | 95% interval | reading |",
                  "|---|---|---|---:|---|---|", *observed, ""]
    write_text(page, "\n".join(lines + body).rstrip() + "\n")


def _orderings(layout: Path, i: int, key: str, spec: Any) -> list[tuple[str, str, float | None]]:
    """A section's ``claims`` or ``observations``: [above, below] pairs, a claim with the paper's margin third."""
    out: list[tuple[str, str, float | None]] = []
    for j, item in enumerate(spec or []):
        margin_ok = key == "claims" and len(item) == 3 and isinstance(item[2], (int, float)) and not isinstance(
            item[2], bool) if isinstance(item, list) else False
        if not isinstance(item, list) or not (len(item) == 2 or margin_ok) or not all(
                isinstance(name, str) for name in item[:2]):
            form = "[above, below] or [above, below, margin]" if key == "claims" else "[above, below]"
            raise UditError(f"{layout}: sections[{i}].{key}[{j}] must be {form}, got {item!r}")
        out.append((item[0], item[1], float(item[2]) if len(item) == 3 else None))
    return out


def _against_margin(low: float, high: float, margin: float | None) -> str:
    """What an interval of a difference says of the paper's margin: held, ruled out, or exceeded."""
    if margin is None or math.isnan(low):
        return ""
    if high < margin:
        return f"rules it out: below the paper's {margin:+.3f}"
    if low > margin:
        return f"above the paper's {margin:+.3f}"
    return "holds it"


def _compare(a: dict[str, Any], b: dict[str, Any]) -> tuple[float, float, float, str]:
    """a's score minus b's, its 95% interval and how the interval was made: Welch's over training
    seeds, or with one seed each Newcombe's over the episodes."""
    if len(a["top"]) == 1 and len(b["top"]) == 1:  # one training each: decided over its episodes
        diff, low, high = newcombe95(a["top"][0], a["episodes"], b["top"][0], b["episodes"])
        return diff, low, high, " (one seed each: over the episodes)"
    diff, low, high = welch95(a["top"], b["top"])
    return diff, low, high, ""


def _change(cell: dict[str, Any], ref: dict[str, Any]) -> tuple[float, float, float, str]:
    """A policy's change from its own score under the reference condition (the same training, scored
    under both): per seed and by the t interval over seeds, or with one seed over the episodes."""
    if len(cell["top"]) == 1:
        diff, low, high = newcombe95(cell["top"][0], cell["episodes"], ref["top"][0], ref["episodes"])
        return diff, low, high, " (one seed: over the episodes)"
    changes = [x - y for x, y in zip(cell["top"], ref["top"])]
    mean, half = statistics.mean(changes), interval95(changes)
    return mean, mean - half, mean + half, ""


def _relative(a: dict[str, Any], b: dict[str, Any], ref_a: dict[str, Any],
              ref_b: dict[str, Any]) -> tuple[float, float, float, str]:
    """a's change from its reference minus b's (which policy loses less), MOVER on the two changes."""
    (da, la, ua, how), (db, lb, ub, _) = _change(a, ref_a), _change(b, ref_b)
    diff, low, high = mover95((da, la, ua), (db, lb, ub))
    return diff, low, high, f" (changes from {ref_a['perturb']}{'; ' + how.strip(' ()') if how else ''})"


def _tuning_table(cells: list[dict[str, Any]], top_k: int) -> list[str]:
    """Every cell of a tuned grid at its tuning seed, and which one each method kept."""
    seed = cells[0]["tuning_seed"]
    out = ["", f"Tuning: each method's settings at seed {seed}, the same sweep for every method; the highest "
           f"top-{top_k} score is its pick (a tie keeps the first listed), which alone runs the other seeds.", "",
           f"| method | setting | top-{top_k} at seed {seed} | last ckpt | train min | |",
           "|---|---|---:|---:|---:|---|"]
    for c in cells:
        mark = {"picked": "picked", "undecided": "tuning not finished"}.get(c["tuning"], "")
        out.append(f"| {c['method']} | {c['cell']} | {c['tuning_score']:.3f} | {last_mean([c['tuning_last']])} | "
                   f"{c['tuning_minutes']:.1f} |" + (f" {mark} |" if mark else " |"))
    return out


def _section(section: dict[str, Any], folder: Path, page: Path, summary: list[str], observed: list[str]) -> list[str]:
    name, title = str(section["grid"]), str(section.get("title", section["grid"]))
    top_k, planned = int(section.get("top_k", 3)), int(section.get("seeds", 3))
    out = [f"## {title}", "", str(section.get("text", "")).strip(), ""]
    csv_path = folder / f"{name}.csv"
    if not csv_path.is_file():
        return out + [f"Not run yet (no `{folder.name}/{csv_path.name}`).", ""]
    cells, protocol = read_results(csv_path, top_k)
    tuning = [c for c in cells if "tuning" in c]
    if tuning:  # the table shows each method at its pick, named by the method; the sweep has its own table
        cells = [{**c, "cell": c["method"], "setting": c["cell"]} for c in cells if c["tuning"] == "picked"]
        if not cells:
            return out + ["No method has finished its tuning runs yet.", *_tuning_table(tuning, top_k), ""]
    paper = section.get("paper") or {}
    unscored = all(math.isnan(v) for c in cells for v in c["last"])  # a protocol with last: false
    out += [f"Each run's score is the mean of its top {top_k} checkpoints by in-training rollout success (udit's "
            f"rule), each evaluated over {protocol}{' (the last checkpoint is not scored)' if unscored else ''}; mean "
            "and 95% t interval (clipped to [0, 1]) over training seeds. Beside it, the paper's rule: the top "
            f"{top_k} of the same scored checkpoints by those fresh scores themselves, which both pick and measure "
            "(optimistic). Data: "
            f"[`{csv_path.name}`]({folder.name}/{csv_path.name}).", "",
            f"| cell | top-{top_k} mean | 95% interval | last ckpt mean | paper's rule | seeds | episodes per ckpt | "
            "train min (this CPU) |" + (" paper |" if paper else ""),
            "|---|---:|---|---:|---:|---:|---:|---:|" + ("---:|" if paper else "")]
    for c in cells:
        mean, ci = _mean_ci(c["top"], c["episodes"])
        seeds = str(c["seeds"]) if c["seeds"] >= planned else f"{c['seeds']} of {planned}"
        label = f"{c['cell']} ({c['setting']})" if "setting" in c else c["cell"]
        row = (f"| {label} | {mean} | {ci} | {last_mean(c['last'])} | {statistics.mean(c['own']):.3f} | {seeds} | "
               f"{c['episodes']} | {c['minutes']:.1f} |")
        if paper:
            row += f" {paper[c['cell']]} |" if c["cell"] in paper else " |"
        out.append(row)
    if section.get("paper_note"):
        out += ["", f"Paper: {str(section['paper_note']).strip()}"]
    if tuning:
        out += _tuning_table(tuning, top_k)
    if cells and "perturb" in cells[0]:
        out += ["", *robustness_table(cells, top_k)]
        if (folder / f"{name}_{CONDITIONS}").is_file():
            out += ["", "What each condition looks like (the first frame of the first evaluation seed):", "",
                    f"![{title}: the conditions]({folder.name}/{name}_{CONDITIONS})"]
    by_cell = {c["cell"]: c for c in cells}
    relative = section.get("relative_to")
    if relative is not None:
        out += ["", *_changes_table(cells, str(relative))]
    for kind, rows in (("claims", summary), ("observations", observed)):
        for above, below, margin in section[kind]:
            shown = "" if margin is None else f"{margin:+.3f}"
            refs = [_reference(by_cell, by_cell.get(name), relative) for name in (above, below)]
            paper = [shown] if kind == "claims" else []
            if above not in by_cell or below not in by_cell or None in refs and relative is not None:
                rows.append(_row(title, above, below, *paper, "", "", "not run yet", *([""] if paper else [])))
                continue
            a, b = by_cell[above], by_cell[below]
            diff, low, high, how = _compare(a, b) if relative is None else _relative(a, b, *refs)
            ci = "n/a" if math.isnan(low) else f"[{low:+.3f}, {high:+.3f}]{how}"
            if kind == "claims":
                rows.append(_row(title, above, below, shown, f"{diff:+.3f}", ci, verdict(low, high),
                                 _against_margin(low, high, margin)))
            else:
                rows.append(_row(title, above, below, f"{diff:+.3f}", ci, _reading(low, high)))
    if relative is None and (folder / f"{name}.{EPISODES}").is_file():
        out += ["", *_paired_table(folder / f"{name}.{EPISODES}", by_cell, section)]
    save_plot(folder / f"{name}_cells.png", plot_cells, title, top_k, cells)
    out += ["", f"![{title}: per cell]({folder.name}/{name}_cells.png)"]
    by_step = read_curves(folder / f"{name}.rollouts.csv")
    if tuning:
        by_step = {c["cell"]: by_step[c["setting"]] for c in cells if c["setting"] in by_step}
    if by_step:
        save_plot(folder / f"{name}_curves.png", plot_curves, title, by_step)
        out.append(f"![{title}: in-training rollouts]({folder.name}/{name}_curves.png)")
    return out + [""]


def _reading(low: float, high: float) -> str:
    """An observation's interval in words, as a verdict without a claim to agree with."""
    return {"agrees": "first above", "disagrees": "second above"}.get(verdict(low, high), verdict(low, high))


def _reference(by_cell: dict[str, dict[str, Any]], cell: dict[str, Any] | None,
               relative: Any) -> dict[str, Any] | None:
    """The cell of the same training under the ``relative_to`` condition, where the section has one."""
    if relative is None or cell is None:
        return None
    return next((c for c in by_cell.values() if c.get("training") == cell.get("training")
                 and c.get("perturb") == str(relative)), None)


def _changes_table(cells: list[dict[str, Any]], relative: str) -> list[str]:
    """Each training's change from its own score under ``relative``, per condition, with its interval."""
    out = [f"Each policy against its own score under `{relative}` (change and 95% interval; one seed: Newcombe's "
           "over the episodes):", "", "| training | condition | score | change | 95% interval |",
           "|---|---|---:|---:|---|"]
    by_training = {c["training"]: c for c in cells if c.get("perturb") == relative}
    for c in cells:
        ref = by_training.get(c.get("training"))
        if ref is None or c is ref:
            continue
        diff, low, high, _ = _change(c, ref)
        out.append(f"| {c['training']} | {c['perturb']} | {statistics.mean(c['top']):.3f} | {diff:+.3f} | "
                   f"[{low:+.3f}, {high:+.3f}] |")
    return out


def _row(*fields: str) -> str:
    """A markdown table row; an empty field is one space wide."""
    return "|" + "|".join(f" {f} " if f else " " for f in fields) + "|"


def outcome_tables(path: Path) -> dict[str, tuple[list[int], np.ndarray]]:
    """Per cell of an episodes CSV: its start seeds and its table [training seed, start state] of
    success, each the mean over the checkpoints its run's score counts."""
    sums: dict[str, dict[tuple[int, int], list[int]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["counted"] == "1":
                cell = sums.setdefault(row["cell"], {})
                cell.setdefault((int(row["seed"]), int(row["episode_seed"])), []).append(int(row["success"]))
    tables = {}
    for cell, by_key in sums.items():
        seeds, starts = sorted({k[0] for k in by_key}), sorted({k[1] for k in by_key})
        table = np.full((len(seeds), len(starts)), np.nan)
        for (seed, start), wins in by_key.items():
            table[seeds.index(seed), starts.index(start)] = sum(wins) / len(wins)
        tables[cell] = (starts, table)
    return tables


PAIRED_SNIPPET = """```python
import csv, numpy as np
from udit.study.stats import paired_bootstrap95

# from the page's own folder (docs/ for docs/results.md)
rows = [r for r in csv.DictReader(open("{path}")) if r["counted"] == "1"]

def table(cell):  # [training seed, start state]: success over the checkpoints the run's score counts
    mine = [r for r in rows if r["cell"] == cell]
    seeds, starts = sorted({{r["seed"] for r in mine}}), sorted({{int(r["episode_seed"]) for r in mine}})
    t, n = np.zeros((len(seeds), len(starts))), np.zeros((len(seeds), len(starts)))
    for r in mine:
        i, j = seeds.index(r["seed"]), starts.index(int(r["episode_seed"]))
        t[i, j], n[i, j] = t[i, j] + int(r["success"]), n[i, j] + 1
    return t / n

print(paired_bootstrap95(table("{above}"), table("{below}")))  # difference, low, high
```"""


def _paired_table(path: Path, by_cell: dict[str, dict[str, Any]], section: dict[str, Any]) -> list[str]:
    """The section's orderings paired over their shared start states (from its episodes CSV), beside
    the unpaired intervals over seeds, and the lines that recompute them."""
    tables = outcome_tables(path)
    out = ["Paired over the start states both cells were scored on (every episode of every counted checkpoint: "
           f"[`{path.name}`]({path.parent.name}/{path.name})): the crossed bootstrap resamples training seeds and "
           "start states (`udit.study.stats.paired_bootstrap95`, 10,000 replicates, seed 0), beside the interval "
           "over seeds alone.", "",
           "| above | below | paired difference | paired 95% interval | unpaired 95% interval | start states |",
           "|---|---|---:|---|---|---:|"]
    first = None
    for above, below, _ in [*section["claims"], *section["observations"]]:
        if above not in tables or below not in tables or above not in by_cell or below not in by_cell:
            continue
        (starts_a, a), (starts_b, b) = tables[above], tables[below]
        if starts_a != starts_b or np.isnan(a).any() or np.isnan(b).any():
            out.append(_row(above, below, "", "not paired: other start states", "", ""))
            continue
        diff, low, high = paired_bootstrap95(a, b)
        _, ulow, uhigh, how = _compare(by_cell[above], by_cell[below])
        unpaired = "n/a" if math.isnan(ulow) else f"[{ulow:+.3f}, {uhigh:+.3f}]{how}"
        out.append(_row(above, below, f"{diff:+.3f}", f"[{low:+.3f}, {high:+.3f}]", unpaired, str(len(starts_a))))
        first = first or (above, below)
    if first:
        out += ["", "Each paired row recomputes from the CSV alone (here the first):", "",
                PAIRED_SNIPPET.format(path=f"{path.parent.name}/{path.name}", above=first[0], below=first[1])]
    return out
