"""Sound bounds on the per-step reward and on the discounted return, from the configuration alone.

The reward (envs/reward.py) is piecewise in two distances: to the nearest obstacle (inside it
λ1·((d - R)/R - 1) ∈ λ1·[-2, -1]; in the threat band λ3·r3 with r3 ∈ [-band/(R_min + band) - C2,
-C2], R >= R_min = the smallest semi-axis, since the super-ellipsoid (exponent >= 1) contains
the ball of that radius; else 0) and to the goal (λ2·(-d_goal/d0 + C1·[d_goal <= R_goal])).
The UAV moves at most max_speed·dt per step (the flow field's speed is capped, the kinematic
limits keep the step's length), so after t + 1 steps d_goal lies within v·dt·(t + 1) of its
range over the start box. Per step the reward's range is the min / max over these pieces, and a
discounted return over at most H steps (0 after the episode ends) lies in
    [Σ_{t<H} γ^t min(0, lo_t),  Σ_{t<H} γ^t max(0, hi_t) + max_t γ^t (goal bonus excess at t)]:
the bonus is paid only at d_goal <= R_goal, where the episode terminates, so at most once.
This holds for every policy and every attack that moves only the perceived position or the
observation (neither changes the true kinematics' speed cap). Tests check every step of
attacked rollouts against lo_t <= r_t <= hi_t.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from envs import EnvConfig

_ROUND = 1e-9  # relative margin for float rounding in the distances


def _start_goal_distances(cfg: EnvConfig) -> tuple[float, float]:
    """(min, max) distance from the start box [start, start + jitter]^3 to the goal."""
    s, g, j = np.asarray(cfg.start, float), np.asarray(cfg.goal, float), cfg.start_jitter
    nearest = np.clip(g, s, s + j)
    corners = np.array(list(itertools.product(*[(s[i], s[i] + j) for i in range(3)])))
    return float(np.linalg.norm(g - nearest)), float(np.max(np.linalg.norm(corners - g, axis=1)))


def reward_bounds_per_step(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo_t, hi_t, hi_goal_t) for t = 0..H-1: bounds on the reward of step t over every reachable
    state; hi_t without the goal bonus, hi_goal_t with it (only where the goal is in reach)."""
    l1, l2, l3 = cfg.reward_weights
    d0 = cfg.start_goal_distance
    dmin0, dmax0 = _start_goal_distances(cfg)
    reach = cfg.max_speed * cfg.dt * np.arange(1, cfg.max_steps + 1) * (1 + _ROUND)
    dmin = np.maximum(0.0, dmin0 * (1 - _ROUND) - reach)
    dmax = dmax0 * (1 + _ROUND) + reach
    inside = np.array([l1 * -2.0, l1 * -1.0])
    r3 = [0.0, -cfg.threat_offset]
    if cfg.threat_band > 0:
        r3.append(-cfg.threat_band / (min(cfg.obstacle_axes) + cfg.threat_band) - cfg.threat_offset)
    r3_vals = l3 * np.array(r3)
    r2 = np.stack([-dmin / d0, -dmax / d0])  # λ2·r2 is extreme at the ends of the distance range
    plain = l2 * r2[:, None, :] + r3_vals[None, :, None]
    lo = np.minimum(inside.min(), plain.min(axis=(0, 1)))
    hi = np.maximum(inside.max(), plain.max(axis=(0, 1)))
    reachable = dmin <= cfg.goal_radius
    r2_goal = np.stack([-dmin / d0, -np.minimum(dmax, cfg.goal_radius) / d0]) + cfg.goal_bonus
    goal = l2 * r2_goal[:, None, :] + r3_vals[None, :, None]
    lo = np.where(reachable, np.minimum(lo, goal.min(axis=(0, 1))), lo)
    hi_goal = np.where(reachable, np.maximum(hi, goal.max(axis=(0, 1))), hi)
    return lo, hi, hi_goal


def return_support(cfg: EnvConfig, gamma: float) -> tuple[float, float]:
    """(G_lo, G_hi): every discounted return of an episode of at most cfg.max_steps steps. The
    goal bonus is paid at most once: only at d_goal <= goal_radius, where the episode ends."""
    lo, hi, hi_goal = reward_bounds_per_step(cfg)
    disc = gamma ** np.arange(cfg.max_steps)
    base = np.maximum(0.0, hi)
    extra = float(np.max(disc * (np.maximum(0.0, hi_goal) - base)))
    return float(np.sum(disc * np.minimum(0.0, lo))), float(np.sum(disc * base) + extra)


def reward_range(cfg: EnvConfig) -> tuple[float, float]:
    """Per-step reward bounds over every state reachable within the step budget."""
    lo, _, hi_goal = reward_bounds_per_step(cfg)
    return float(lo.min()), float(hi_goal.max())


def reward_piecewise_slope(cfg: EnvConfig) -> float:
    """Largest gradient norm of the reward on its continuous pieces, in the observation (spheres)."""
    l1, l2, l3 = cfg.reward_weights
    r_in = abs(l1) / min(cfg.obstacle_axes)
    band = math.hypot(abs(l3) / (min(cfg.obstacle_axes) + cfg.threat_band), abs(l2) / cfg.start_goal_distance)
    free = abs(l2) / cfg.start_goal_distance
    return max(r_in, band, free)
