"""Every interval and test the study reports, in one place.

A cell's score is a mean over training seeds, so its interval is Student's t over those seeds
(:func:`interval95`), and two cells compare by Welch's t interval of the difference of their means
(:func:`welch95`, scipy's ``ttest_ind``). Where a cell has one seed, the only variation left is
between episodes: a success rate's Wilson interval (:func:`wilson95`) and two rates' Newcombe
interval (:func:`newcombe95`, which scipy lacks), which hold nothing of the variation between
trainings.

Where two methods were scored on the same start states (every grid's protocol draws the same seed
blocks for every run), :func:`paired_bootstrap95` pairs them: its interval of the difference keeps both
sources of variation, training seeds and start states, and lets the shared start states cancel.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
from scipy import stats

Z95 = float(stats.norm.ppf(0.975))


def interval95(values: list[float]) -> float:
    """Half-width of the 95% t interval of the mean over ``values`` (NaN for fewer than two)."""
    if len(values) < 2:
        return math.nan
    return float(stats.t.ppf(0.975, len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values)))


def success_interval(mean: float, half: float) -> str:
    """A success rate's 95% interval, clipped to [0, 1]: the t interval over three seeds near the
    ceiling reaches past 1.0, where no success rate can lie."""
    return f"[{max(mean - half, 0.0):.3f}, {min(mean + half, 1.0):.3f}]"


def welch95(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """mean(a) - mean(b) and its 95% Welch t interval (NaN bounds with fewer than two seeds a side)."""
    diff = statistics.mean(a) - statistics.mean(b)
    if len(a) < 2 or len(b) < 2:
        return diff, math.nan, math.nan
    if statistics.variance(a) + statistics.variance(b) == 0:
        return diff, diff, diff  # every seed alike on both sides: scipy would warn of its precision and agree
    interval = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    return diff, float(interval.low), float(interval.high)


def verdict(low: float, high: float) -> str:
    """What an interval of (claimed above - claimed below) says of the claim."""
    if math.isnan(low):
        return "undecided (fewer than 2 seeds)"
    if low > 0:
        return "agrees"
    if high < 0:
        return "disagrees"
    return "undecided"


def wilson95(p: float, n: int) -> tuple[float, float]:
    """The 95% Wilson interval of a success rate ``p`` over ``n`` episodes. Written out rather than
    scipy's ``binomtest(k, n).proportion_ci(method="wilson")``, which it equals for a whole count k
    (a test holds that), because the page also applies it to a mean of top-k checkpoint rates, whose
    count of successes is fractional."""
    centre = (p + Z95 * Z95 / (2 * n)) / (1 + Z95 * Z95 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95 * Z95 / (4 * n * n)) / (1 + Z95 * Z95 / n)
    return centre - half, centre + half


def newcombe95(p1: float, n1: int, p2: float, n2: int) -> tuple[float, float, float]:
    """p1 - p2 and its 95% interval from the two Wilson intervals (Newcombe 1998, method 10): two
    success rates over n1 and n2 episodes, where each side has a single training seed."""
    return mover95((p1, *wilson95(p1, n1)), (p2, *wilson95(p2, n2)))


def mover95(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a - b and its 95% interval from each side's own (estimate, low, high), by recovering the
    variances from those intervals (MOVER, Zou and Donner 2008; Newcombe's method 10 is it on two
    Wilson intervals): also a difference of two differences, such as two policies' drops from their
    own unperturbed scores."""
    (x, lx, ux), (y, ly, uy) = a, b
    diff = x - y
    return diff, diff - math.sqrt((x - lx) ** 2 + (uy - y) ** 2), diff + math.sqrt((ux - x) ** 2 + (y - ly) ** 2)


def paired_bootstrap95(a: np.ndarray, b: np.ndarray, n_boot: int = 10_000,
                       seed: int = 0) -> tuple[float, float, float]:
    """mean(a) - mean(b) and its 95% percentile interval, for two methods whose outcomes are tables
    ``[training seed, start state]`` over the same start states (columns in the same order; the
    methods' training seeds are separate trainings, so their rows need not pair or number alike).

    Seeds and start states are crossed (every training is scored on every start state), so each
    replicate resamples both factors at once, as Owen's pigeonhole bootstrap does for crossed
    designs: each method's training seeds with replacement, and one draw of start states shared by
    both methods, which is the pairing. scipy's ``bootstrap`` resamples one axis of independent
    observations (with ``paired=True``, one shared axis), so it holds either level but not both; with
    one seed a side this equals its paired percentile interval of the per-start-state differences (a
    test holds that). Fixed ``seed``: the page's numbers recompute exactly."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or a.shape[1] == 0:
        raise ValueError(f"outcome tables of shapes {a.shape} and {b.shape}: expected [seeds, start states] "
                         "over the same start states")
    rng = np.random.default_rng(seed)
    n_states = a.shape[1]

    def counts(n: int) -> np.ndarray:  # [n_boot, n]: how often each row (or column) is drawn
        draws = rng.integers(0, n, size=(n_boot, n))
        return np.stack([np.bincount(row, minlength=n) for row in draws])

    states = counts(n_states)
    means = [np.einsum("rs,se,re->r", counts(len(t)), t, states) / (len(t) * n_states) for t in (a, b)]
    low, high = np.percentile(means[0] - means[1], [2.5, 97.5])
    return float(a.mean() - b.mean()), float(low), float(high)
