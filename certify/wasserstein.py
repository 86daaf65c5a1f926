"""Exact 1-D Wasserstein-1 distance between weighted empirical distributions, and its bootstrap.

W1(P, Q) = ∫ |F_P(z) - F_Q(z)| dz, computed exactly from the merged sorted support:
O((n + m) log(n + m)). With equal sizes and uniform weights it is mean |sort(x) - sort(y)|
(two sorts of n values, no merge). Checked against scipy.stats.wasserstein_distance in tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _weights(w, n: int, name: str) -> np.ndarray:
    if w is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(w, dtype=np.float64).reshape(-1)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError(f"{name} must be {n} finite non-negative weights with a positive sum")
    return w / w.sum()


def w1(x, y, x_weights=None, y_weights=None) -> float:
    """Exact W1 between the empirical distributions of samples x (n,) and y (m,)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if x.size == 0 or y.size == 0:
        raise ValueError("W1 needs at least one sample on each side")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("W1 samples must be finite")
    if x_weights is None and y_weights is None and x.size == y.size:
        return float(np.mean(np.abs(np.sort(x) - np.sort(y))))
    wx = _weights(x_weights, x.size, "x_weights")
    wy = _weights(y_weights, y.size, "y_weights")
    z = np.concatenate([x, y])
    order = np.argsort(z, kind="stable")
    zs = z[order]
    # signed mass: +w for x's atoms, -w for y's; its running sum is F_P - F_Q right of each atom
    mass = np.concatenate([wx, -wy])[order]
    diff = np.cumsum(mass)[:-1]
    return float(np.sum(np.abs(diff) * np.diff(zs)))


@dataclass(frozen=True)
class BootstrapCI:
    estimate: float
    low: float
    high: float
    level: float
    resamples: int


def w1_bootstrap(x, y, resamples: int = 200, level: float = 0.95, seed: int = 0) -> BootstrapCI:
    """Percentile bootstrap interval for W1(P, Q) from resampling x and y independently.

    A statistical statement about sampling variability (approximate, asymptotic); W1 of
    empirical measures is biased upward for small samples and the percentile interval does not
    correct that bias.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    rng = np.random.default_rng(seed)
    est = w1(x, y)
    stats = np.empty(resamples)
    for b in range(resamples):
        stats[b] = w1(x[rng.integers(0, x.size, x.size)], y[rng.integers(0, y.size, y.size)])
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(stats, [a, 1.0 - a])
    return BootstrapCI(est, float(lo), float(hi), level, resamples)
