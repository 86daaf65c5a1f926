"""The gnss-seq certificate over the first T observations only (a stopping argument for the budget).

The adaptive bound (Kumar, Levine & Feizi 2022) pays for the attacker's total ℓ2 budget over the
observations the policy acts on; a per-step bound β over all H = max_steps observations is a total
of β·sqrt(H), which needs a large σ. But the first T observations (reset and steps 1..T-1) decide
the first T actions, so the rewards r_0..r_{T-1} and whether the episode has ended by step T; the
attacker's perturbations of them total at most β·sqrt(T). Every later reward is at least the
sound per-step floor lo_t (certify.stats.return_support), so with L the episode's length,

    G = Σ_{t<L} γ^t r_t  >=  f_T := Σ_{t<min(L,T)} γ^t r_t + [L > T] · Σ_{t=T}^{H-1} γ^t min(0, lo_t),

pointwise, and f_T is a function of the first T steps alone. The smoothing bound at radius
β·sqrt(T) / σ applied to f_T therefore lower-bounds E f_T, hence E G, under every sequence whose
first T biases have total ℓ2 <= β·sqrt(T), every per-step sequence ||b_t|| <= β among them
(whatever it does after T). T = H is the untruncated certificate (f_H = G). The events that the
probability bounds certify are likewise decided by step T: "reached the goal by step T" (within
"reached the goal") and "ended by step T without a conflict" (within "no conflict"). A smaller T
lets σ shrink by sqrt(T/H) at the same ratio and costs the floor on the episodes still flying at T.
T is chosen with σ on pilot episodes (certificate.certify_budget), never on the certificate's.
"""

from __future__ import annotations

import numpy as np

from envs import EnvConfig


def tail_floor(cfg: EnvConfig, gamma: float, T: int) -> float:
    """Σ_{t=T}^{H-1} γ^t min(0, lo_t): the least discounted reward after step T (<= 0; 0 at T = H)."""
    from certify.stats.return_support import reward_bounds_per_step

    H = cfg.max_steps
    if not (isinstance(T, (int, np.integer)) and 1 <= T <= H):
        raise ValueError(f"the truncation step T must be an integer in [1, {H}], got {T!r}")
    lo, _, _ = reward_bounds_per_step(cfg)
    t = np.arange(T, H)
    return float(np.sum(gamma**t * np.minimum(0.0, lo[T:])))


def truncated_returns(rewards: list[np.ndarray], gamma: float, T: int, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """(f_T (E,), ended by T (E,) bool) of episodes with per-step rewards `rewards` (E lists of
    length L_i): f_T = Σ_{t<min(L,T)} γ^t r_t + [L > T]·floor, `floor` = tail_floor(cfg, γ, T)."""
    f = np.empty(len(rewards))
    ended = np.empty(len(rewards), dtype=bool)
    for i, r in enumerate(rewards):
        r = np.asarray(r, dtype=np.float64)
        k = min(len(r), T)
        f[i] = np.sum(r[:k] * gamma ** np.arange(k)) + (floor if len(r) > T else 0.0)
        ended[i] = len(r) <= T
    return f, ended
