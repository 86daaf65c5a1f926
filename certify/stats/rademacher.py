"""The Rademacher term of Theorem 2 (eq. 41) for a finite class of policies, and concentration.

For k policies evaluated on the SAME n episodes (same seeds: the reparameterizable-class view of
Wang et al. 2019), F is the (k, n) matrix of returns, f_j(τ_i).
- `empirical_rademacher`: Rad_n(F) = E_σ max_j (1/n) Σ_i σ_i f_j(τ_i), by Monte Carlo over M sign
  vectors. STATISTICAL: each draw lies in [-c, c] (c = max |f|), so by Hoeffding the Monte Carlo
  mean is within c·sqrt(2 log(2/δ)/M) of Rad_n(F) with probability 1 - δ; the bound reported
  adds that term.
- `massart_bound`: Rad_n(F) <= max_j ||f_j||_2 · sqrt(2 log k) / n. A SOUND UPPER BOUND on the
  empirical Rademacher complexity of F (Massart's finite-class lemma; computed exactly from F);
  it uses uncentred returns, so it is loose when |returns| are large.
- `concentration_term`: c·sqrt(log(2/δ)/(2n)) (Hoeffding) with c the return range.
The certificate uses Rad_K = 2·Rad_n(F) as in the paper's proof of Theorem 2.
"""

from __future__ import annotations

import math

import numpy as np


def empirical_rademacher(returns: np.ndarray, draws: int = 20000, seed: int = 0, delta: float = 0.05) -> dict:
    """Monte Carlo Rad_n of a finite class. returns: (k, n). Cost O(draws·k·n)."""
    f = np.asarray(returns, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] < 1:
        raise ValueError("returns must be a (k policies, n episodes) array")
    k, n = f.shape
    rng = np.random.default_rng(seed)
    sigma = rng.choice([-1.0, 1.0], size=(draws, n))
    sups = np.max(sigma @ f.T, axis=1) / n  # (draws,)
    est = float(sups.mean())
    c = float(np.max(np.abs(f)))
    slack = c * math.sqrt(2 * math.log(2 / delta) / draws)
    return {
        "estimate": est,
        "upper_bound": est + slack,
        "mc_slack": slack,
        "draws": draws,
        "delta": delta,
        "k": k,
        "n": n,
    }


def massart_bound(returns: np.ndarray) -> float:
    f = np.asarray(returns, dtype=np.float64)
    k, n = f.shape
    if k == 1:
        return 0.0
    return float(np.max(np.linalg.norm(f, axis=1)) * math.sqrt(2 * math.log(k)) / n)


def concentration_term(c: float, n: int, delta: float) -> float:
    """Hoeffding: c·sqrt(log(2/δ)/(2n)) for means of n independent values with range c."""
    if n < 1 or not 0 < delta < 1 or c < 0:
        raise ValueError("need n >= 1, 0 < delta < 1, c >= 0")
    return c * math.sqrt(math.log(2 / delta) / (2 * n))
