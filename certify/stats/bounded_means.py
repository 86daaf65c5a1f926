"""Finite-sample confidence bounds for the mean of a bounded random variable, from iid samples.

All bounds are one-sided, hold with probability >= 1 - delta for every distribution with the
stated support (distribution-free), and need the support only on the side they bound:
- `betting_lower_bound(x, lo, delta)`: X >= lo. The predictable plug-in betting bound of
  Waudby-Smith & Ramdas (JRSS-B 2023, "Estimating means of bounded random variables by
  betting"), one-sided. For a candidate mean m the capital K_t(m) = Π_{i<=t} (1 + λ_i(m)(X_i - m))
  with λ_i(m) = min(λ̃_i, c/(m - lo)), λ̃_i >= 0 computed from X_1..X_{i-1} only, is a
  non-negative supermartingale whenever E X <= m; by Ville's inequality P(sup_t K_t(m) >= 1/δ)
  <= δ, so {m : sup_t K_t(m) < 1/δ} covers E X. K_t(m) is non-increasing in m (each factor is,
  with and without the cap), so the set is an interval [m*, ∞) and the bound returned is a value
  known to be rejected (<= m*): conservative by at most the search tolerance. Adapts to the
  variance: about σ·sqrt(2 log(1/δ)/n) when the cap does not bind.
- `empirical_bernstein_lower_bound(x, lo, hi, delta)`: lo <= X <= hi. Maurer & Pontil (COLT
  2009, Theorem 4): mean - sqrt(2 V log(2/δ)/n) - 7 (hi - lo) log(2/δ) / (3(n - 1)).
- `hoeffding_lower_bound(x, lo, hi, delta)`: mean - (hi - lo) sqrt(log(1/δ)/(2n)).
The upper bounds are the lower bounds of -X.

No distribution-free bound can be narrower than about (mean - lo)·log(1/δ)/n: a mass of
log(1/δ)/n at lo goes unseen in n samples with probability about δ. With a loose support (the
sound return range) that term, not the variance, sets the width unless n is large.
Cost: O(n) per candidate mean; the search evaluates 64 candidates per round, 5 rounds.
"""

from __future__ import annotations

import math

import numpy as np

BET_CAP = 0.9  # c in λ <= c/(m - lo): each factor stays >= 1 - c > 0 (WSR use 1/2 or 3/4; far from lo, as returns are, a larger c comes closer to the (m - lo)·log(1/δ)/n floor)
_GRID, _ROUNDS = 64, 5


def _check(x, delta: float) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or a.size < 2:
        raise ValueError("need a 1-D sample of at least 2 values")
    if not np.all(np.isfinite(a)):
        raise ValueError("samples must be finite")
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must be in (0, 1), got {delta!r}")
    return a


def _bets(y: np.ndarray, delta: float, scale: float) -> np.ndarray:
    """λ̃_i from y_1..y_{i-1} only (predictable): sqrt(2 log(1/δ) / (n σ̂²_{i-1})), σ̂² a running
    variance around a running mean, started at the prior (scale/2)² (the WSR fixed-n tuning)."""
    n = y.size
    csum = np.concatenate([[0.0], np.cumsum(y)])
    counts = np.arange(n + 1)
    mu_hat = (scale / 2 + csum) / (counts + 1)  # mu_hat[i]: after i samples
    dev2 = (y - mu_hat[:-1]) ** 2  # sample i against the mean of the samples before it
    var = ((scale / 2) ** 2 + np.concatenate([[0.0], np.cumsum(dev2)])) / (counts + 1)
    return np.sqrt(2.0 * math.log(1.0 / delta) / (n * np.maximum(var[:-1], 1e-300)))


def log_capital(y: np.ndarray, m: np.ndarray, bets: np.ndarray, cap: float = BET_CAP) -> np.ndarray:
    """max_t log K_t(m) for each candidate m (G,), data y >= 0 (shifted to lo = 0): (G,)."""
    lam = np.minimum(bets[None, :], cap / np.maximum(m[:, None], 1e-300))
    steps = np.log1p(lam * (y[None, :] - m[:, None]))
    return np.max(np.cumsum(steps, axis=1), axis=1)


def betting_lower_bound(x, lo: float, delta: float, scale: float) -> float:
    """A (1 - delta) lower confidence bound on E X for iid X >= lo (see the module docstring).
    `scale`: a spread fixed before seeing the data (e.g. the support's width); it only sets the
    first bets. Taking it from the data (max(x) - lo) would make the bets non-predictable."""
    a = _check(x, delta)
    if not np.isfinite(lo) or np.any(a < lo):
        raise ValueError("every sample must be >= the support's lower end lo")
    y = a - lo
    top = float(y.max())
    if top == 0.0:
        return float(lo)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be finite and > 0, got {scale!r}")
    bets = _bets(y, delta, float(scale))
    threshold = math.log(1.0 / delta)
    rejected, kept = 0.0, top  # K(top) <= 1: top is never rejected
    if log_capital(y, np.array([1e-300 * top]), bets)[0] < threshold:
        return float(lo)  # not even m ≈ lo is rejected
    for _ in range(_ROUNDS):
        grid = np.linspace(rejected, kept, _GRID + 2)[1:-1]
        rej = log_capital(y, grid, bets) >= threshold
        # monotone in m: the rejected candidates form a prefix
        if rej.any():
            rejected = float(grid[np.flatnonzero(rej)[-1]])
        if (~rej).any():
            kept = float(grid[np.flatnonzero(~rej)[0]])
    return float(lo + rejected)


def betting_upper_bound(x, hi: float, delta: float, scale: float) -> float:
    """A (1 - delta) upper confidence bound on E X for iid X <= hi."""
    return -betting_lower_bound(-np.asarray(x, dtype=np.float64), -hi, delta, scale)


def empirical_bernstein_lower_bound(x, lo: float, hi: float, delta: float) -> float:
    """Maurer & Pontil (2009), Theorem 4, for iid X in [lo, hi]."""
    a = _check(x, delta)
    n, width = a.size, hi - lo
    v = float(np.var(a, ddof=1))
    log_term = math.log(2.0 / delta)
    return float(a.mean() - math.sqrt(2.0 * v * log_term / n) - 7.0 * width * log_term / (3.0 * (n - 1)))


def empirical_bernstein_upper_bound(x, lo: float, hi: float, delta: float) -> float:
    return -empirical_bernstein_lower_bound(-np.asarray(x, dtype=np.float64), -hi, -lo, delta)


def hoeffding_lower_bound(x, lo: float, hi: float, delta: float) -> float:
    a = _check(x, delta)
    return float(a.mean() - (hi - lo) * math.sqrt(math.log(1.0 / delta) / (2.0 * a.size)))


def normal_half_width(x, delta: float) -> float:
    """z_{1-δ}·s/sqrt(n): the one-sided normal-approximation half-width (asymptotic; the yardstick
    the finite-sample widths are compared with, never a guarantee)."""
    from scipy.stats import norm

    a = _check(x, delta)
    return float(norm.ppf(1.0 - delta) * a.std(ddof=1) / math.sqrt(a.size))
