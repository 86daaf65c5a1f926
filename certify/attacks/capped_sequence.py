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
step, whatever the target. Cost: O(E·H·40) operations for E sequences of H steps, in one compiled
loop over rows (numba, `_track_rows`); the numpy form (`compiled=False`) is the reference, and
tests hold the two equal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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


def capped_sequence(target: np.ndarray, beta: float, rate: float = np.inf, accel: float = np.inf,
                    compiled: bool = True, velocity: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """(E, H, 3) sequences in C(beta, rate, accel) (per-step caps; inf: none) that track the
    (E, H, 3) target paths: b_0 is target_0 projected onto the ball, then each step as the module
    doc says. A constant target inside the ball is returned unchanged (so a constant bias, the
    searches' start, is flown as it is). `velocity` (E, 3): each sequence's v_0, the step that led
    to b_0 (default 0, at rest), for a sequence that continues one already flown; the caller keeps
    ||b_0|| + D(||v_0||) <= β (every sequence this function returns does at every step)."""
    target = np.asarray(target, dtype=np.float64)
    if target.ndim != 3 or target.shape[2] != 3:
        raise ValueError(f"capped_sequence needs (E, H, 3) targets, got shape {target.shape}")
    for name, v in (("norm", beta), ("rate", rate), ("acceleration", accel)):
        if not (v >= 0) or np.isnan(v):
            raise ValueError(f"the {name} cap must be >= 0, got {v!r}")
    e, h, _ = target.shape
    out = np.empty_like(target)
    b = _ball(target[:, 0], beta)
    v = np.zeros((e, 3)) if velocity is None else np.array(velocity, dtype=np.float64).reshape(e, 3)
    out[:, 0] = b
    limit = beta * (1.0 - 1e-12)  # rounding room: the invariant is checked with a margin
    if compiled:
        _track_rows(np.ascontiguousarray(target), float(beta), float(rate), float(accel), limit, BISECTIONS, v, out)
        return out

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


@njit(cache=True)
def _n3(x, y, z):
    return math.sqrt(x * x + y * y + z * z)  # np.linalg.norm's order of operations on a 3-vector


@njit(cache=True)
def _braking(speed, accel):
    if not math.isfinite(accel):
        return 0.0
    m = math.floor(speed / accel)
    return m * speed - accel * m * (m + 1.0) / 2.0


@njit(cache=True)
def _ball_factor(n, r):
    return r / max(n, 1e-300) if n > r else 1.0


@njit(cache=True)
def _keeps(b0, b1, b2, c0, c1, c2, accel, limit):
    return _n3(b0 + c0, b1 + c1, b2 + c2) + _braking(_n3(c0, c1, c2), accel) <= limit


@njit(cache=True)
def _track_rows(target, beta, rate, accel, limit, bisections, start_velocity, out):
    """capped_sequence's loop, one row at a time on scalars, in the numpy form's order of operations."""
    e, h = target.shape[0], target.shape[1]
    free_accel, free_rate = not math.isfinite(accel), not math.isfinite(rate)
    for i in range(e):
        f = _ball_factor(_n3(target[i, 0, 0], target[i, 0, 1], target[i, 0, 2]), beta)
        b0, b1, b2 = target[i, 0, 0] * f, target[i, 0, 1] * f, target[i, 0, 2] * f
        v0, v1, v2 = start_velocity[i, 0], start_velocity[i, 1], start_velocity[i, 2]
        out[i, 0, 0], out[i, 0, 1], out[i, 0, 2] = b0, b1, b2
        for t in range(1, h):
            e0, e1, e2 = target[i, t, 0] - b0, target[i, t, 1] - b1, target[i, t, 2] - b2
            dist = _n3(e0, e1, e2)
            speed = dist if free_accel else min(dist, math.sqrt(2.0 * accel * dist))
            m = max(dist, 1e-300)
            c0, c1, c2 = e0 / m * speed, e1 / m * speed, e2 / m * speed
            if not free_accel:
                d0, d1, d2 = c0 - v0, c1 - v1, c2 - v2
                f = _ball_factor(_n3(d0, d1, d2), accel)
                c0, c1, c2 = v0 + d0 * f, v1 + d1 * f, v2 + d2 * f
            if not free_rate:
                f = _ball_factor(_n3(c0, c1, c2), rate)
                c0, c1, c2 = c0 * f, c1 * f, c2 * f
            if not _keeps(b0, b1, b2, c0, c1, c2, accel, limit):
                sp = _n3(v0, v1, v2)
                ms, mn = max(sp, 1e-300), min(sp, accel)
                k0, k1, k2 = v0 - v0 / ms * mn, v1 - v1 / ms * mn, v2 - v2 / ms * mn
                lo, hi = 0.0, 1.0
                for _ in range(bisections):  # lo stays feasible (λ = 0 is the braking velocity)
                    mid = 0.5 * (lo + hi)
                    if _keeps(b0, b1, b2, k0 + mid * (c0 - k0), k1 + mid * (c1 - k1), k2 + mid * (c2 - k2), accel, limit):
                        lo = mid
                    else:
                        hi = mid
                c0, c1, c2 = k0 + lo * (c0 - k0), k1 + lo * (c1 - k1), k2 + lo * (c2 - k2)
            v0, v1, v2 = c0, c1, c2
            b0, b1, b2 = b0 + v0, b1 + v1, b2 + v2
            out[i, t, 0], out[i, t, 1], out[i, t, 2] = b0, b1, b2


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
