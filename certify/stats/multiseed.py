"""Aggregate statistics over training seeds (Agarwal et al., "Deep RL at the Edge of the
Statistical Precipice", NeurIPS 2021, the `rliable` library's definitions).

A method's results are a score matrix (runs, tasks): one row per training seed, one column per
evaluation condition (a task: attack × density, say), each entry a run's mean over its episodes.
- `iqm(scores)`: the interquartile mean, the mean of the middle 50% of all runs × tasks entries
  (scipy.stats.trim_mean with 25% cut at each end). O(n log n).
- `stratified_bootstrap_ci(scores, statistic)`: resample the runs with replacement within each task
  (strata), recompute the statistic, take the percentile interval. O(reps · n).
- `probability_of_improvement(x, y)`: P(X > Y) averaged over tasks, X a run of method x and Y one
  of method y on the same task, ties counting 1/2 (the Mann-Whitney U statistic / (n m)).
Guarantee: the bootstrap intervals are percentile-bootstrap estimates (approximate coverage, no
finite-sample guarantee); with 5 seeds they are wide, and are reported so.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import stats


def _matrix(scores) -> np.ndarray:
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim == 1:
        s = s[:, None]
    if s.ndim != 2 or s.shape[0] < 1 or s.shape[1] < 1 or not np.isfinite(s).all():
        raise ValueError(f"scores must be a finite (runs, tasks) matrix, got shape {s.shape}")
    return s


def iqm(scores) -> float:
    """Interquartile mean of every entry of the (runs, tasks) matrix."""
    return float(stats.trim_mean(_matrix(scores), proportiontocut=0.25, axis=None))


def mean(scores) -> float:
    return float(_matrix(scores).mean())


def median(scores) -> float:
    """The median over tasks of each task's mean over runs (rliable's aggregate median)."""
    return float(np.median(_matrix(scores).mean(axis=0)))


def stratified_bootstrap_ci(scores, statistic: Callable[[np.ndarray], float] = iqm, reps: int = 2_000,
                            confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:  # fmt: skip
    """(point, low, high): the statistic and its percentile interval from `reps` resamples of
    the runs within each task."""
    s = _matrix(scores)
    rng = np.random.default_rng(seed)
    n, m = s.shape
    cols = np.arange(m)[None, :]
    boot = np.empty(reps)
    for b in range(reps):
        boot[b] = statistic(s[rng.integers(0, n, (n, m)), cols])
    a = (1 - confidence) / 2
    lo, hi = np.quantile(boot, [a, 1 - a])
    return float(statistic(s)), float(lo), float(hi)


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + P(X = Y)/2 averaged over tasks; x (n, tasks) and y (m, tasks) on the same tasks."""
    x, y = _matrix(x), _matrix(y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y need the same tasks, got {x.shape[1]} and {y.shape[1]}")
    per_task = [((x[:, j, None] > y[None, :, j]).mean() + 0.5 * (x[:, j, None] == y[None, :, j]).mean())
                for j in range(x.shape[1])]  # fmt: skip
    return float(np.mean(per_task))


def poi_ci(x, y, reps: int = 2_000, confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """probability_of_improvement with a stratified-bootstrap percentile interval (runs of x and
    of y resampled independently within each task)."""
    x, y = _matrix(x), _matrix(y)
    rng = np.random.default_rng(seed)
    cols = np.arange(x.shape[1])[None, :]
    boot = np.empty(reps)
    for b in range(reps):
        xb = x[rng.integers(0, x.shape[0], x.shape), cols]
        yb = y[rng.integers(0, y.shape[0], y.shape), cols]
        boot[b] = probability_of_improvement(xb, yb)
    a = (1 - confidence) / 2
    lo, hi = np.quantile(boot, [a, 1 - a])
    return probability_of_improvement(x, y), float(lo), float(hi)
