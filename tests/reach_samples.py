"""Sampled inputs of the reach arithmetic's tests: boxes with points inside them, and the env's own
kinematic limits on sampled pairs of steps (the exact values every bound must contain)."""

from __future__ import annotations

import numpy as np

from envs.flow_field import limit_step


def box_and_points(rng, centre, width, n=400):
    """(lo, hi, points (n, *centre.shape)): a box reaching a random part of `width` either side of
    `centre` in each coordinate, and n points drawn uniformly in it."""
    lo = centre - width * rng.random(centre.shape)
    hi = centre + width * rng.random(centre.shape)
    pts = lo + rng.random((n,) + centre.shape) * (hi - lo)
    return lo, hi, pts


def env_limited(ss, pp, cfg, has_prev: bool):
    """envs.flow_field.limit_step on sampled steps ss (n, 1, 3) after previous steps pp (n, 1, 3)."""
    return limit_step(ss[:, 0], pp[:, 0], np.full(len(ss), has_prev), cfg.climb_angle_min, cfg.climb_angle_max, True,
                      cfg.max_turn_per_step, cfg.max_climb_change_per_step)  # fmt: skip
