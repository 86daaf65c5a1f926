"""Exact 1-D Wasserstein-1 distance between weighted empirical distributions (its episode-level
bootstrap upper bound: certify/stats/episode_bootstrap.py).

W1(P, Q) = ∫ |F_P(z) - F_Q(z)| dz, computed exactly from the merged sorted support:
O((n + m) log(n + m)). With equal sizes and uniform weights it is mean |sort(x) - sort(y)|
(two sorts of n values, no merge). Checked against scipy.stats.wasserstein_distance in tests.
"""

from __future__ import annotations

import numpy as np


def checked_sample(v, name: str) -> np.ndarray:
    """A finite, real, 1-D sample as float64; anything else is refused (never flattened)."""
    a = np.asarray(v)
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real numbers, got dtype {a.dtype}")
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sample, got shape {a.shape}")
    a = a.astype(np.float64)
    if a.size == 0:
        raise ValueError("W1 needs at least one sample on each side")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _weights(w, n: int, name: str) -> np.ndarray:
    if w is None:
        return np.full(n, 1.0 / n)
    w = checked_sample(w, name)
    if w.shape != (n,) or np.any(w < 0) or not w.max() > 0:
        raise ValueError(f"{name} must be {n} finite non-negative weights with a positive sum")
    w = w / w.max()  # first to the unit scale, so the sum cannot overflow (weights of 1e308)
    return w / w.sum()


def w1(x, y, x_weights=None, y_weights=None) -> float:
    """Exact W1 between the empirical distributions of samples x (n,) and y (m,).

    Inputs must be finite real 1-D samples (2-D or complex input is refused, not flattened). The
    values are scaled by their largest magnitude before any difference is taken, so differences
    of values near ±1e308 cannot overflow; a distance beyond float64's range raises.
    """
    x, y = checked_sample(x, "x"), checked_sample(y, "y")
    scale = float(max(np.max(np.abs(x)), np.max(np.abs(y))))
    if scale == 0.0:
        return 0.0
    x, y = x / scale, y / scale
    if x_weights is None and y_weights is None and x.size == y.size:
        return _rescale(float(np.mean(np.abs(np.sort(x) - np.sort(y)))), scale)
    wx = _weights(x_weights, x.size, "x_weights")
    wy = _weights(y_weights, y.size, "y_weights")
    return _rescale(_w1_weighted(x, y, wx, wy), scale)


def _rescale(d: float, scale: float) -> float:
    out = d * scale
    if not np.isfinite(out):
        raise OverflowError("W1 exceeds the float64 range")
    return float(out)


def _w1_weighted(x: np.ndarray, y: np.ndarray, wx: np.ndarray, wy: np.ndarray) -> float:
    z = np.concatenate([x, y])
    order = np.argsort(z, kind="stable")
    zs = z[order]
    # signed mass: +w for x's atoms, -w for y's; its running sum is F_P - F_Q right of each atom
    mass = np.concatenate([wx, -wy])[order]
    diff = np.cumsum(mass)[:-1]
    return float(np.sum(np.abs(diff) * np.diff(zs)))
