"""The eight analytic obstacle trajectories (aerial traffic), batched and scalar.

Centres, radii and rates are those of the public IFDS reference environment the paper's code
derives from (ZYunfeii/UAV_Obstacle_Avoiding_DRL, dynamic_obstacle_environment.py), written here in
one closed form per axis k:

    τ(t)    = t                        (patterns that do not reverse)
    τ(t)    = T_rev - |t - T_rev|      (the arc that reverses at T_rev = 8 s)
    c_k(t)  = ref_k + lin_k·τ + amp_k·sin(freq_k·τ + phase_k)
    v_k(t)  = (lin_k + amp_k·freq_k·cos(freq_k·τ + phase_k)) · dτ/dt

Velocities are the exact time derivatives of the centres (the reference keeps the pre-reversal
sign of the velocity after the arc reverses; here dτ/dt = -1 there).
"""

from __future__ import annotations

import math

import numpy as np

HALF_PI = math.pi / 2

# (ref xyz, lin xyz, amp xyz, freq xyz, phase xyz, t_reverse)
_PATTERNS: tuple[tuple, ...] = (
    # 0: horizontal circle of radius 2 about (5, 5, 5), 1 rad/s
    ((5, 5, 5), (0, 0, 0), (2, 2, 0), (1, 1, 0), (HALF_PI, 0, 0), math.inf),
    # 1: diagonal crossing from (9, 9) with a sinusoidal climb
    ((9, 9, 5.5), (-0.5, -0.5, 0), (0, 0, 1), (0, 0, 2), (0, 0, 0), math.inf),
    # 2: straight crossing along -y with a sinusoidal climb
    ((5, 10, 5.5), (0, -1, 0), (0, 0, 1), (0, 0, 2), (0, 0, 0), math.inf),
    # 3: circle of radius 3 about (6, 6) at 0.5 rad/s, bobbing in z
    ((6, 6, 5), (0, 0, 0), (3, 3, 1), (0.5, 0.5, 2), (HALF_PI, 0, 0), math.inf),
    # 4: circle of radius 3 about (5, 8), clockwise, slow climb
    ((5, 8, 5), (0, 0, 0), (3, 3, 1), (0.5, 0.5, 0.5), (0, HALF_PI, 0), math.inf),
    # 5: ellipse 3 x 1 about (5, 6), slow climb
    ((5, 6, 5), (0, 0, 0), (3, 1, 1), (0.5, 0.5, 0.5), (0, HALF_PI, 0), math.inf),
    # 6: head-on diagonal crossing from the goal side at (1, 1, 0) units/s
    ((10, 10, 5), (-1, -1, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), math.inf),
    # 7: arc of radius 5 about (3, 10) at 0.3 rad/s that reverses at t = 8 s
    ((3, 10, 5), (0, 0, 0), (5, 5, 0), (0.3, 0.3, 0), (HALF_PI, math.pi, 0), 8.0),
)

NUM_PATTERNS = len(_PATTERNS)

# Arrays for the batched path: shape (8, 3) each, and (8,) for the reversal times.
REF = np.array([p[0] for p in _PATTERNS], dtype=np.float64)
LIN = np.array([p[1] for p in _PATTERNS], dtype=np.float64)
AMP = np.array([p[2] for p in _PATTERNS], dtype=np.float64)
FREQ = np.array([p[3] for p in _PATTERNS], dtype=np.float64)
PHASE = np.array([p[4] for p in _PATTERNS], dtype=np.float64)
T_REV = np.array([p[5] for p in _PATTERNS], dtype=np.float64)

# Tuples for the scalar path (pure-Python floats are several times faster than tiny arrays).
_SCALAR = tuple(
    tuple(tuple(float(v) for v in axis) for axis in zip(p[0], p[1], p[2], p[3], p[4], strict=True)) + (p[5],)
    for p in _PATTERNS
)


def draw_patterns(rng: np.random.Generator, pool: np.ndarray, n: int) -> np.ndarray:
    """n distinct pattern ids from pool, uniformly (the single and vector envs draw alike)."""
    return pool[rng.permutation(len(pool))[:n]]


def pattern_table(pattern_ids: np.ndarray) -> tuple[np.ndarray, ...]:
    """Gather the pattern constants once per reset: (ref, lin, amp, freq, phase) each (B, N, 3)
    and t_rev (B, N), so that each step does arithmetic only."""
    return (
        REF[pattern_ids], LIN[pattern_ids], AMP[pattern_ids], FREQ[pattern_ids], PHASE[pattern_ids],
        T_REV[pattern_ids],
    )  # fmt: skip


def obstacle_states(table: tuple[np.ndarray, ...], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres and velocities at times t (B,) of obstacles described by `pattern_table(ids)`.

    Returns (centres, velocities), each (B, N, 3). Cost O(B·N).
    """
    ref, lin, amp, freq, phase, t_rev = table
    t = np.asarray(t, dtype=np.float64)[:, None]  # (B, 1)
    forward = t < t_rev
    tau = np.where(forward, t, 2.0 * t_rev - t)[..., None]  # (B, N, 1); t_rev - |t - t_rev|
    arg = freq * tau + phase
    centres = ref + lin * tau + amp * np.sin(arg)
    vel = lin + amp * freq * np.cos(arg)
    vel = np.where(forward[..., None], vel, -vel)
    return centres, vel


def obstacle_state_scalar(pattern_id: int, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Centre and velocity of one obstacle at time t, in pure Python (same formula as above)."""
    pattern = _SCALAR[pattern_id]
    t_rev = pattern[3]
    if t < t_rev:
        tau, dtau = t, 1.0
    else:
        tau, dtau = 2.0 * t_rev - t, -1.0
    c = []
    v = []
    for ref, lin, amp, freq, phase in pattern[:3]:
        arg = freq * tau + phase
        c.append(ref + lin * tau + amp * math.sin(arg))
        v.append((lin + amp * freq * math.cos(arg)) * dtau)
    return (c[0], c[1], c[2]), (v[0], v[1], v[2])
