"""The IFDS flow field: geometry, limits, numerics, and the scalar twin against the batched code."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs import flow_field as ff
from envs import flow_field_scalar as fs

GOAL = np.array([10.0, 10.0, 5.5])


def unit_vectors(rng, n):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("axes,p", [((1.5, 1.5, 1.5), 1.0), ((1.0, 2.0, 0.7), 1.0), ((1.2, 0.8, 1.5), 2.0)])
def test_gamma_is_one_on_the_surface_and_clearance_zero(axes, p):
    rng = np.random.default_rng(0)
    axes = np.asarray(axes)
    u = unit_vectors(rng, 500)
    # the surface point along u: scale s with Γ(s·u) = 1
    s = np.sum((np.abs(u) / axes) ** (2 * p), axis=1) ** (-1 / (2 * p))
    surface = u * s[:, None]
    gamma, _, clearance = ff.superellipsoid(surface, axes, p)
    np.testing.assert_allclose(gamma, 1.0, atol=1e-12)
    np.testing.assert_allclose(clearance, 0.0, atol=1e-12)
    # and outside / inside have the signs they should
    _, _, out = ff.superellipsoid(surface * 1.1, axes, p)
    _, _, inn = ff.superellipsoid(surface * 0.9, axes, p)
    assert np.all(out > 0) and np.all(inn < 0)


def test_sphere_clearance_is_distance_minus_radius():
    rng = np.random.default_rng(1)
    delta = rng.uniform(-5, 5, (200, 3))
    _, _, c = ff.superellipsoid(delta, np.array([1.5, 1.5, 1.5]), 1.0)
    np.testing.assert_allclose(c, np.linalg.norm(delta, axis=1) - 1.5, atol=1e-12)


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(2)
    axes, p = np.array([1.2, 0.8, 1.5]), 2.0
    x = rng.uniform(-2, 2, (50, 3))
    _, grad, _ = ff.superellipsoid(x, axes, p)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g_plus, _, _ = ff.superellipsoid(x + e, axes, p)
        g_minus, _, _ = ff.superellipsoid(x - e, axes, p)
        np.testing.assert_allclose(grad[:, k], (g_plus - g_minus) / (2 * h), rtol=1e-5, atol=1e-6)


def _flow(pos, centres, vels, rho0=1.0, sigma0=1.5, theta=1.5, axes=(1.5, 1.5, 1.5), p=1.0, vmax=5.0):
    B = pos.shape[0]
    return ff.flow_velocity(
        pos, GOAL, centres, vels, np.full(B, rho0), np.full(B, sigma0), np.full(B, theta),
        np.asarray(axes), p, 1.0, 8.0, vmax,
    )  # fmt: skip


@pytest.mark.parametrize("n", [1, 2, 3, 8])
def test_far_from_every_obstacle_the_flow_tends_to_the_attractive_field(n):
    """IFDS modulation decays only polynomially: each term is at most Γ^(-1/(e·coef)) since
    ρ = ρ0·exp(1 - 1/x) <= e·ρ0 outside. Check that bound at every distance, and equality to 1e-9
    once it is negligible."""
    rng = np.random.default_rng(n)
    pos = rng.uniform(0, 10, (20, 3))
    attractive = -(pos - GOAL) / np.linalg.norm(pos - GOAL, axis=1, keepdims=True)
    rho0, sigma0 = 1.0, 1.5
    for dist in (10.0, 100.0, 1e3, 1e6, 1e60):
        centres = pos[:, None, :] + dist * unit_vectors(rng, 20 * n).reshape(20, n, 3)
        vels = rng.uniform(-2, 2, (20, n, 3))
        v = _flow(pos, centres, vels, rho0=rho0, sigma0=sigma0)
        gamma = np.min(np.sum(((pos[:, None, :] - centres) / 1.5) ** 2, axis=-1), axis=1)
        bound = gamma ** (-1 / (math.e * rho0)) + gamma ** (-1 / (math.e * sigma0)) + 2 * n * np.exp(-gamma / 8)
        err = np.linalg.norm(v - attractive, axis=1)
        assert np.all(err <= bound * (1 + 1e-9) + 1e-12), (dist, err.max(), bound.min())
    np.testing.assert_allclose(v, attractive, atol=1e-9)


def test_flow_is_finite_near_inside_and_at_the_centre_of_obstacles():
    rng = np.random.default_rng(3)
    B, n = 4000, 8
    centres = rng.uniform(0, 10, (B, n, 3))
    # positions on, just off, inside and exactly at obstacle centres, and at the goal
    j = rng.integers(0, n, B)
    base = centres[np.arange(B), j]
    scale = rng.choice([0.0, 1e-12, 0.5, 1.0 - 1e-15, 1.0, 1.0 + 1e-15, 1.0 + 1e-9, 1.2], B)
    pos = base + 1.5 * scale[:, None] * unit_vectors(rng, B)
    pos[:10] = GOAL
    vels = rng.uniform(-2, 2, (B, n, 3))
    for rho0, sigma0 in [(0.1, 0.1), (3.0, 3.0), (0.1, 3.0)]:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            v = _flow(pos, centres, vels, rho0=rho0, sigma0=sigma0, theta=0.1)
        assert np.all(np.isfinite(v))
        assert np.all(np.linalg.norm(v, axis=1) <= 5.0 + 1e-9)


def test_weights_sum_to_one_and_match_eq_a3_for_two_obstacles():
    rng = np.random.default_rng(4)
    gamma = rng.uniform(1.01, 50, (100, 2))
    w = ff.disturbance_weights(gamma)
    g = gamma - 1
    np.testing.assert_allclose(w[:, 0], g[:, 1] / (g[:, 0] + g[:, 1]), rtol=1e-12)
    gamma8 = rng.uniform(0.5, 50, (100, 8))
    np.testing.assert_allclose(ff.disturbance_weights(gamma8).sum(axis=1), 1.0, rtol=1e-12)


def test_weights_are_proportional_to_eq_a3_products():
    rng = np.random.default_rng(5)
    gamma = rng.uniform(1.01, 20, (30, 4))
    g = gamma - 1
    raw = np.array(
        [[np.prod([g[b, i] / (g[b, i] + g[b, m]) for i in range(4) if i != m]) for m in range(4)] for b in range(30)]
    )
    np.testing.assert_allclose(ff.disturbance_weights(gamma), raw / raw.sum(axis=1, keepdims=True), rtol=1e-10)


def test_repulsion_pushes_away_from_an_obstacle_in_the_way():
    pos = np.array([[5.0, 5.0, 5.0]])
    to_goal = (GOAL - pos[0]) / np.linalg.norm(GOAL - pos[0])
    centre = pos + 2.2 * to_goal  # obstacle straight ahead, 0.7 from its surface
    v = _flow(pos, centre[:, None, :], np.zeros((1, 1, 3)))
    assert np.dot(v[0], to_goal) < 1.0 - 1e-3  # slowed in the obstacle's direction


positions = st.tuples(*[st.floats(-3, 13, allow_nan=False)] * 3)


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 8),
    p=st.sampled_from([1.0, 2.0]),
    sphere=st.booleans(),
    params=st.tuples(st.floats(0.1, 3.0), st.floats(0.1, 3.0), st.floats(0.1, 3.0)),
)
def test_scalar_twin_equals_batched_flow(seed, n, p, sphere, params):
    rng = np.random.default_rng(seed)
    axes = (1.5, 1.5, 1.5) if sphere else tuple(rng.uniform(0.5, 2.0, 3))
    pos = rng.uniform(-1, 12, 3)
    centres = rng.uniform(0, 10, (n, 3))
    if rng.random() < 0.3:  # close to or inside an obstacle
        centres[0] = pos + rng.uniform(-1.6, 1.6, 3)
    vels = rng.uniform(-2, 2, (n, 3))
    rho0, sigma0, theta = params
    vb = _flow(pos[None], centres[None], vels[None], rho0, sigma0, theta, axes, p)[0]
    vs = fs.flow_velocity(
        tuple(pos), tuple(GOAL), [tuple(c) for c in centres], [tuple(v) for v in vels], rho0, sigma0, theta,
        axes, p, 1.0, 8.0, 5.0,
    )  # fmt: skip
    np.testing.assert_allclose(vs, vb, rtol=1e-9, atol=1e-9)
    gb, tb, cb = ff.superellipsoid((pos - centres), np.asarray(axes), p)
    for i in range(n):
        g, t, c = fs.superellipsoid(tuple(pos - centres[i]), axes, p)
        np.testing.assert_allclose([g, *t, c], [gb[i], *tb[i], cb[i]], rtol=1e-9, atol=1e-9)


def _angles(step):
    horiz = np.hypot(step[..., 0], step[..., 1])
    return np.arctan2(step[..., 1], step[..., 0]), np.arctan2(step[..., 2], horiz)


def test_limit_step_enforces_turn_climb_rate_and_climb_angle_and_keeps_length():
    rng = np.random.default_rng(6)
    B = 5000
    prev, step = rng.standard_normal((B, 3)), rng.standard_normal((B, 3))
    turn, climb_rate = math.radians(10), math.radians(10)
    lo, hi = -15 * math.pi / 36, 5 * math.pi / 9
    # a previous step that itself obeyed the climb-angle limit, as every step of a rollout does
    prev = ff.limit_step(prev, prev, np.zeros(B, bool), lo, hi, True, turn, climb_rate)
    out = ff.limit_step(step, prev, np.ones(B, bool), lo, hi, True, turn, climb_rate)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(step, axis=1), rtol=1e-12)
    h0, c0 = _angles(prev)
    h1, c1 = _angles(out)
    d_heading = np.abs(np.remainder(h1 - h0 + np.pi, 2 * np.pi) - np.pi)
    assert np.all(d_heading <= turn + 1e-9)
    assert np.all(np.abs(c1 - c0) <= climb_rate + 1e-9)
    assert np.all((c1 >= lo - 1e-12) & (c1 <= hi + 1e-12))
    # a step already inside every limit is left as it is
    small = ff.limit_step(prev * 0.5, prev, np.ones(B, bool), -math.pi / 2, math.pi / 2, True, turn, climb_rate)
    np.testing.assert_allclose(small, prev * 0.5, atol=1e-12)
    # scalar twin agrees
    for i in range(200):
        s = fs.limit_step(tuple(step[i]), tuple(prev[i]), lo, hi, True, turn, climb_rate)
        np.testing.assert_allclose(s, out[i], atol=1e-12)


def test_limit_step_without_history_only_limits_the_climb_angle():
    step = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    out = ff.limit_step(
        step, np.zeros((2, 3)), np.zeros(2, bool), -15 * math.pi / 36, 5 * math.pi / 9, True, 0.17, 0.17
    )
    _, climb = _angles(out)
    assert climb[0] == pytest.approx(-15 * math.pi / 36)
    np.testing.assert_allclose(out[1], step[1], atol=1e-15)
