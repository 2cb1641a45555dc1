"""The study's page, docs/results.md: made from committed CSVs alone, the same bytes every time, and
each of the paper's orderings decided by its interval (agrees, disagrees or cannot decide)."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from udit.errors import UditError
from udit.study.publish import publish
from udit.study.stats import verdict, welch95

ROOT = Path(__file__).resolve().parents[1]


def write_grid_csv(folder: Path, name: str, scores: dict[str, list[float]], minutes: float = 2.0,
                   tuning: dict[str, tuple[str, str]] | None = None, last: bool = True) -> None:
    """A results CSV as udit grid report writes it: per cell and seed, three best checkpoints scoring
    ``score`` and a last one scoring score - 0.1 (none for ``last`` False: a protocol with
    ``last: false``); and the in-training rollouts beside it. ``tuning``: a tuned grid's cell ->
    (method, picked | not picked)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{name}.csv", "w", newline="") as f, open(folder / f"{name}.rollouts.csv", "w",
                                                                   newline="") as r:
        rows, curve = csv.writer(f), csv.writer(r)
        rows.writerow(["grid", "cell", "variant", "seed", "checkpoint", "kind", "step", "success", "block_successes",
                       "episodes", "train_minutes", *(["method", "tuning", "tuning_seed"] if tuning else [])])
        curve.writerow(["grid", "cell", "seed", "step", "success", "episodes"])
        for cell, per_seed in scores.items():
            for seed, score in enumerate(per_seed):
                tail = [*tuning[cell], 0] if tuning else []
                for i in range(3):
                    rows.writerow([name, cell, cell, seed, f"best-epoch{i:04d}-step{i:06d}-success0.{9 - i}0.ckpt",
                                   "best", 100 * i, f"{score:.4f}", f"{score:.4f}", 50, f"{minutes:.2f}", *tail])
                    curve.writerow([name, cell, seed, 100 * i, f"{score:.4f}", 10])
                if last:
                    rows.writerow([name, cell, cell, seed, "last.ckpt", "last", 300, f"{score - 0.1:.4f}",
                                   f"{score - 0.1:.4f}", 50, f"{minutes:.2f}", *tail])


def study(tmp_path: Path) -> Path:
    folder = tmp_path / "results"
    write_grid_csv(folder, "backbones", {"udit": [0.8, 0.82, 0.78], "dit": [0.5, 0.55, 0.45],
                                         "unet": [0.7, 0.9, 0.5], "act": [0.9, 0.92, 0.88]})
    (folder / "study.yaml").write_text(yaml.safe_dump({
        "title": "A study", "intro": "Made from CSVs.",
        "sections": [{"grid": "backbones", "title": "Backbones", "paper": {"udit": 0.74, "dit": 0.56},
                      "paper_note": "real robot, mean of 4 tasks",
                      "claims": [["udit", "dit", 0.4], ["udit", "unet", 0.05], ["udit", "act"], ["udit", "dp_t"]],
                      "observations": [["act", "unet"], ["dit", "unet"]]},
                     {"grid": "ablations", "title": "Ablations"}]}))
    return tmp_path / "results.md"


def test_the_page_is_made_from_the_csvs_alone_and_the_same_csvs_give_the_same_bytes(tmp_path: Path) -> None:
    page = publish(study(tmp_path))
    folder = tmp_path / "results"
    first = {p.name: p.read_bytes() for p in [page, *sorted(folder.glob("*.png"))]}
    assert sorted(first) == ["backbones_cells.png", "backbones_curves.png", "results.md"]
    for p in [page, *folder.glob("*.png")]:
        p.unlink()
    publish(page)
    assert {p.name: p.read_bytes() for p in [page, *sorted(folder.glob("*.png"))]} == first

    text = page.read_text()
    # udit: the top-3 mean of 0.80, 0.82, 0.78; its t interval over the 3 seeds; the last checkpoint 0.1 lower.
    assert "| udit | 0.800 | [0.750, 0.850] | 0.700 | 0.800 | 3 | 50 | 2.0 | 0.74 |" in text
    # unet's t interval reaches 1.197: a success rate's is clipped at 1.0.
    assert "| unet | 0.700 | [0.203, 1.000] | 0.600 | 0.700 | 3 | 50 | 2.0 | |" in text
    assert "Paper: real robot, mean of 4 tasks" in text
    assert "## Ablations" in text and "Not run yet" in text


def test_each_ordering_of_the_paper_is_decided_by_its_interval(tmp_path: Path) -> None:
    text = publish(study(tmp_path)).read_text()
    claims, observations = text.split("## The paper's claims, here")[1].split("## Other orderings read here")
    # udit - dit +0.30 [+0.19, +0.41]: agrees, and holds the paper's margin of 0.4 (a smaller effect too)
    assert "| Backbones | udit | dit | +0.400 | +0.300 | [+0.193, +0.407] | agrees | holds it |" in claims
    assert claims.count("| agrees |") == 1
    assert "| Backbones | udit | unet | +0.050 | +0.100 |" in claims and "| undecided | holds it |" in claims
    assert "| Backbones | udit | act | | -0.100 |" in claims and "| disagrees | |" in claims
    assert "| Backbones | udit | dp_t | | | | not run yet | |" in claims
    # Orderings the paper does not claim are read apart, with no verdict on the paper
    assert "| Backbones | act | unet | +0.200 |" in observations and "| dit | unet | -0.200 |" in observations
    assert "agrees" not in observations and "| undecided |" in observations  # act - unet +0.2, [-0.29, +0.69]


def test_an_interval_below_the_papers_margin_rules_the_papers_effect_out(tmp_path: Path) -> None:
    """Undecided is not the whole reading: an interval that holds zero but ends below the paper's
    margin still excludes an effect of the paper's size."""
    folder = tmp_path / "results"
    write_grid_csv(folder, "backbones", {"udit": [0.78, 0.80, 0.76], "dit": [0.80, 0.81, 0.79]})
    (folder / "study.yaml").write_text(yaml.safe_dump({"sections": [
        {"grid": "backbones", "title": "B", "claims": [["udit", "dit", 0.06]]}]}))
    text = publish(tmp_path / "results.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| B | udit | dit |"))
    assert "| undecided | rules it out: below the paper's +0.060 |" in row
    with_margin = yaml.safe_dump({"sections": [{"grid": "backbones", "claims": [["udit", "dit", "big"]]}]})
    (folder / "study.yaml").write_text(with_margin)
    with pytest.raises(UditError, match=r"study.yaml: sections\[0\].claims\[0\] must be \[above, below\] or "
                                        r"\[above, below, margin\], got \['udit', 'dit', 'big'\]"):
        publish(tmp_path / "results.md")


def test_a_robustness_claim_compares_each_policys_drop_from_its_own_normal_score(tmp_path: Path) -> None:
    """A policy that starts higher keeps a higher score under a perturbation without being more
    robust: with relative_to, the claim reads each policy's change from its own unperturbed score."""
    folder = tmp_path / "results"
    write_grid_csv(folder, "robust", {"udit-normal": [0.70], "udit-dark": [0.28], "unet-normal": [0.42],
                                      "unet-dark": [0.18]})
    rows = list(csv.DictReader((folder / "robust.csv").open()))
    for row in rows:
        row["training"], row["perturb"] = row["cell"].split("-")
        row["condition"] = "" if row["perturb"] == "normal" else "light=0.12"
    with open(folder / "robust.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (folder / "study.yaml").write_text(yaml.safe_dump({"sections": [
        {"grid": "robust", "title": "R", "seeds": 1, "relative_to": "normal",
         "claims": [["udit-dark", "unet-dark", 0.1]]}]}))
    text = publish(tmp_path / "results.md").read_text()
    # U-DiT 0.28 against DP-U 0.18 in the dark, but it fell 0.42 from its own 0.70, DP-U 0.24 from 0.42
    assert "| udit | dark | 0.280 | -0.420 |" in text and "| unet | dark | 0.180 | -0.240 |" in text
    row = next(line for line in text.splitlines() if line.startswith("| R | udit-dark | unet-dark |"))
    assert "| +0.100 | -0.180 | [" in row and "(changes from normal; one seed: over the episodes)" in row
    assert "| undecided |" in row or "| disagrees |" in row


def test_the_welch_interval_of_a_difference() -> None:
    diff, low, high = welch95([0.8, 0.82, 0.78], [0.5, 0.55, 0.45])
    # variances 0.0004 and 0.0025 over 3 seeds: se = sqrt((0.0004 + 0.0025) / 3) = 0.0311, Welch dof 2.62, t 3.46
    assert diff == pytest.approx(0.3) and (high - low) / 2 == pytest.approx(0.1076, abs=2e-3)
    assert welch95([0.5, 0.5], [0.4, 0.4]) == (pytest.approx(0.1), pytest.approx(0.1), pytest.approx(0.1))
    assert verdict(0.01, 0.2) == "agrees" and verdict(-0.2, -0.01) == "disagrees" and verdict(-0.1, 0.1) == "undecided"
    assert verdict(*welch95([0.5], [0.4])[1:]) == "undecided (fewer than 2 seeds)"


@pytest.mark.parametrize("k, n", [(0, 50), (1, 10), (28, 50), (56, 70), (50, 50)])
def test_the_wilson_interval_is_scipys_for_a_whole_count(k: int, n: int) -> None:
    """Written out because a top-k mean's count is fractional; for a whole count it is scipy's own."""
    from scipy import stats

    from udit.study.stats import wilson95

    ci = stats.binomtest(k, n).proportion_ci(method="wilson")
    assert wilson95(k / n, n) == (pytest.approx(ci.low, abs=1e-12), pytest.approx(ci.high, abs=1e-12))


def test_the_paired_bootstrap_with_one_seed_a_side_is_scipys_paired_interval() -> None:
    """With one training each, only the start states vary: the crossed bootstrap is scipy's paired one."""
    import numpy as np
    from scipy import stats

    from udit.study.stats import paired_bootstrap95

    rng = np.random.default_rng(1)
    a, b = (rng.random((1, 50)) < 0.6).astype(float), (rng.random((1, 50)) < 0.4).astype(float)
    ci = stats.bootstrap((a[0], b[0]), lambda x, y, axis=-1: x.mean(axis) - y.mean(axis), paired=True,
                         vectorized=True, method="percentile", n_resamples=10_000, random_state=0).confidence_interval
    diff, low, high = paired_bootstrap95(a, b)
    assert diff == pytest.approx(a.mean() - b.mean())
    assert (low, high) == (pytest.approx(ci.low, abs=0.03), pytest.approx(ci.high, abs=0.03))
    assert paired_bootstrap95(a, b) == (diff, low, high)  # seeded: the page recomputes exactly


def test_the_paired_bootstrap_cancels_shared_start_states_and_keeps_the_variation_between_trainings() -> None:
    """Start states that are hard for every method cancel in a paired difference (a narrower interval
    than scoring the methods on separate draws would give), while seeds that disagree widen it."""
    import numpy as np

    from udit.study.stats import paired_bootstrap95

    rng = np.random.default_rng(0)
    easy = rng.random(50) < 0.5  # a start state either method solves, or neither does
    a = np.tile(easy, (5, 1)).astype(float)
    b = a.copy()
    b[:, np.flatnonzero(easy)[:5]] = 0  # b fails 5 of the easy states: a is 0.1 better, on every seed
    diff, low, high = paired_bootstrap95(a, b)
    assert diff == pytest.approx(0.1) and 0 < low < 0.1 < high
    unpaired = paired_bootstrap95(a, b[:, rng.permutation(50)])  # the pairing broken
    assert high - low < 0.6 * (unpaired[2] - unpaired[1])
    noisy = a.copy()
    noisy[:2] = 0  # two of a's trainings learned nothing: the seeds now vary
    assert paired_bootstrap95(noisy, b)[2] - paired_bootstrap95(noisy, b)[1] > 2 * (high - low)
    with pytest.raises(ValueError, match="same start states"):
        paired_bootstrap95(a, b[:, :40])


def test_two_one_seed_cells_are_ordered_by_the_interval_of_their_episodes(tmp_path: Path) -> None:
    """A study run at one training seed (the robustness grid) still decides what its episodes can:
    the difference of two success rates by Newcombe's interval, said to be over episodes only."""
    from udit.study.stats import newcombe95

    # Newcombe (1998), Table II, example (a): 56/70 against 48/80, method 10: [0.0524, 0.3339]
    diff, low, high = newcombe95(56 / 70, 70, 48 / 80, 80)
    assert (diff, low, high) == (pytest.approx(0.2), pytest.approx(0.0524, abs=1e-4), pytest.approx(0.3339, abs=1e-4))
    write_grid_csv(tmp_path / "results", "robust", {"udit": [0.7], "unet": [0.3], "dit": [0.6]})
    (tmp_path / "results" / "study.yaml").write_text(yaml.safe_dump({"sections": [
        {"grid": "robust", "title": "R", "seeds": 1, "claims": [["udit", "unet"], ["udit", "dit"]]}]}))
    text = publish(tmp_path / "results.md").read_text()
    # 35/50 against 15/50 is decided; 35/50 against 30/50 is not
    assert "| R | udit | unet | | +0.400 | [+0.206, +0.554] (one seed each: over the episodes) | agrees |" in text
    assert "| R | udit | dit | | +0.100 | [-0.085, +0.276] (one seed each: over the episodes) | undecided |" in text


def test_a_one_seed_cell_shows_the_wilson_interval_over_its_episodes(tmp_path: Path) -> None:
    write_grid_csv(tmp_path / "results", "pilot", {"lift": [0.84]})
    (tmp_path / "results" / "study.yaml").write_text(yaml.safe_dump({"sections": [{"grid": "pilot", "seeds": 1}]}))
    text = publish(tmp_path / "results.md").read_text()
    # 42 of 50: Wilson's 95% interval is [0.715, 0.917] (a normal approximation would reach 0.942)
    assert "| lift | 0.840 | [0.715, 0.917] (one seed: over its 50 episodes) | 0.740 | 0.840 | 1 | 50 | 2.0 |" in text


def test_a_grid_that_scored_no_last_checkpoint_says_so_instead_of_a_number(tmp_path: Path) -> None:
    write_grid_csv(tmp_path / "results", "pilot", {"lift": [0.84]}, last=False)
    (tmp_path / "results" / "study.yaml").write_text(yaml.safe_dump({"sections": [{"grid": "pilot", "seeds": 1}]}))
    text = publish(tmp_path / "results.md").read_text()
    assert "each evaluated over 1 block(s) of 50 episodes per checkpoint (the last checkpoint is not scored);" in text
    assert "| lift | 0.840 | [0.715, 0.917] (one seed: over its 50 episodes) | n/a | 0.840 | 1 | 50 | 2.0 |" in text


def test_a_tuned_grid_shows_each_method_at_its_pick_and_every_setting_at_the_tuning_seed(tmp_path: Path) -> None:
    scores = {"udit-lr1": [0.7], "udit-lr2": [0.8, 0.82, 0.78], "dit-lr1": [0.5, 0.55, 0.45], "dit-lr2": [0.5]}
    tuning = {"udit-lr1": ("udit", "not picked"), "udit-lr2": ("udit", "picked"), "dit-lr1": ("dit", "picked"),
              "dit-lr2": ("dit", "not picked")}
    write_grid_csv(tmp_path / "results", "backbones", scores, tuning=tuning)
    (tmp_path / "results" / "study.yaml").write_text(yaml.safe_dump({"sections": [
        {"grid": "backbones", "title": "Backbones", "paper": {"udit": 0.74}, "claims": [["udit", "dit"]]}]}))
    text = publish(tmp_path / "results.md").read_text()
    assert "| udit (udit-lr2) | 0.800 | [0.750, 0.850] | 0.700 | 0.800 | 3 | 50 | 2.0 | 0.74 |" in text
    assert "| dit (dit-lr1) | 0.500 |" in text and "| udit-lr1 |" not in text.split("Tuning:")[0]
    assert "| Backbones | udit | dit | | +0.300 |" in text  # the paper's claims name methods
    assert "| udit | udit-lr1 | 0.700 | 0.600 | 2.0 | |" in text
    assert "| udit | udit-lr2 | 0.800 | 0.700 | 2.0 | picked |" in text
    assert "| dit | dit-lr2 | 0.500 | 0.400 | 2.0 | |" in text


def a_grid(cells: list[str], seeds: int = 3, tune: bool = False):
    from udit.study.grid import Grid, Run, Tune

    runs = [Run(c, {"backbone": c.split("-")[0], "lr": c.split("-")[-1]}, s, Path(), []) for c in cells
            for s in range(seeds)]
    return Grid("backbones", Path("grid.yaml"), Path("runs"), runs, tune=Tune(("lr",), 0) if tune else None)


def as_report(folder: Path) -> Path:
    """A CSV pair written by write_grid_csv, renamed as udit grid report names its own."""
    (folder / "backbones.csv").rename(folder / "results.csv")
    (folder / "backbones.rollouts.csv").rename(folder / "rollouts.csv")
    return folder


def test_publishing_on_another_machine_keeps_the_committed_runs_it_does_not_have(tmp_path: Path) -> None:
    """Run folders do not travel between machines; the committed CSVs are the record, so publishing
    a report made elsewhere adds to them and never drops a finished run of the grid."""
    from udit.study.publish import copy_results

    write_grid_csv(tmp_path / "results", "backbones", {"udit": [0.8, 0.82], "dit": [0.5], "gone": [0.3]})
    write_grid_csv(tmp_path / "report", "backbones", {"udit": [0.1, 0.6], "act": [0.9]})  # this machine's
    report = as_report(tmp_path / "report")
    grid = a_grid(["udit", "dit", "act"])
    # the report's udit/seed0 replaces the committed one (the same run, scored again); "gone" left the grid
    assert copy_results(report, grid, tmp_path / "results.md") == (["dit/seed0"], ["gone/seed0"])
    rows = list(csv.DictReader((tmp_path / "results" / "backbones.csv").open()))
    assert [(r["cell"], r["seed"], r["success"]) for r in rows if r["kind"] == "last"] == [
        ("udit", "0", "0.0000"), ("udit", "1", "0.5000"), ("act", "0", "0.8000"), ("dit", "0", "0.4000")]
    curves = list(csv.DictReader((tmp_path / "results" / "backbones.rollouts.csv").open()))
    assert sorted({(r["cell"], r["seed"]) for r in curves}) == [("act", "0"), ("dit", "0"), ("udit", "0"),
                                                                ("udit", "1")]
    before = (tmp_path / "results" / "backbones.csv").read_bytes()
    assert copy_results(report, grid, tmp_path / "results.md") == (["dit/seed0"], [])
    assert (tmp_path / "results" / "backbones.csv").read_bytes() == before  # publishing again changes nothing

    write_grid_csv(tmp_path / "other", "backbones", {"udit": [0.5]})
    with open(tmp_path / "other" / "backbones.csv") as f:  # scored under 100 episodes a checkpoint
        text = f.read().replace(",50,", ",100,")
    (tmp_path / "other" / "backbones.csv").write_text(text)
    assert copy_results(as_report(tmp_path / "other"), grid, tmp_path / "results.md") == (
        [], ["udit/seed1", "act/seed0", "dit/seed0"])


def test_merged_tuning_runs_are_picked_over_every_row(tmp_path: Path) -> None:
    """One machine scored udit's fast setting, another its slow one: neither could pick; the merge can."""
    from udit.study.publish import copy_results

    grid = a_grid(["udit-fast", "udit-slow"], tune=True)
    undecided = {"udit-fast": ("udit", "undecided"), "udit-slow": ("udit", "undecided")}
    write_grid_csv(tmp_path / "results", "backbones", {"udit-fast": [0.6]}, tuning=undecided)
    write_grid_csv(tmp_path / "report", "backbones", {"udit-slow": [0.7]}, tuning=undecided)
    copy_results(as_report(tmp_path / "report"), grid, tmp_path / "results.md")
    rows = list(csv.DictReader((tmp_path / "results" / "backbones.csv").open()))
    assert {(r["cell"], r["tuning"]) for r in rows} == {("udit-slow", "picked"), ("udit-fast", "not picked")}


def test_a_page_without_its_layout_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(UditError, match=r"results/study\.yaml: no such file"):
        publish(tmp_path / "results.md")


def test_report_publish_without_a_grid_rewrites_the_page(tmp_path: Path, udit_here: Callable) -> None:
    page = study(tmp_path)
    done = udit_here("grid", "report", "--publish", str(page), cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == f"wrote {page}" and page.is_file()
    refused = udit_here("grid", "report", cwd=tmp_path)
    assert refused.returncode == 2 and refused.stderr.startswith(
        "udit grid report: error: name a grid file, or --publish PAGE to rewrite a results page from its CSVs")


def test_the_published_page_is_what_its_committed_csvs_make(tmp_path: Path) -> None:
    """docs/results.md, as committed, is byte for byte what `udit grid report --publish` makes of docs/results/."""
    import shutil

    docs = ROOT / "docs"
    # The plots are made from the CSVs; a perturb grid's picture of its conditions is rendered from
    # its scenes by the report, and copied beside them like a CSV.
    plots = shutil.ignore_patterns("*_cells.png", "*_curves.png")
    shutil.copytree(docs / "results", tmp_path / "results", ignore=plots)
    publish(tmp_path / "results.md")
    made = {p.relative_to(tmp_path): p.read_bytes()
            for p in [tmp_path / "results.md", *(tmp_path / "results").glob("*.png")]}
    committed = {p.relative_to(docs): p.read_bytes() for p in [docs / "results.md", *(docs / "results").glob("*.png")]}
    assert sorted(made) == sorted(committed)
    assert made == committed


def write_perturb_csv(folder: Path, rows: list[tuple[str, str, int, float]], name: str = "robustness") -> None:
    """A perturb grid's results CSV (training, condition value, seed, score) and its rollouts, as the
    report writes them: one training's rollouts once, under the training's name."""
    folder.mkdir(parents=True, exist_ok=True)
    spelled = {"normal": "", "dark": "lighting=dark"}
    with open(folder / f"{name}.csv", "w", newline="") as f, open(folder / f"{name}.rollouts.csv", "w",
                                                                   newline="") as r:
        out, curve = csv.writer(f), csv.writer(r)
        out.writerow(["grid", "cell", "backbone", "perturb", "seed", "checkpoint", "kind", "step", "success",
                      "block_successes", "episodes", "train_minutes", "training", "condition"])
        curve.writerow(["grid", "cell", "seed", "step", "success", "episodes"])
        for training, condition, seed, score in rows:
            out.writerow([name, f"{training}-{condition}", training, condition, seed, "last.ckpt", "last", 300,
                          score, score, 50, 1.0, training, spelled[condition]])
        for training, seed in dict.fromkeys((t, s) for t, _, s, _ in rows):
            curve.writerow([name, training, seed, 300, 0.5, 10])


def test_publishing_a_perturb_grid_keeps_other_machines_trainings_and_drops_changed_conditions(tmp_path: Path) -> None:
    from udit.study.grid import Grid, Run
    from udit.study.publish import copy_results

    runs = [Run(f"{t}-{c}", {"backbone": t, "perturb": c}, s, Path(t) / f"seed{s}", [],
                ("lighting=dark",) if c == "dark" else (), t) for t in ("udit", "unet") for c in ("normal", "dark")
            for s in (0, 1)]
    grid = Grid("robustness", Path("grid.yaml"), Path("runs"), runs)
    # Committed from another machine: seed 1 of both trainings, udit's dark row under an older condition.
    write_perturb_csv(tmp_path / "results", [("udit", "normal", 1, 0.9), ("udit", "dark", 1, 0.4),
                                             ("unet", "normal", 1, 0.8), ("unet", "dark", 1, 0.2)])
    committed = tmp_path / "results" / "robustness.csv"
    committed.write_text(committed.read_text().replace("udit-dark,udit,dark,1,last.ckpt,last,300,0.4,0.4,50,1.0,udit,"
                                                       "lighting=dark", "udit-dark,udit,dark,1,last.ckpt,last,300,"
                                                       "0.4,0.4,50,1.0,udit,lighting=0.05"))
    write_perturb_csv(tmp_path / "report", [("udit", "normal", 0, 0.7), ("udit", "dark", 0, 0.3)])
    (tmp_path / "report" / "robustness.csv").rename(tmp_path / "report" / "results.csv")
    (tmp_path / "report" / "robustness.rollouts.csv").rename(tmp_path / "report" / "rollouts.csv")
    kept, dropped = copy_results(tmp_path / "report", grid, tmp_path / "results.md")
    assert kept == ["udit-normal/seed1", "unet-normal/seed1", "unet-dark/seed1"] and dropped == ["udit-dark/seed1"]
    curves = list(csv.DictReader((tmp_path / "results" / "robustness.rollouts.csv").open()))
    assert [(r["cell"], r["seed"]) for r in curves] == [("udit", "0"), ("udit", "1"), ("unet", "1")]


def test_a_grid_with_its_episodes_is_paired_over_shared_start_states_and_the_page_says_how_to_recompute_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    """Where the episodes CSV is committed, each ordering gets its paired interval beside the unpaired
    one, and the page's own lines recompute the paired numbers from the CSV alone."""
    import random
    import re

    folder = tmp_path / "results"
    write_grid_csv(folder, "paired", {"udit": [0.60, 0.62, 0.58], "dit": [0.50, 0.52, 0.48]})
    rng = random.Random(0)
    hard = {200000 + i for i in range(50) if rng.random() < 0.4}  # start states no method solves
    with open(folder / "paired.episodes.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["grid", "cell", "seed", "checkpoint", "kind", "step", "episode_seed", "success", "length",
                         "counted"])
        for cell, p in (("udit", 0.95), ("dit", 0.8)):
            for seed in range(3):
                for i in range(3):
                    for start in range(200000, 200050):
                        win = start not in hard and rng.random() < p
                        writer.writerow(["paired", cell, seed, f"best-{i}.ckpt", "best", 100 * i, start, int(win),
                                         90, 1])
                for start in range(200000, 200050):  # the last checkpoint is scored but not counted
                    writer.writerow(["paired", cell, seed, "last.ckpt", "last", 300, start, 1, 90, 0])
    (folder / "study.yaml").write_text(yaml.safe_dump({"sections": [
        {"grid": "paired", "title": "P", "claims": [["udit", "dit", 0.1]]}]}))
    text = publish(tmp_path / "results.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| udit | dit | +"))
    diff, low, high = (float(x) for x in re.findall(r"[+-]\d\.\d{3}", row)[:3])
    assert low < diff < high and row.endswith("| 50 |")
    snippet = text.split("```python\n")[1].split("```")[0]
    monkeypatch.chdir(tmp_path)
    exec(compile(snippet, "page", "exec"), {})
    printed = [float(x) for x in capsys.readouterr().out.strip("()\n").split(",")]
    assert [round(x, 3) for x in printed] == [diff, low, high]
