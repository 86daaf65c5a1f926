"""Reward of paper eq. 5-8 in the corrected form of ../shared/DESIGN.md, from the TRUE position.

With d the distance from the UAV (after the step) to the nearest obstacle's centre and R the
obstacle's centre-to-surface distance in that direction (the radius, for a sphere):
    inside  (d <= R):  R1 = (d - R)/R - 1                      and nothing else
    outside:           R3 = (d - (R + band))/(R + band) - C2   if d < R + band
                       R2 = -d(P, P_g)/d(start, P_g)  (+ C1 within the goal radius)
    reward = λ1·R1 + λ2·R2 + λ3·R3
The typeset R1 would reward being inside an obstacle and R3 misplaces a norm; this follows the
IFDS reference implementation the paper builds on.
"""

from __future__ import annotations

import numpy as np

from .config import EnvConfig


def reward_batched(d_obs: np.ndarray, radius: np.ndarray, d_goal: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """Elementwise reward; all inputs share one shape. Returns float64 of that shape."""
    l1, l2, l3 = cfg.reward_weights
    inside = d_obs <= radius
    r1 = (d_obs - radius) / radius - 1.0
    outer = radius + cfg.threat_band
    r3 = np.where(d_obs < outer, (d_obs - outer) / outer - cfg.threat_offset, 0.0)
    r2 = -d_goal / cfg.start_goal_distance + np.where(d_goal <= cfg.goal_radius, cfg.goal_bonus, 0.0)
    return np.where(inside, l1 * r1, l2 * r2 + l3 * r3)


def reward_scalar(d_obs: float, radius: float, d_goal: float, cfg: EnvConfig) -> float:
    """The same reward for one environment, in pure Python."""
    l1, l2, l3 = cfg.reward_weights
    if d_obs <= radius:
        return l1 * ((d_obs - radius) / radius - 1.0)
    outer = radius + cfg.threat_band
    r3 = (d_obs - outer) / outer - cfg.threat_offset if d_obs < outer else 0.0
    r2 = -d_goal / cfg.start_goal_distance + (cfg.goal_bonus if d_goal <= cfg.goal_radius else 0.0)
    return l2 * r2 + l3 * r3
