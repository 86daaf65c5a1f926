"""Pins of the sound return support (certify/stats/return_support.py) on configs the defaults never
reach: a goal within reach in a few steps (so the goal bonus enters), uneven obstacle semi-axes
(the smallest sets the threat band's worst value), a short horizon, negative weights, a zero
band. The oracle is a plain per-step loop written apart from the module; the property test flies
attacked episodes and checks every reward and return against the bounds."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from certify.stats.return_support import return_support, reward_bounds_per_step, reward_piecewise_slope, reward_range
from envs import EnvConfig

ROUND = 1e-9


def _oracle(cfg: EnvConfig):
    l1, l2, l3 = cfg.reward_weights
    s, g, j = cfg.start, cfg.goal, cfg.start_jitter
    corners = list(itertools.product(*[(s[i], s[i] + j) for i in range(3)]))
    nearest = [min(max(g[i], s[i]), s[i] + j) for i in range(3)]
    dmin0, dmax0 = math.dist(g, nearest), max(math.dist(c, g) for c in corners)
    d0 = math.dist(s, g)
    r3 = [0.0, -cfg.threat_offset] + ([-cfg.threat_band / (min(cfg.obstacle_axes) + cfg.threat_band) - cfg.threat_offset]
                                      if cfg.threat_band > 0 else [])  # fmt: skip
    los, his, hgs = [], [], []
    for t in range(cfg.max_steps):
        reach = cfg.max_speed * cfg.dt * (t + 1) * (1 + ROUND)
        dmin, dmax = max(0.0, dmin0 * (1 - ROUND) - reach), dmax0 * (1 + ROUND) + reach
        vals = [l1 * -2.0, l1 * -1.0] + [l2 * (-d / d0) + l3 * r for d in (dmin, dmax) for r in r3]
        lo, hi = min(vals), max(vals)
        hg = hi
        if dmin <= cfg.goal_radius:
            goal = [l2 * (-d / d0 + cfg.goal_bonus) + l3 * r for d in (dmin, min(dmax, cfg.goal_radius)) for r in r3]
            lo, hg = min(lo, *goal), max(hi, *goal)
        los.append(lo)
        his.append(hi)
        hgs.append(hg)
    return los, his, hgs


def _support_oracle(cfg: EnvConfig, gamma: float):
    los, his, hgs = _oracle(cfg)
    disc = [gamma**t for t in range(cfg.max_steps)]
    lo = sum(d * min(0.0, v) for d, v in zip(disc, los, strict=True))
    base = [max(0.0, v) for v in his]
    extra = max(d * (max(0.0, hg) - b) for d, hg, b in zip(disc, hgs, base, strict=True))
    return lo, sum(d * b for d, b in zip(disc, base, strict=True)) + extra


CONFIGS = {
    "goal in reach, uneven axes": EnvConfig(start=(0.0, 0.0, 0.0), goal=(1.0, 0.5, 0.0), start_jitter=0.3, max_steps=6,
                                            obstacle_axes=(0.5, 1.5, 2.0), max_speed=2.0),
    "negative weights, no band": EnvConfig(start=(0.0, 0.0, 0.0), goal=(0.6, 0.0, 0.0), start_jitter=0.0, max_steps=4,
                                           threat_band=0.0, reward_weights=(2.0, -1.0, 0.5), goal_bonus=5.0),
    "goal out of reach": EnvConfig(max_steps=3),
    "defaults": EnvConfig(),
}  # fmt: skip


@pytest.mark.parametrize("name", list(CONFIGS))
def test_per_step_bounds_equal_the_piecewise_oracle(name):
    cfg = CONFIGS[name]
    lo, hi, hg = reward_bounds_per_step(cfg)
    olo, ohi, ohg = _oracle(cfg)
    np.testing.assert_allclose(lo, olo, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(hi, ohi, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(hg, ohg, rtol=1e-14, atol=1e-14)
    assert reward_range(cfg) == pytest.approx((min(olo), max(ohg)), rel=1e-14)


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("gamma", [0.9, 0.99, 1.0])
def test_the_return_support_equals_the_oracle_with_the_bonus_paid_once(name, gamma):
    cfg = CONFIGS[name]
    got = return_support(cfg, gamma)
    assert got == pytest.approx(_support_oracle(cfg, gamma), rel=1e-13, abs=1e-13)


def test_the_goal_bonus_enters_where_the_goal_is_in_reach_and_only_there():
    cfg = CONFIGS["goal in reach, uneven axes"]
    _, hi, hg = reward_bounds_per_step(cfg)
    reach = [t for t in range(cfg.max_steps) if hg[t] > hi[t]]
    assert reach and reach[0] > 0  # not at the first step: the goal is ~0.8 away, 0.2 per step
    _, hi3, hg3 = reward_bounds_per_step(CONFIGS["goal out of reach"])
    np.testing.assert_array_equal(hi3, hg3)


def test_the_smallest_semi_axis_sets_the_threat_bands_worst_value():
    cfg = CONFIGS["goal in reach, uneven axes"]
    lo, _, _ = reward_bounds_per_step(cfg)
    small = EnvConfig(**{**cfg.to_dict(), "obstacle_axes": (0.5, 0.5, 0.5)})
    large = EnvConfig(**{**cfg.to_dict(), "obstacle_axes": (2.0, 2.0, 2.0)})
    np.testing.assert_allclose(lo, reward_bounds_per_step(small)[0], rtol=1e-15)
    assert np.all(reward_bounds_per_step(large)[0] >= lo)


def test_the_piecewise_slope_is_the_largest_of_the_three_pieces():
    cfg = CONFIGS["goal in reach, uneven axes"]
    d0, a = cfg.start_goal_distance, min(cfg.obstacle_axes)
    want = max(1.0 / a, math.hypot(1.0 / (a + cfg.threat_band), 1.0 / d0), 1.0 / d0)
    assert reward_piecewise_slope(cfg) == pytest.approx(want, rel=1e-15)


def test_attacked_episodes_stay_inside_the_bounds_at_every_step():
    """Every reward of spoofed episodes on a short-range config, with the goal reached, lies in
    [lo_t, hi_goal_t] and every discounted return in the support."""
    from envs.vector_env import UAVDeconflictionVectorEnv

    cfg = EnvConfig(start=(0.0, 0.0, 5.0), goal=(1.5, 1.0, 5.0), start_jitter=0.5, max_steps=40, num_obstacles=2,
                    obstacle_axes=(0.4, 0.8, 0.6))  # fmt: skip
    lo, _, hg = reward_bounds_per_step(cfg)
    g_lo, g_hi = return_support(cfg, 0.95)
    env = UAVDeconflictionVectorEnv(32, config=cfg)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=3)
    ret, disc, t, done = np.zeros(32), np.ones(32), np.zeros(32, dtype=int), np.zeros(32, dtype=bool)
    reached = 0
    for _ in range(cfg.max_steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, (32, 3)))
        live = ~done
        assert np.all(r[live] >= lo[t[live]] - 1e-12) and np.all(r[live] <= hg[t[live]] + 1e-12)
        ret[live] += disc[live] * r[live]
        disc[live] *= 0.95
        t[live] += 1
        reached += int(np.sum(term & live))
        done |= term | trunc
        if done.all():
            break
    assert reached > 0  # the bonus's branch was flown
    assert np.all((ret >= g_lo - 1e-9) & (ret <= g_hi + 1e-9))
