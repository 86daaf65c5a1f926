"""`certify verify`'s flow-field bounds where the affine forms used to give up (a reciprocal of a
value containing 0): over the obstacle's vertical axis, and where the product d_goal·clearance's
affine form loses its sign; and the set protocol's `replaced`. Zero tolerance, as
tests/test_reach_arithmetic.py."""

from __future__ import annotations

import numpy as np
import pytest

from certify.reach import flow_sets as F
from certify.reach import step_interval as S
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval
from envs import EnvConfig
from envs.flow_field import flow_velocity


def _env_field(pts, centre, vel, params, cfg):
    """The env's field at sampled points (N, 3) with parameters (N, 3), one obstacle of radius 1.5."""
    n = len(pts)
    return flow_velocity(pts, np.asarray(cfg.goal), np.broadcast_to(centre, (n, 1, 3)), np.broadcast_to(vel, (n, 1, 3)),
                         params[:, 0], params[:, 1], params[:, 2], np.full(3, 1.5), 1.0, cfg.attraction, cfg.upsilon,
                         cfg.max_speed)  # fmt: skip


def _boxes(lo, hi, kind, params_lo, params_hi):
    """The position box and parameter boxes as values of `kind` (affine: on one Symbols)."""
    box = Interval(lo[None], hi[None])
    par = [Interval(params_lo[i : i + 1], params_hi[i : i + 1]) for i in range(3)]
    if kind == "affine":
        sym = Symbols()
        box, par = Aff.from_interval(box, sym), [Aff.from_interval(p, sym) for p in par]
    return box, par


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_flow_field_bounds_hold_over_boxes_across_the_obstacles_vertical_axis(kind):
    # over or under the centre the normal's horizontal direction turns through every heading:
    # the bound must hold there (it used to end the tube: a reciprocal of a value containing 0)
    rng = np.random.default_rng(11)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    bounded = 0
    for trial in range(24):
        centre = rng.uniform(2, 8, 3)
        up = rng.choice([-1.0, 1.0]) * rng.uniform(1.8, 4.0)
        w = rng.uniform(0.01, 0.3)
        lo = centre + np.array([-w * rng.random(), -w * rng.random(), up - 0.05])
        hi = centre + np.array([w * rng.random(), w * rng.random(), up + 0.05])
        if trial % 4 == 0:  # one corner on the axis itself
            lo[:2] = centre[:2]
        pts = np.concatenate(
            [lo + rng.random((600, 3)) * (hi - lo), np.array([[*centre[:2], lo[2]], [*centre[:2], hi[2]]])]
        )
        vel = rng.normal(size=3)
        plo = rng.uniform(0.1, 2.5, 3)
        phi = np.minimum(plo + rng.uniform(0, 0.5, 3), 3.0)
        params = plo + rng.random((len(pts), 3)) * (phi - plo)
        box, par = _boxes(lo, hi, kind, plo, phi)
        b = F.flow_velocity(box, goal, centre, vel, *par, 1.5, cfg)  # no Unbounded: the direction is bounded
        bounded += 1
        exact = _env_field(pts, centre, vel, params, cfg)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), (trial, b, exact.min(0), exact.max(0))
    assert bounded == 24


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_replaced_elements_hold_the_given_range_and_the_others_are_unchanged(kind):
    rng = np.random.default_rng(12)
    lo = rng.normal(size=(5, 3))
    box = Interval(lo, lo + rng.random((5, 3)))
    v = Aff.from_interval(box, Symbols()) if kind == "affine" else box
    v = v * v + v  # a value with dependencies
    mask = rng.random((5, 3)) < 0.5
    out = v.replaced(mask, -2.0, 3.0)
    assert np.all(out.lo[mask] <= -2.0) and np.all(out.hi[mask] >= 3.0)
    assert np.all(out.hi[mask] - out.lo[mask] <= 5.0 + 1e-9)
    assert np.allclose(out.lo[~mask], v.lo[~mask]) and np.allclose(out.hi[~mask], v.hi[~mask])


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_flow_field_bounds_hold_where_the_products_affine_form_loses_its_sign(kind):
    # d_goal·clearance > 0 feeds a reciprocal; wide, dependent boxes near the surface make the
    # product's affine range reach 0, its factors' ranges' product does not
    rng = np.random.default_rng(14)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    for trial in range(16):
        centre = rng.uniform(2, 8, 3)
        direction = rng.normal(size=3)
        pos_c = centre + direction / np.linalg.norm(direction) * rng.uniform(1.9, 2.6)
        w = rng.uniform(0.15, 0.35)
        lo, hi = pos_c - w, pos_c + w
        pts = lo + rng.random((600, 3)) * (hi - lo)
        vel = rng.normal(size=3)
        par = [Interval(np.array([2.9]), np.array([3.0])), Interval(np.array([2.9]), np.array([3.0])),
               Interval(np.array([0.6]), np.array([0.8]))]  # fmt: skip
        params = np.column_stack(
            [rng.uniform(2.9, 3.0, len(pts)), rng.uniform(2.9, 3.0, len(pts)), rng.uniform(0.6, 0.8, len(pts))]
        )
        box = Interval(lo[None], hi[None])
        if kind == "affine":
            sym = Symbols()
            box, par = Aff.from_interval(box, sym), [Aff.from_interval(p, sym) for p in par]
        try:
            b = F.flow_velocity(box, goal, centre, vel, *par, 1.5, cfg)
        except S.Unbounded as e:  # a box on the surface has no bound; nothing else may end it
            assert "reaches the obstacle" in str(e), (trial, e)
            continue
        exact = _env_field(pts, centre, vel, params, cfg)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), (trial, b, exact.min(0), exact.max(0))


def test_obstacle_powers_hold_where_the_products_affine_form_loses_its_sign():
    # F._powers' 1/Γ^(1/ρ) and 1/Γ^(1/σ) over boxes whose d_goal·clearance affine form reaches 0:
    # the fallback's lower end must be the product of the factors' lower ends, and no higher
    from envs.flow_field import _inverse_power, superellipsoid

    rng = np.random.default_rng(15)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    lost = 0
    for trial in range(40):
        centre = rng.uniform(2, 8, 3)
        direction = rng.normal(size=3)
        if trial % 2:  # the obstacle between the box and the goal: one corner nearest to both
            direction = (centre - goal) + 0.1 * direction
        pos_c = centre + direction / np.linalg.norm(direction) * rng.uniform(1.8, 2.6)
        w = rng.uniform(0.15, 0.35)
        lo, hi = pos_c - w, pos_c + w
        corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])
        pts = np.concatenate([lo + rng.random((3000, 3)) * (hi - lo), corners])
        sym = Symbols()
        box = Aff.from_interval(Interval(lo[None], hi[None]), sym)
        rho = Aff.from_interval(Interval(np.array([2.9]), np.array([3.0])), sym)
        try:
            gamma, _, clearance = F._shape(box, centre, 1.5)
        except S.Unbounded:
            continue
        d_goal = F._goal_distance(box - goal, 0.0)
        lost += int(np.any((d_goal * clearance).lo <= 0))
        f_rho, _ = F._powers(d_goal, gamma, clearance, rho, rho, 0.0)
        g, _, c = superellipsoid(pts[:, None, :] - centre, np.full(3, 1.5), 1.0)
        d = np.linalg.norm(pts - goal, axis=1)[:, None]
        log_g = np.maximum(np.log(np.maximum(g, 1e-300)), F.LOG_GAMMA_FLOOR)
        for r in (2.9, 3.0):
            exact = _inverse_power(log_g, np.full((len(pts), 1), np.log(r)), 1.0 / (d * c))[:, 0]
            assert np.all((f_rho.lo[0] <= exact) & (exact <= f_rho.hi[0])), (trial, f_rho, exact.min(), exact.max())
    assert lost >= 1  # the case this pins was reached


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_flow_field_bounds_hold_beside_the_axis_where_the_direction_is_nearly_a_unit_axis(kind):
    # boxes just off the axis (|t_xy| > 0 on the box, t mostly along x): the direction's entries
    # reach ±1 there, and the cut to [-1, 1] of their quotient's bound must not cut more
    rng = np.random.default_rng(16)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    for trial in range(16):
        centre = rng.uniform(2, 8, 3)
        off = rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 0.2)
        up = rng.choice([-1.0, 1.0]) * rng.uniform(1.8, 3.0)
        lo = centre + np.array([off - 0.005 * np.sign(off), -0.002, up - 0.05])
        hi = centre + np.array([off + 0.005 * np.sign(off), 0.002, up + 0.05])
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        pts = lo + rng.random((2000, 3)) * (hi - lo)
        vel = rng.normal(size=3)
        theta_small = np.array([2.0, 2.5, 0.2])  # θ small: cos θ·c_y, sin θ·n_z·c_x
        box, par = _boxes(lo, hi, kind, theta_small, theta_small)
        b = F.flow_velocity(box, goal, centre, vel, *par, 1.5, cfg)
        exact = _env_field(pts, centre, vel, np.broadcast_to(theta_small, (len(pts), 3)), cfg)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), (trial, b, exact.min(0), exact.max(0))
