"""The kinematic limits over sets (certify/reach/step_interval.py) at the edges a hand-planted bug
slipped through: a descent past climb_angle_min on part of a box (limits_inactive must not call
it free), and wide boxes that straddle the vertical, where the climb' range runs past 90° and |cos|
is largest at its low end. Every sampled exact limited step inside the bound, zero tolerance."""

from __future__ import annotations

import numpy as np
import pytest
from reach_samples import box_and_points, env_limited

from certify.reach import step_interval as S
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval
from envs import EnvConfig


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_a_steep_descent_past_the_climb_limit_is_clipped_and_never_called_inactive(kind):
    """Steps whose climb straddles climb_angle_min (-75°), on an episode's first step (the climb
    clip alone) and after a previous step at -70° (the clip and the rate limit): limits_inactive
    is False wherever a sampled point is clipped, and the bound holds every sampled pair."""
    rng = np.random.default_rng(13)
    cfg = EnvConfig()
    clipped = 0
    for trial in range(40):
        c = cfg.climb_angle_min + rng.uniform(-0.04, 0.04)
        h = rng.uniform(0, 2 * np.pi)
        step_c = 0.1 * np.array([np.cos(c) * np.cos(h), np.cos(c) * np.sin(h), np.sin(c)])
        q = np.deg2rad(-70.0)
        prev_c = 0.1 * np.array([np.cos(q) * np.cos(h), np.cos(q) * np.sin(h), np.sin(q)])
        slo, shi, ss = box_and_points(rng, step_c[None], 0.003)
        plo, phi, pp = box_and_points(rng, prev_c[None], 0.001)
        st, pv = Interval(slo, shi), Interval(plo, phi)
        if kind == "affine":
            sym = Symbols()
            st, pv = Aff.from_interval(st, sym), Aff.from_interval(pv, sym)
        for prev, pts, has in ((None, pp, False), (pv, pp, True)):
            exact = env_limited(ss, pts, cfg, has)
            moved = np.any(np.abs(exact - ss[:, 0]) > 1e-12)
            clipped += int(moved)
            if moved:
                assert not S.limits_inactive(st, prev, cfg)[0], trial
            b = S.limit_step(st, prev, cfg)
            assert np.all((b.lo <= exact) & (exact <= b.hi)), (trial, has)
    assert clipped >= 20  # the climb limit bound on part of the boxes, not only beside them


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_wide_near_vertical_boxes_keep_the_horizontal_reach_of_their_least_climb(kind):
    """Both boxes straddle the vertical and are wide enough (±0.02 on a 0.1 step) that their climbs
    reach down to about 74°: no heading is bounded, the climb' range runs from about 64° past 90°,
    where |cos| is largest at its low end, and the sampled limited steps' horizontal parts (up to
    L·cos 64°) stay inside the bound."""
    rng = np.random.default_rng(12)
    cfg = EnvConfig()
    c = np.array([[0.0, 0.0, 0.1]])
    plo, phi, slo, shi = c - 0.02, c + 0.02, c - 0.02, c + 0.02
    pp = plo + rng.random((4000, 1, 3)) * (phi - plo)
    ss = slo + rng.random((4000, 1, 3)) * (shi - slo)
    st, pv = Interval(slo, shi), Interval(plo, phi)
    if kind == "affine":
        sym = Symbols()
        st, pv = Aff.from_interval(st, sym), Aff.from_interval(pv, sym)
    out = S.limit_step(st, pv, cfg)
    env = env_limited(ss, pp, cfg, True)
    assert np.all((out.lo[0] <= env) & (env <= out.hi[0]))
    horiz = np.linalg.norm(env[:, :2], axis=1) / np.linalg.norm(env, axis=1)
    assert horiz.max() > 0.2  # steps far off the vertical were sampled
