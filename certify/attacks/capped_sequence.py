"""GNSS bias sequences inside a norm, rate and acceleration cap, by construction.

The set C(β, R, A) (per-step units: R = rate cap · ΔT, A = acceleration cap · ΔT², Euclidean norms,
the dynamic luring attack's conventions, envs.spoofing.DynamicLuringAttack):
    ||b_t|| <= β,   ||v_t|| <= R,   ||v_t - v_(t-1)|| <= A,   v_t = b_t - b_(t-1) (t >= 1), v_0 = 0:
the bias may start anywhere in the ball, at rest (a constant bias lies in every C).

`capped_sequence` tracks a target path through C: each step heads for the next target point at a
speed it can still brake from, takes at most A of velocity change and at most R of speed, and keeps
the braking invariant ||b_t|| + D(||v_t||) <= β, D(s) = Σ_{j=1..m} (s - jA), m = floor(s / A) (the
distance covered braking straight at A per step). Braking, v - min(A, ||v||)·v/||v||, always keeps
the invariant (D(s) = (s - A) + D(s - A)) and both caps, and the set of velocities within A of v and
within R is convex, so the step takes the point nearest the wanted velocity on the segment from the
braking velocity to it that keeps the invariant (bisection). All three constraints then hold at every
step, whatever the target. Cost: O(E·H·40) vector operations for E sequences of H steps.
"""

from __future__ import annotations

import numpy as np

BISECTIONS = 40


def _norm(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x, axis=-1, keepdims=True)


def _ball(x: np.ndarray, r: float) -> np.ndarray:
    n = _norm(x)
    return x * np.where(n > r, r / np.maximum(n, 1e-300), 1.0)


def braking_distance(speed: np.ndarray, accel: float) -> np.ndarray:
    """D(s): the distance covered from per-step speed s braking straight at `accel` per step."""
    if not np.isfinite(accel):
        return np.zeros_like(speed)
    m = np.floor(speed / accel)
    return m * speed - accel * m * (m + 1.0) / 2.0


def capped_sequence(target: np.ndarray, beta: float, rate: float = np.inf, accel: float = np.inf) -> np.ndarray:
    """(E, H, 3) sequences in C(beta, rate, accel) (per-step caps; inf: none) that track the
    (E, H, 3) target paths: b_0 is target_0 projected onto the ball, then each step as the module
    doc says. A constant target inside the ball is returned unchanged (so a constant bias, the
    searches' start, is flown as it is)."""
    target = np.asarray(target, dtype=np.float64)
    if target.ndim != 3 or target.shape[2] != 3:
        raise ValueError(f"capped_sequence needs (E, H, 3) targets, got shape {target.shape}")
    for name, v in (("norm", beta), ("rate", rate), ("acceleration", accel)):
        if not (v >= 0) or np.isnan(v):
            raise ValueError(f"the {name} cap must be >= 0, got {v!r}")
    e, h, _ = target.shape
    out = np.empty_like(target)
    b = _ball(target[:, 0], beta)
    v = np.zeros((e, 3))
    out[:, 0] = b
    limit = beta * (1.0 - 1e-12)  # rounding room: the invariant is checked with a margin

    def keeps(cand: np.ndarray) -> np.ndarray:
        return (_norm(b + cand) + braking_distance(_norm(cand), accel) <= limit)[:, 0]

    for t in range(1, h):
        err = target[:, t] - b
        dist = _norm(err)
        speed = np.minimum(dist, np.sqrt(2.0 * accel * dist)) if np.isfinite(accel) else dist
        want = err / np.maximum(dist, 1e-300) * speed
        cand = want if not np.isfinite(accel) else v + _ball(want - v, accel)
        cand = _ball(cand, rate) if np.isfinite(rate) else cand
        ok = keeps(cand)  # a bias on the sphere at rest fails the margin: its braking velocity, 0, keeps it
        if not ok.all():
            s = _norm(v)
            brake = v - v / np.maximum(s, 1e-300) * np.minimum(s, accel)
            lo, hi = np.zeros(e), np.ones(e)
            rows = ~ok
            for _ in range(BISECTIONS):  # lo stays feasible (λ = 0 is the braking velocity)
                mid = 0.5 * (lo + hi)
                feas = keeps(brake + mid[:, None] * (cand - brake))
                lo = np.where(rows & feas, mid, lo)
                hi = np.where(rows & ~feas, mid, hi)
            cand = np.where(rows[:, None], brake + lo[:, None] * (cand - brake), cand)
        v = cand
        b = b + v
        out[:, t] = b
    return out


def cap_violation(seq: np.ndarray, beta: float, rate: float = np.inf, accel: float = np.inf) -> float:
    """The largest excess of (E, H, 3) sequences over C(beta, rate, accel): <= 0 inside (the check
    tests use; per-step caps, v_0 = 0)."""
    seq = np.asarray(seq, dtype=np.float64)
    v = np.diff(seq, axis=1, prepend=seq[:, :1])
    dv = np.diff(v, axis=1, prepend=np.zeros_like(v[:, :1]))
    worst = float(np.max(_norm(seq)) - beta)
    if np.isfinite(rate):
        worst = max(worst, float(np.max(_norm(v)) - rate))
    if np.isfinite(accel):
        worst = max(worst, float(np.max(_norm(dv)) - accel))
    return worst
