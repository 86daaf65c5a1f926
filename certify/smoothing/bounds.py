"""Policy-smoothing certificates (Kumar, Levine & Feizi, ICLR 2022): bounds on what ANY attacker
within a budget can do to a smoothed policy, from clean episodes of that smoothed policy.

Smoothing adds Gaussian noise before the policy (and, in the faithful GNSS mode, before the
navigation) sees its input; the attacker's perturbation comes before the noise. Two threat sets:
- observation: each step's observation (normalised units, x / σ_norm) gets N(0, σ² I) noise; the
  attacker picks δ_t adaptively (from true states, past observations and actions; not from the
  current step's noise draw) with total norm ||(δ_1, ..., δ_H)||_2 <= B. Kumar et al.'s adaptive
  Neyman-Pearson lemma: for every event E of the episode, P_attacked(E) >= Φ(Φ⁻¹(P_clean(E)) - B/σ).
- GNSS constant bias: one N(0, σ² I_3) offset per episode on the perceived position; the attacker
  adds a constant bias b, ||b||_2 <= β. The episode is a function of (offset + b, the env's own
  randomness), and the likelihood ratio of the shifted and unshifted offsets depends on the offset
  alone, so the classic Neyman-Pearson argument gives the same bound with radius β (not β·sqrt(H)).
With ratio r = radius / σ, and G in [lo, hi] (the sound return support),
    E_attacked G = lo + ∫_lo^hi P_attacked(G > x) dx >= lo + ∫_lo^hi Φ(Φ⁻¹(S_low(x)) - r) dx,
S_low(x) = max(0, Ŝ(x) - ε) a lower confidence band on the clean survival function: one-sided
DKW with Massart's constant, ε = sqrt(log(1/δ)/(2n)), simultaneous in x with probability 1 - δ.
The integral is exact (the empirical survival function is a step function).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import beta as beta_dist
from scipy.stats import norm


def _check(returns, delta: float, ratio: float) -> np.ndarray:
    g = np.asarray(returns, dtype=np.float64)
    if g.ndim != 1 or g.size < 1 or not np.all(np.isfinite(g)):
        raise ValueError("returns must be a non-empty 1-D sample of finite numbers")
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must be in (0, 1), got {delta!r}")
    if not (math.isfinite(ratio) and ratio >= 0):
        raise ValueError(f"the radius / sigma ratio must be finite and >= 0, got {ratio!r}")
    return g


def shifted(p: np.ndarray | float, ratio: float) -> np.ndarray:
    """Φ(Φ⁻¹(p) - ratio): the least probability an event of clean probability p keeps under any
    attacker of radius ratio·σ (0 stays 0 and 1 stays 1: a Gaussian shift keeps null and sure events;
    the certificates feed it lower confidence bounds, which are below 1)."""
    p = np.clip(np.asarray(p, dtype=np.float64), 0.0, 1.0)
    return norm.cdf(norm.ppf(p) - ratio)


def dkw_epsilon(n: int, delta: float) -> float:
    return math.sqrt(math.log(1.0 / delta) / (2.0 * n))


def smoothed_return_lower_bound(returns, lo: float, hi: float, ratio: float, delta: float) -> float:
    """With probability >= 1 - delta over the n clean smoothed episodes: a lower bound on the
    smoothed policy's expected return against every attacker of radius ratio·σ. O(n log n)."""
    g = np.sort(_check(returns, delta, ratio))
    if not (lo <= g[0] and g[-1] <= hi):
        raise ValueError("every return must lie within the support [lo, hi]")
    n = g.size
    eps = dkw_epsilon(n, delta)
    # on [g_(k), g_(k+1)) the empirical survival P̂(G > x) is (n - k - 1)/n (k = 0..n-1, 0-based);
    # on [lo, g_(1)) it is 1; beyond g_(n), 0
    edges = np.concatenate([[lo], g, [hi]])
    surv = np.concatenate([[1.0], (n - 1 - np.arange(n)) / n])
    widths = np.diff(edges)
    return float(lo + np.sum(widths * shifted(np.maximum(0.0, surv - eps), ratio)))


def survival_lower_bounds(returns, thresholds: np.ndarray, delta: float) -> np.ndarray:
    """One-sided Clopper-Pearson lower bounds on P(G > x_j) for each threshold, each at
    delta / m (union bound over the m thresholds: all hold with probability >= 1 - delta)."""
    g = np.asarray(returns, dtype=np.float64)
    x = np.asarray(thresholds, dtype=np.float64)
    n, m = g.size, x.size
    k = np.sum(g[None, :] > x[:, None], axis=1)
    safe_k = np.maximum(k, 1)
    return np.where(k > 0, beta_dist.ppf(delta / m, safe_k, n - safe_k + 1), 0.0)


def smoothed_return_lower_bound_grid(returns, lo: float, hi: float, ratio: float, delta: float,
                                     thresholds) -> float:  # fmt: skip
    """The same certificate from a threshold grid fixed before the data (e.g. a pilot sample's
    quantiles): E G >= lo + Σ_j (x_{j+1} - x_j)·Φ(Φ⁻¹(S_low(x_{j+1})) - r), x_0 = lo, x_{m+1} = hi,
    since P(G > x) >= P(G > x_{j+1}) on [x_j, x_{j+1}). Per-threshold Clopper-Pearson bounds are
    far tighter than DKW's uniform band near the extremes (no sample below x: 1 - S_low is about
    log(m/δ)/n instead of sqrt(log(1/δ)/(2n))), which is where a loose support costs most."""
    g = _check(returns, delta, ratio)
    if not (lo <= g.min() and g.max() <= hi):
        raise ValueError("every return must lie within the support [lo, hi]")
    x = np.unique(np.clip(np.asarray(thresholds, dtype=np.float64), lo, hi))
    x = x[(x > lo) & (x < hi)]
    s_low = survival_lower_bounds(g, x, delta) if x.size else np.zeros(0)
    edges = np.concatenate([[lo], x, [hi]])
    right = np.concatenate([s_low, [0.0]])  # the survival bound at each interval's right end
    return float(lo + np.sum(np.diff(edges) * shifted(right, ratio)))


def grid_from_pilot(pilot_returns, levels: int = 64) -> np.ndarray:
    """Thresholds for `smoothed_return_lower_bound_grid` from a pilot sample: its quantiles, and
    points below its minimum (where the support's loose lower end would otherwise cost most)."""
    p = np.asarray(pilot_returns, dtype=np.float64)
    q = np.quantile(p, np.linspace(0.0, 1.0, levels))
    spread = max(float(q[-1] - q[0]), 1e-9)
    below = q[0] - spread * np.array([4.0, 2.0, 1.0, 0.5, 0.25, 0.1])
    return np.unique(np.concatenate([below, q]))


def smoothed_probability_lower_bound(successes: int, n: int, ratio: float, delta: float) -> float:
    """With probability >= 1 - delta: a lower bound on the probability of an event (e.g. reaching
    the goal without a conflict) under every attacker of radius ratio·σ, from `successes` of n
    clean smoothed episodes (one-sided Clopper-Pearson, then the Gaussian shift)."""
    if not (0 <= successes <= n and n >= 1):
        raise ValueError("need 0 <= successes <= n, n >= 1")
    _check(np.zeros(1), delta, ratio)
    p_low = 0.0 if successes == 0 else float(beta_dist.ppf(delta, successes, n - successes + 1))
    return float(shifted(p_low, ratio))


def choose_sigma(pilot: dict[float, float]) -> float:
    """The documented rule: `pilot` maps each candidate σ (radius / σ in SIGMA_RATIOS) to its
    certified bound on an independent pilot sample (other seeds than the certificate's); the
    highest wins, ties to the smaller σ (less smoothing). Choosing on the certificate's own
    episodes would need a union bound over the candidates."""
    best = max(pilot.values())
    return min(s for s, v in pilot.items() if v == best)


SIGMA_RATIOS = (0.0625, 0.125, 0.25, 0.5, 1.0)  # radius / σ candidates: σ = 16, 8, 4, 2 and 1 times the radius
