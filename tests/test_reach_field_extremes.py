"""The flow field over sets (certify/reach/flow_sets.py) where its clamps and floors bind: beside
an obstacle near the goal, where x = d_goal·clearance is small and the exponent of 1/ρ is large (the
env clamps it at EXP_CLAMP_RHO, the factor's exponent at [EXP_MIN_FACTOR, EXP_MAX_FACTOR]); and
over boxes that straddle the goal ball, where only the points at least `goal_floor` from the goal
still fly. Every sampled exact value inside the bounds, zero tolerance; each case checked to reach
the region it is about (the random boxes of the other tests stay far from both)."""

from __future__ import annotations

import numpy as np
import pytest

from certify.reach import flow_sets as F
from certify.reach import step_interval as S
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval
from envs import EnvConfig
from envs.flow_field import flow_velocity

RADIUS = 1.5


def _exact(pts, goal, centre, vel, params, cfg):
    n = len(pts)
    return flow_velocity(pts, goal, np.broadcast_to(centre, (n, 1, 3)), np.broadcast_to(vel, (n, 1, 3)), params[:, 0],
                         params[:, 1], params[:, 2], np.full(3, RADIUS), 1.0, cfg.attraction, cfg.upsilon,
                         cfg.max_speed)  # fmt: skip


def _bound(lo, hi, plo, phi, goal, centre, vel, cfg, kind, goal_floor=0.0):
    box = Interval(lo[None], hi[None])
    par = [Interval(plo[i : i + 1], phi[i : i + 1]) for i in range(3)]
    if kind == "affine":
        sym = Symbols()
        box, par = Aff.from_interval(box, sym), [Aff.from_interval(p, sym) for p in par]
    return F.flow_velocity(box, goal, centre, vel, *par, RADIUS, cfg, goal_floor=goal_floor)


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_the_field_bound_holds_beside_an_obstacle_at_the_goal_where_the_exponents_clamp(kind):
    rng = np.random.default_rng(21)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    largest, bounded = 0.0, 0
    for trial in range(40):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        centre = goal + u * (RADIUS + rng.uniform(0.05, 0.3))  # the goal just outside the sphere
        side = rng.normal(size=3)
        side -= side.dot(u) * u
        side /= np.linalg.norm(side)
        pos_c = goal + side * rng.uniform(0.05, 0.4)  # near the goal, beside the obstacle
        # every other trial a point box with point parameters: the bound is then tight to rounding,
        # so an error smaller than a box's width (a clamp moved where it barely binds) shows
        point = trial % 2 == 1
        w = 0.0 if point else rng.uniform(0.002, 0.01)
        lo, hi = pos_c - w, pos_c + w
        pts = lo + rng.random((300, 3)) * (hi - lo)
        plo = rng.uniform(0.1, 2.0, 3)
        phi = plo if point else np.minimum(plo + rng.uniform(0, 0.3, 3), 3.0)
        params = plo + rng.random((len(pts), 3)) * (phi - plo)
        vel = rng.normal(size=3)
        d = np.linalg.norm(pts - goal, axis=1) * (np.linalg.norm(pts - centre, axis=1) - RADIUS)
        largest = max(largest, float(np.max(1.0 / d - 1.0 - np.log(params[:, 0]))))
        try:
            b = _bound(lo, hi, plo, phi, goal, centre, vel, cfg, kind)
        except S.Unbounded:
            continue
        bounded += 1
        exact = _exact(pts, goal, centre, vel, params, cfg)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), trial
    assert bounded >= 20
    assert largest > 20.0  # the exponent of 1/ρ far past the ranges the random boxes elsewhere reach


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_over_a_box_across_the_goal_ball_the_bound_holds_every_point_still_flying(kind):
    """goal_floor r: the bound is over the box's points at least r from the goal (the others have
    ended). Boxes straddling the sphere |p - goal| = r: every sampled point outside it inside the
    bound, and such points exist between r and 2r."""
    rng = np.random.default_rng(22)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    centre, vel = goal + np.array([0.0, 4.0, 0.0]), np.zeros(3)
    r = cfg.goal_radius
    near = 0
    for trial in range(30):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        pos_c = goal + u * r * rng.uniform(0.9, 1.3)
        w = r * rng.uniform(0.2, 0.6)
        lo, hi = pos_c - w, pos_c + w
        pts = lo + rng.random((2000, 3)) * (hi - lo)
        pts = pts[np.linalg.norm(pts - goal, axis=1) >= r]
        near += int(np.any(np.linalg.norm(pts - goal, axis=1) < 2 * r))
        plo = np.array([0.5, 0.5, 0.5])
        phi = plo + 0.2
        params = plo + rng.random((len(pts), 3)) * (phi - plo)
        try:
            b = _bound(lo, hi, plo, phi, goal, centre, vel, cfg, kind, goal_floor=r)
        except S.Unbounded:
            continue
        exact = _exact(pts, goal, centre, vel, params, cfg)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), trial
    assert near >= 20


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_the_speed_clip_is_decided_per_row_in_a_batch(kind):
    """Two boxes in one batch, one wholly under max_speed and a small one wholly over it: the clip
    is the identity on the first only, and both rows' bounds hold their own points (a shortcut
    taken for the whole batch because one row is under the cap would leave the other unclipped)."""
    import dataclasses

    rng = np.random.default_rng(23)
    base = EnvConfig()
    goal = np.asarray(base.goal)
    centre, vel = np.array([5.0, 5.0, 5.0]), np.array([0.3, -0.2, 0.1])
    params = np.array([1.0, 1.5, 0.5])
    unclipped = dataclasses.replace(base, max_speed=1e3)  # the config's largest cap: the identity here
    checked = 0
    for _ in range(60):
        cs = [centre + rng.normal(size=3) * 3.0 for _ in range(2)]
        if min(np.linalg.norm(c - centre) for c in cs) < RADIUS + 0.8:
            continue
        boxes = [(cs[0] - 0.2, cs[0] + 0.2), (cs[1] - 1e-4, cs[1] + 1e-4)]
        pts = [lo + rng.random((400, 3)) * (hi - lo) for lo, hi in boxes]
        speeds = [np.linalg.norm(_exact(p, goal, centre, vel, np.tile(params, (len(p), 1)), unclipped), axis=1)
                  for p in pts]  # fmt: skip
        cap = 0.9 * float(speeds[1].min())
        if not speeds[0].max() < 0.98 * cap:
            continue
        cfg = dataclasses.replace(base, max_speed=cap)
        box = Interval(np.stack([b[0] for b in boxes]), np.stack([b[1] for b in boxes]))
        par = [Interval(np.full(2, v), np.full(2, v)) for v in params]
        if kind == "affine":
            sym = Symbols()
            box, par = Aff.from_interval(box, sym), [Aff.from_interval(p, sym) for p in par]
        try:
            b = F.flow_velocity(box, goal, centre, vel, *par, RADIUS, cfg)
        except S.Unbounded:
            continue
        for row, p in enumerate(pts):
            exact = _exact(p, goal, centre, vel, np.tile(params, (len(p), 1)), cfg)
            assert np.all((b.lo[row] <= exact) & (exact <= b.hi[row])), row
        checked += 1
    assert checked >= 5
