"""Does a signal measured without a simulator predict rollout success? Rank correlations over a run's checkpoints.

A fit records its sampled-action errors (``val_action.jsonl``, with ``val/loss`` beside them) and its
rollouts (``rollouts.jsonl``) in the run directory. Each measurement is paired with the next rollout
(the first at its step or later, unless another measurement comes first), and the Spearman rank
correlation between the signal and that rollout's success is taken over the pairs of one or more
runs (a method's seeds). A useful error signal correlates negatively: less error, more success.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from scipy import stats

from udit.training.runs import VAL_ACTION, read_rollouts


def paired(run_dir: Path) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(measurement, the next rollout's record) of one run, oldest first."""
    measured = sorted(read_rollouts(run_dir, VAL_ACTION), key=lambda r: r["step"])
    rollouts = sorted(read_rollouts(run_dir), key=lambda r: r["step"])
    pairs = []
    for i, m in enumerate(measured):
        until = measured[i + 1]["step"] if i + 1 < len(measured) else math.inf
        nxt = next((r for r in rollouts if m["step"] <= r["step"]), None)
        if nxt is not None and nxt["step"] < until:  # else the later measurement is the nearer one
            pairs.append((m, nxt))
    return pairs


def success_correlation(run_dirs: list[Path], signals: tuple[str, ...] = ("val_action/min_mse", "val_action/mse",
                                                                          "val_loss")) -> dict[str, Any]:
    """Spearman's rho between each signal and the next rollout's success over the runs' pairs: ``{"n":
    pairs, signal: rho}``; a rho is None with fewer than 3 pairs or a constant side."""
    return correlation([p for run in run_dirs for p in paired(Path(run))], signals)


def correlation(pairs: list[tuple[dict[str, Any], dict[str, Any]]], signals: tuple[str, ...]) -> dict[str, Any]:
    """:func:`success_correlation` of pairs already made (:func:`paired`)."""
    out: dict[str, Any] = {"n": len(pairs)}
    for signal in signals:
        kept = [(m[signal], r["success_rate"]) for m, r in pairs if m.get(signal) is not None]
        values, success = zip(*kept) if kept else ((), ())
        constant = len(set(values)) < 2 or len(set(success)) < 2
        out[signal] = None if len(kept) < 3 or constant else float(stats.spearmanr(values, success).statistic)
    return out
