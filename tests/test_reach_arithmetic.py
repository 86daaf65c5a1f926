"""`certify verify`'s arithmetic: every bound contains sampled exact values with zero tolerance (interval
and affine arithmetic, order reduction, the flow field, the kinematic limits, the actor)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from reach_samples import box_and_points, env_limited

from agents.checkpoint import load_policy
from certify.reach import flow_sets as F
from certify.reach import step_interval as S
from certify.reach.actor_bounds import ActorBounds
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval
from certify.reach.order_reduction import reduce_order
from envs import EnvConfig
from envs.flow_field import flow_velocity, limit_step

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_flow_field_bounds_contain_the_env_field_at_sampled_points(kind):
    rng = np.random.default_rng(1)
    cfg = EnvConfig()
    goal = np.asarray(cfg.goal)
    for trial in range(20):
        centre = rng.uniform(1, 9, 3)
        pos_c = centre + rng.normal(size=3) * 1.5
        pos_c += (pos_c - centre) / np.linalg.norm(pos_c - centre) * 1.7  # outside the sphere
        vel = rng.normal(size=3)
        w = 0.02 + 0.1 * rng.random()
        lo, hi, pts = box_and_points(rng, pos_c[None], w)
        plo = rng.uniform(0.1, 2.5, 3)
        phi = np.minimum(plo + rng.uniform(0, 0.5, 3), 3.0)
        params = plo + rng.random((len(pts), 3)) * (phi - plo)
        box = Interval(lo, hi)
        par = [Interval(plo[i:i + 1], phi[i:i + 1]) for i in range(3)]
        if kind == "affine":
            sym = Symbols()
            box, par = Aff.from_interval(box, sym), [Aff.from_interval(p, sym) for p in par]
        try:
            b = F.flow_velocity(box, goal, centre, vel, *par, 1.5, cfg)
        except S.Unbounded:
            continue
        exact = flow_velocity(pts[:, 0], goal, np.broadcast_to(centre, (len(pts), 1, 3)),
                              np.broadcast_to(vel, (len(pts), 1, 3)), params[:, 0], params[:, 1], params[:, 2],
                              np.full(3, 1.5), 1.0, cfg.attraction, cfg.upsilon, cfg.max_speed)  # fmt: skip
        assert np.all((b.lo <= exact) & (exact <= b.hi)), (trial, b, exact.min(0), exact.max(0))


def _turned_pair(rng, turn: float, w: float, kind: str):
    """(step box, previous-step box, sampled steps, sampled previous steps): a previous
    displacement near (0.06, 0.1, 0.02) and a step turned from it by `turn` radians, boxes of
    width w and w/2 (affine values on one Symbols for kind "affine")."""
    prev_c = rng.normal(size=3) * 0.1 + np.array([0.06, 0.1, 0.02])
    c, s = np.cos(turn), np.sin(turn)
    step_c = np.array([c * prev_c[0] - s * prev_c[1], s * prev_c[0] + c * prev_c[1], prev_c[2] + rng.normal() * 0.05])
    plo, phi, pp = box_and_points(rng, prev_c[None], w / 2)
    slo, shi, ss = box_and_points(rng, step_c[None], w)
    step, prev = Interval(slo, shi), Interval(plo, phi)
    if kind == "affine":
        sym = Symbols()
        step, prev = Aff.from_interval(step, sym), Aff.from_interval(prev, sym)
    return step, prev, ss, pp


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_limit_step_bounds_contain_the_env_limits_where_they_bind_and_where_not(kind):
    rng = np.random.default_rng(2)
    cfg = EnvConfig()
    binding = 0
    for trial in range(60):
        step, prev, ss, pp = _turned_pair(rng, rng.uniform(-0.5, 0.5), 0.001 + 0.01 * rng.random(), kind)
        try:
            b = S.limit_step(step, prev, cfg)
        except S.Unbounded:
            continue
        exact = env_limited(ss, pp, cfg, True)
        binding += int(np.any(np.abs(exact - ss[:, 0]) > 1e-9))
        assert np.all((b.lo <= exact) & (exact <= b.hi)), trial
        first = S.limit_step(step, None, cfg)  # the first step of an episode: no rate limits
        exact0 = env_limited(ss, pp, cfg, False)
        assert np.all((first.lo <= exact0) & (exact0 <= first.hi)), trial
    assert binding >= 10  # the clip paths were exercised, not only the identity


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_limit_step_bounds_contain_the_env_limits_on_turns_beyond_90_degrees(kind):
    """A commanded heading 90-170 degrees from the previous one, either way (the limit clips it
    to ±10 degrees; its side is the turn's sign): bounded from the step box's corners, and the
    bound holds every sampled pair; a turn whose range contains 180 degrees stays Unbounded."""
    rng = np.random.default_rng(5)
    cfg = EnvConfig()
    bounded = 0
    for trial in range(60):
        turn = rng.choice([-1.0, 1.0]) * rng.uniform(np.pi / 2, np.pi * 170 / 180)
        step, prev, ss, pp = _turned_pair(rng, turn, 0.001 + 0.005 * rng.random(), kind)
        try:
            b = S.limit_step(step, prev, cfg)
        except S.Unbounded:
            continue
        bounded += 1
        exact = env_limited(ss, pp, cfg, True)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), trial
    assert bounded >= 40


def _undirected_case(rng, kind: str, shape: str):
    """A previous displacement and a step box whose own direction cannot be bounded: its horizontal
    part around zero ("vertical") or pointing back along the previous one ("back")."""
    prev_c = rng.normal(size=3) * 0.1 + np.array([0.06, 0.1, 0.02])
    step_c = np.array([0.0, 0.0, rng.normal() * 0.1]) if shape == "vertical" else -prev_c + rng.normal(size=3) * 0.002
    w = 0.001 + 0.02 * rng.random()
    plo, phi, pp = box_and_points(rng, prev_c[None], w / 2)
    slo, shi, ss = box_and_points(rng, step_c[None], w)
    if shape == "vertical":
        ss[: len(ss) // 8, 0, :2] = 0.0  # exactly vertical steps: the env keeps the previous heading
    step, prev = Interval(slo, shi), Interval(plo, phi)
    if kind == "affine":
        sym = Symbols()
        step, prev = Aff.from_interval(step, sym), Aff.from_interval(prev, sym)
    return step, prev, ss, pp


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_limit_step_bounds_hold_where_the_steps_own_direction_is_unbounded(kind):
    """A step whose horizontal part may be zero, or that may point straight back (the turn's sign
    undecided): the rate limits still bound the result from the previous step alone (heading
    within ±m_t of it, climb within ±m_c), and every sampled pair lies inside; in a batch beside
    rows whose direction is known, each row gets the bound it gets alone."""
    rng = np.random.default_rng(11)
    cfg = EnvConfig()
    for trial in range(40):
        step, prev, ss, pp = _undirected_case(rng, kind, "vertical" if trial % 2 else "back")
        b = S.limit_step(step, prev, cfg)
        exact = env_limited(ss, pp, cfg, True)
        assert np.all((b.lo <= exact) & (exact <= b.hi)), trial
    # a batch of one undirected row between two directed ones
    rows = [_turned_pair(rng, 0.3, 0.004, "interval"), _undirected_case(rng, "interval", "back"),
            _turned_pair(rng, -0.2, 0.004, "interval")]  # fmt: skip
    alone = [S.limit_step(r[0], r[1], cfg) for r in rows]
    both = S.limit_step(Interval(np.concatenate([r[0].lo for r in rows]), np.concatenate([r[0].hi for r in rows])),
                        Interval(np.concatenate([r[1].lo for r in rows]), np.concatenate([r[1].hi for r in rows])), cfg)  # fmt: skip
    np.testing.assert_array_equal(both.lo, np.concatenate([a.lo for a in alone]))
    np.testing.assert_array_equal(both.hi, np.concatenate([a.hi for a in alone]))


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_near_vertical_steps_are_bounded_and_hold_the_envs_limited_step(kind):
    """A step and a previous step that may both be vertical (the climb limit is past 90°): no
    heading can be bounded, so the bound keeps the length and the climb (within ±10° of the
    previous one's) with any heading; beside a row that flies level, whose own bound is the
    directed one. Every sampled pair's limited step lies inside, boxes straddling the vertical
    and boxes just off it, climbing and descending."""
    rng = np.random.default_rng(11)
    cfg = EnvConfig()
    for prev_c, step_c in (([0.0, 0.0, 0.1], [0.0005, 0.0, 0.1]), ([0.001, -0.001, 0.1], [0.0, 0.0, 0.12]),
                           ([0.0, 0.0, -0.1], [0.0, 0.001, -0.09]), ([0.08, 0.06, 0.0], [0.07, 0.07, 0.01])):  # fmt: skip
        plo, phi, pp = box_and_points(rng, np.array([prev_c]), 0.002)
        slo, shi, ss = box_and_points(rng, np.array([step_c]), 0.002)
        st, pv = Interval(slo, shi), Interval(plo, phi)
        if kind == "affine":
            sym = Symbols()
            st, pv = Aff.from_interval(st, sym), Aff.from_interval(pv, sym)
        out = S.limit_step(st, pv, cfg)
        env = limit_step(ss[:, 0], pp[:, 0], np.ones(len(ss), bool), cfg.climb_angle_min, cfg.climb_angle_max, True,
                         cfg.max_turn_per_step, cfg.max_climb_change_per_step)  # fmt: skip
        assert np.all((out.lo[0] <= env) & (env <= out.hi[0])), (prev_c, step_c)


def test_the_climb_of_a_near_vertical_box_is_its_angle_from_the_origin():
    z = Interval(np.array([0.09, -0.11, 0.05]), np.array([0.11, -0.09, 0.06]))
    h = Interval(np.array([-1e-3, 0.0, 0.02]), np.array([2e-3, 1e-3, 0.03]))
    c = S.climb_range(z, h)
    rng = np.random.default_rng(2)
    for _ in range(500):
        zz = z.lo + rng.random(3) * (z.hi - z.lo)
        hh = np.maximum(h.lo, 0) + rng.random(3) * (h.hi - np.maximum(h.lo, 0))
        a = np.arctan2(zz, hh)
        assert np.all((c.lo <= a) & (a <= c.hi))
    assert c.hi[0] < np.pi / 2 + 0.05 and c.lo[1] > -np.pi / 2 - 0.02  # the steep rows stay near ±90°
    with pytest.raises(S.Unbounded):  # z may be 0 where h may be: no angle
        S.climb_range(Interval(np.array([-0.01]), np.array([0.01])), Interval(np.array([0.0]), np.array([0.01])))


def test_limits_inactive_means_the_env_leaves_the_step_unchanged():
    rng = np.random.default_rng(3)
    cfg = EnvConfig()
    seen = 0
    for _ in range(200):
        prev_c = np.array([0.07, 0.1, 0.02]) + rng.normal(size=3) * 0.01
        step_c = prev_c + rng.normal(size=3) * 0.01
        plo, phi, pp = box_and_points(rng, prev_c[None], 0.002)
        slo, shi, ss = box_and_points(rng, step_c[None], 0.002)
        if S.limits_inactive(Interval(slo, shi), Interval(plo, phi), cfg)[0]:
            seen += 1
            out = limit_step(ss[:, 0], pp[:, 0], np.ones(len(ss), bool), cfg.climb_angle_min, cfg.climb_angle_max,
                             True, cfg.max_turn_per_step, cfg.max_climb_change_per_step)  # fmt: skip
            np.testing.assert_allclose(out, ss[:, 0], atol=1e-15, rtol=1e-12)
    assert seen > 50


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_actor_bounds_contain_the_actor_as_the_closed_loop_evaluates_it(precision):
    from certify.reach.sampling import policy_for

    ab = ActorBounds(DDPG.actor, DDPG.env_config.goal, precision=precision)
    policy = policy_for(DDPG.actor, precision)
    rng = np.random.default_rng(4)
    centre, vel = np.array([5.0, 5.0, 5.0]), np.array([0.3, -0.2, 0.1])
    lo = rng.uniform(0, 9, (16, 3))
    hi = lo + rng.uniform(0.01, 0.3, (16, 3))
    box = Interval(lo, hi)
    iv = ab.bounds(box, centre, vel)
    aff = ab.affine(Aff.from_interval(box, Symbols()), centre, vel)
    for _ in range(100):
        x = lo + rng.random((16, 3)) * (hi - lo)
        obs = np.concatenate([np.asarray(DDPG.env_config.goal) - x, centre - x, np.broadcast_to(vel, x.shape)], 1)
        a = policy(obs)
        assert np.all((iv.lo <= a) & (a <= iv.hi))
        assert np.all((aff.lo <= a) & (a <= aff.hi))


def _random_aff(rng, sym, shape, lo=-2.0, hi=2.0):
    c = rng.uniform(lo, hi, shape)
    return Aff.from_interval(Interval(c - rng.uniform(0, 0.5, shape), c + rng.uniform(0, 0.5, shape)), sym)


def _values(x: Aff, eps: np.ndarray) -> np.ndarray:
    """x at the symbol values eps (n,), with its independent error at its extremes ±d."""
    G = x._pad(len(eps))
    return x.c + G @ eps


OPS = {
    "add": (lambda a, b: a + b, lambda a, b: a + b),
    "sub": (lambda a, b: a - b, lambda a, b: a - b),
    "mul": (lambda a, b: a * b, lambda a, b: a * b),
    "div": (lambda a, b: a / (b.sqr() + 0.5), lambda a, b: a / (b * b + 0.5)),
    "sqr": (lambda a, b: a.sqr(), lambda a, b: a * a),
    "sqrt": (lambda a, b: (a.sqr() + 0.1).sqrt(), lambda a, b: np.sqrt(a * a + 0.1)),
    "exp": (lambda a, b: a.exp(), np.exp),
    "log": (lambda a, b: (a.sqr() + 0.2).log(), lambda a, b: np.log(a * a + 0.2)),
    "recip": (lambda a, b: (a.sqr() + 0.3).reciprocal(), lambda a, b: 1 / (a * a + 0.3)),
    "atan": (lambda a, b: (a * b).atan(), lambda a, b: np.arctan(a * b)),
    "tanh": (lambda a, b: (a + b).tanh(), lambda a, b: np.tanh(a + b)),
    "sin": (lambda a, b: a.sin(), lambda a, b: np.sin(a)),
    "cos": (lambda a, b: (a * 2.0).cos(), lambda a, b: np.cos(2 * a)),
    "sin_wide": (lambda a, b: (a * 3.0).sin(), lambda a, b: np.sin(3 * a)),  # wide inputs: the range caps bind
    "cos_wide": (lambda a, b: (a * b * 3.0).cos(), lambda a, b: np.cos(3 * a * b)),
    "atan_wide": (lambda a, b: (a * b * 8.0).atan(), lambda a, b: np.arctan(8 * a * b)),
    "max": (lambda a, b: a.maximum(b), np.maximum),
    "clip": (lambda a, b: a.clip(-0.5, b), lambda a, b: np.minimum(np.maximum(a, -0.5), b)),
    "dependent": (lambda a, b: (a - a) + (a * 2.0 - a - a) + (b - a) - (b - a), lambda a, b: 0 * a),
}


@pytest.mark.parametrize("op", sorted(OPS))
def test_affine_arithmetic_contains_every_exact_value_of_each_operation(op):
    rng = np.random.default_rng(5)
    f_aff, f_np = OPS[op]
    for _ in range(10):
        sym = Symbols()
        a, b = _random_aff(rng, sym, (32,)), _random_aff(rng, sym, (32,), 0.2, 2.0)
        out = f_aff(a, b)
        lo, hi = out.lo, out.hi
        for _ in range(200):
            eps = rng.choice([-1.0, 1.0], sym.n) if rng.random() < 0.3 else rng.uniform(-1, 1, sym.n)
            va, vb = _values(a, eps), _values(b, eps)
            exact = f_np(va, vb)
            assert np.all((lo <= exact) & (exact <= hi)), op
    if op == "dependent":
        assert np.all(out.hi - out.lo < 1e-12)  # x - x cancels: interval arithmetic would not


def test_bounded_functions_of_a_wide_input_stay_within_their_own_range():
    """sin, cos, tanh within [-1, 1] and atan within ±π/2 over an input 6 wide: the mean-value
    form alone overshoots (sin: ±9), which fed the rate limits' angles a range wider than the
    circle. The rule: an element's range lies within the function's interval bound over the
    input's range, or is at most 1.5x as wide."""
    sym = Symbols()
    x = Aff.from_interval(Interval(np.array([-3.0, 0.5, -2.0]), np.array([3.0, 6.5, 40.0])), sym)
    for f, g, bound in ((Aff.sin, Interval.sin, 1.0), (Aff.cos, Interval.cos, 1.0), (Aff.atan, Interval.atan, np.pi / 2),
                        (Aff.tanh, Interval.tanh, 1.0)):  # fmt: skip
        out, iv = f(x), g(x.interval())
        assert out.lo[0] >= -bound - 1e-12 and out.hi[0] <= bound + 1e-12, f.__name__
        inside = (out.lo >= iv.lo) & (out.hi <= iv.hi)
        assert np.all(inside | (out.hi - out.lo <= 1.5 * (iv.hi - iv.lo) * (1 + 1e-12))), f.__name__


def test_order_reduction_keeps_every_value_inside():
    rng = np.random.default_rng(6)
    sym = Symbols()
    a, b = _random_aff(rng, sym, (8, 3)), _random_aff(rng, sym, (8, 3))
    x, y = (a * b).exp(), a.sin() + b
    rx, ry = reduce_order([x, y], keep=4)
    for _ in range(300):
        eps = rng.uniform(-1, 1, sym.n)
        for orig, red in ((x, rx), (y, ry)):
            v = _values(orig, eps)
            assert np.all((red.lo <= v) & (v <= red.hi))


def test_interval_arithmetic_contains_sampled_values_of_periodic_and_monotone_functions():
    rng = np.random.default_rng(7)
    lo = rng.uniform(-10, 10, 500)
    hi = lo + rng.exponential(2.0, 500)
    x = Interval(lo, hi)
    pts = lo + rng.random((50, 500)) * (hi - lo)
    for f, g in ((x.cos(), np.cos), (x.sin(), np.sin), (x.atan(), np.arctan), (x.tanh(), np.tanh),
                 (x.sqr(), np.square), ((x.sqr() + 1).sqrt(), lambda p: np.sqrt(p * p + 1))):  # fmt: skip
        v = g(pts)
        assert np.all((f.lo <= v) & (v <= f.hi))


def test_a_clip_wholly_beyond_its_bound_keeps_the_rows_shape():
    """A maximum or minimum wholly on the bound's side is the bound itself: it must come back
    with the rows' shape (a scalar-shaped result broke the stacking of a climb clipped whole)."""
    x = Aff.from_interval(Interval(np.array([-2.0, -3.0]), np.array([-1.5, -2.5])), Symbols())
    y = x.clip(-1.0, 1.0)
    assert y.c.shape == (2,) and np.allclose(y.lo, -1.0, atol=1e-12) and np.allclose(y.hi, -1.0, atol=1e-12)
    z = x.maximum(0.5)
    assert z.c.shape == (2,) and np.allclose(z.lo, 0.5, atol=1e-12)


def test_the_float_rotations_angle_widens_a_heading_by_its_rounding_bound():
    """ref' = arctan2(sin ref, cos ref) is within 1e-15 + 4e-16|ref| of ref: every heading built
    on it is widened by that much on both sides (intervals and affine values alike)."""
    from certify.reach.step_interval import _with_angle_rounding

    ref = np.array([0.0, 1.0, -3.0])
    x = np.array([0.3, -1.2, 2.9])
    need = 1e-15 + 4e-16 * np.abs(ref)
    for head in (Interval(x, x), Aff.point(x, Symbols())):
        out = _with_angle_rounding(head, ref)
        assert np.all(out.lo <= x - need) and np.all(out.hi >= x + need)

