"""Pins of the interval arithmetic (certify/reach/interval.py) on exactly representable endpoints:
each correctly rounded operation's result is the exact bound moved one ulp outward, each libm
function's LIBM_ULPS ulps, so a dropped or inward rounding, a swapped end or a wrong case is seen
at the last bit; plus containment of sampled points and the refusals."""

from __future__ import annotations

import numpy as np
import pytest

from certify.reach import interval as iv
from certify.reach.interval import Interval, Unbounded, hull, norm3, stack

DOWN, UP = -np.inf, np.inf


def _down(x, k=1):
    for _ in range(k):
        x = np.nextafter(x, DOWN)
    return x


def _up(x, k=1):
    for _ in range(k):
        x = np.nextafter(x, UP)
    return x


def _eq(a: Interval, lo, hi):
    np.testing.assert_array_equal(a.lo, np.asarray(lo, dtype=np.float64))
    np.testing.assert_array_equal(a.hi, np.asarray(hi, dtype=np.float64))


def test_rounding_helpers_move_exactly_k_ulps():
    assert iv.round_down(np.float64(1.0)) == _down(1.0) and iv.round_up(np.float64(1.0)) == _up(1.0)
    assert iv.round_down(np.float64(1.0), 3) == _down(1.0, 3) and iv.round_up(np.float64(-2.0), 2) == _up(-2.0, 2)


def test_add_sub_neg_are_exact_bounds_one_ulp_outward():
    a, b = Interval.of([1.0, -2.0], [2.0, 0.5]), Interval.of([3.0, 0.25], [4.0, 1.0])
    _eq(a + b, [_down(4.0), _down(-1.75)], [_up(6.0), _up(1.5)])
    _eq(a - b, [_down(-3.0), _down(-3.0)], [_up(-1.0), _up(0.25)])
    _eq(-a, [-2.0, -0.5], [-1.0, 2.0])
    _eq(1.0 + a, [_down(2.0), _down(-1.0)], [_up(3.0), _up(1.5)])
    _eq(5.0 - a, [_down(3.0), _down(4.5)], [_up(4.0), _up(7.0)])


def test_mul_takes_the_extreme_products_one_ulp_outward():
    a, b = Interval.of([-2.0, 1.0], [3.0, 2.0]), Interval.of([-1.0, -4.0], [0.5, -0.5])
    _eq(a * b, [_down(-3.0), _down(-8.0)], [_up(2.0), _up(-0.5)])
    _eq(2.0 * a, [_down(-4.0), _down(2.0)], [_up(6.0), _up(4.0)])


def test_reciprocal_and_division_and_their_refusal():
    a = Interval.of([2.0, -4.0], [4.0, -0.5])
    _eq(a.reciprocal(), [_down(0.25), _down(-2.0)], [_up(0.5), _up(-0.25)])
    q = Interval.of([1.0], [1.0]) / Interval.of([2.0], [4.0])
    assert q.lo[0] <= 0.25 and q.hi[0] >= 0.5 and q.lo[0] > 0.24 and q.hi[0] < 0.51
    r = 1.0 / Interval.of([2.0], [4.0])
    _eq(r, [_down(0.25, 2)], [_up(0.5, 2)])  # the reciprocal, then the product with the point 1: two roundings
    for bad in (Interval.of([-1.0], [1.0]), Interval.of([0.0], [1.0]), Interval.of([-1.0], [0.0])):
        with pytest.raises(Unbounded, match="contains 0"):
            bad.reciprocal()


def test_sqr_is_exact_with_zero_where_it_straddles():
    a = Interval.of([-3.0, 2.0, -4.0, 0.0], [2.0, 3.0, -1.0, 0.0])
    _eq(a.sqr(), [0.0, _down(4.0), _down(1.0), 0.0], [_up(9.0), _up(9.0), _up(16.0), _up(0.0)])


def test_sqrt_rounds_outward_and_refuses_negative_intervals():
    _eq(Interval.of([4.0, -1.0], [9.0, 16.0]).sqrt(), [_down(2.0), 0.0], [_up(3.0), _up(4.0)])
    with pytest.raises(Unbounded, match="negative"):
        Interval.of([-4.0], [-1.0]).sqrt()


def test_libm_functions_widen_by_libm_ulps():
    k = iv.LIBM_ULPS
    a = Interval.of([0.0, 1.0], [1.0, 2.0])
    _eq(a.exp(), [_down(1.0, k), _down(np.exp(1.0), k)], [_up(np.exp(1.0), k), _up(np.exp(2.0), k)])
    _eq(a.atan(), [_down(0.0, k), _down(np.arctan(1.0), k)], [_up(np.arctan(1.0), k), _up(np.arctan(2.0), k)])
    _eq(a.tanh(), [_down(0.0, k), _down(np.tanh(1.0), k)], [_up(np.tanh(1.0), k), _up(np.tanh(2.0), k)])
    _eq(Interval.of([1.0], [np.e]).log(), [_down(0.0, k)], [_up(np.log(np.e), k)])
    with pytest.raises(Unbounded, match="reaches 0"):
        Interval.of([0.0], [1.0]).log()
    assert Interval.of([-800.0], [-700.0]).exp().lo[0] == 0.0  # never below 0
    big = Interval.of([1e300], [1e308])
    assert big.tanh().hi[0] == 1.0 and big.atan().hi[0] <= np.pi / 2 + 1e-15 and (-big).atan().lo[0] >= -np.pi / 2 - 1e-15


def test_max_min_clip_and_hull_are_exact():
    a, b = Interval.of([-1.0, 2.0], [3.0, 5.0]), Interval.of([0.0, 1.0], [1.0, 6.0])
    _eq(a.maximum(b), [0.0, 2.0], [3.0, 6.0])
    _eq(a.minimum(b), [-1.0, 1.0], [1.0, 5.0])
    _eq(a.clip(0.0, 4.0), [0.0, 2.0], [3.0, 4.0])
    _eq(hull(a, b), [-1.0, 1.0], [3.0, 6.0])


@pytest.mark.parametrize("lo, hi", [(0.1, 0.2), (-0.5, 0.5), (3.0, 3.2), (2.0, 4.5), (-7.0, -6.0), (0.0, 7.0),
                                    (np.pi - 1e-9, np.pi + 1e-9), (-np.pi, 0.0), (1.0, 1.0)])  # fmt: skip
def test_cos_and_sin_contain_every_sampled_value_and_reach_their_extrema(lo, hi):
    a = Interval.of([lo], [hi])
    x = np.linspace(lo, hi, 20001)
    for f, g in ((Interval.cos, np.cos), (Interval.sin, np.sin)):
        r = f(a)
        v = g(x)
        assert r.lo[0] <= v.min() and v.max() <= r.hi[0]
        assert r.lo[0] >= max(v.min() - 1e-6, -1.0) and r.hi[0] <= min(v.max() + 1e-6, 1.0)  # and not much wider


def test_norm3_and_stack_and_indexing():
    box = Interval.of([[3.0, 0.0, 0.0], [-1.0, -1.0, -1.0]], [[3.0, 4.0, 0.0], [1.0, 1.0, 1.0]])
    n = norm3(box)
    assert n.lo[0] <= 3.0 and n.hi[0] >= 5.0 and n.lo[1] == 0.0 and n.hi[1] >= np.sqrt(3.0)
    assert n.hi[0] <= _up(5.0, 3) and n.lo[0] >= _down(3.0, 3)
    s = stack([Interval.of([1.0], [2.0]), Interval.of([3.0], [4.0])])
    _eq(s, [[1.0, 3.0]], [[2.0, 4.0]])
    _eq(box[1], [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])


def test_construction_refuses_inverted_or_nan_ends_and_contains_is_inclusive():
    with pytest.raises(ValueError, match="lo <= hi"):
        Interval.of([2.0], [1.0])
    with pytest.raises(ValueError, match="lo <= hi"):
        Interval.of([np.nan], [1.0])
    a = Interval.of([0.0], [1.0])
    assert a.contains(0.0)[0] and a.contains(1.0)[0] and not a.contains(1.0 + 1e-12)[0]
    assert a.contains(1.1, tol=0.2)[0] and not a.contains(-0.3, tol=0.2)[0]
    np.testing.assert_array_equal(a.width, [1.0])
    np.testing.assert_array_equal(a.mid, [0.5])
    p = Interval.point([2.0])
    _eq(p, [2.0], [2.0])


def test_random_operations_contain_their_sampled_results():
    rng = np.random.default_rng(0)
    lo = rng.uniform(-3, 3, (2, 400))
    w = rng.uniform(0, 2, (2, 400))
    a, b = Interval.of(lo[0], lo[0] + w[0]), Interval.of(lo[1] + 3.5, lo[1] + 3.5 + w[1])
    t = rng.uniform(size=(2, 400))
    xa, xb = lo[0] + t[0] * w[0], lo[1] + 3.5 + t[1] * w[1]
    for got, val in ((a + b, xa + xb), (a - b, xa - xb), (a * b, xa * xb), (a / b, xa / xb), (a.sqr(), xa * xa),
                     (a.exp(), np.exp(xa)), (a.tanh(), np.tanh(xa)), (a.atan(), np.arctan(xa)),
                     (b.log(), np.log(xb)), (b.sqrt(), np.sqrt(xb))):  # fmt: skip
        assert np.all(got.contains(val))


def test_the_libm_widening_is_four_ulps_and_intervals_are_immutable():
    import dataclasses

    assert iv.LIBM_ULPS == 4  # the stated assumption on the C library (module docstring)
    _eq(Interval.point([1.0]).exp(), [_down(np.exp(1.0), 4)], [_up(np.exp(1.0), 4)])
    a = Interval.of([1.0], [3.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.lo = np.zeros(1)


def test_width_mid_and_a_tolerance_below_the_lower_end():
    a = Interval.of([1.0], [3.0])
    np.testing.assert_array_equal(a.width, [2.0])
    np.testing.assert_array_equal(a.mid, [2.0])
    assert a.contains(0.9, tol=0.2)[0] and not a.contains(0.7, tol=0.2)[0]


def test_sqr_is_tight_away_from_zero_and_never_negative():
    _eq(Interval.of([0.5], [2.0]).sqr(), [_down(0.25)], [_up(4.0)])
    _eq(Interval.of([-2.0], [-0.5]).sqr(), [_down(0.25)], [_up(4.0)])
    assert Interval.point([1e-200]).sqr().lo[0] == 0.0  # the square underflows: 0, not -denormal


def test_sqrt_at_zero_and_log_of_a_negative_interval():
    _eq(Interval.of([-1.0], [0.0]).sqrt(), [0.0], [_up(0.0)])
    with pytest.raises(Unbounded, match="log of an interval that reaches 0"):
        Interval.of([-1.0], [2.0]).log()


def test_atan_and_tanh_saturate_soundly_and_tightly():
    r = Interval.of([-1e300], [1e300]).atan()
    # the real atan(∓1e300) lies beyond float(∓π/2) (which rounds π/2 down): the bounds must too
    assert r.lo[0] < -np.pi / 2 and r.hi[0] > np.pi / 2
    assert r.lo[0] >= _down(-np.pi / 2, 4) and r.hi[0] <= _up(np.pi / 2, 4)
    _eq(Interval.of([-1e3], [1e3]).tanh(), [-1.0], [1.0])  # clamped to the range, not 4 ulps beyond it


@pytest.mark.parametrize("lo, hi", [(0.9 * np.pi, 2.1 * np.pi), (-0.1, 1.5 * np.pi), (-1.1 * np.pi, 0.2)])
def test_cos_reaches_both_extrema_when_one_odd_and_one_even_multiple_of_pi_lie_inside(lo, hi):
    assert hi - lo < 2 * np.pi  # not the wide case: the parity logic alone must find both
    _eq(Interval.of([lo], [hi]).cos(), [-1.0], [1.0])


def test_cos_is_tight_without_an_interior_extremum_and_stays_in_its_range():
    r = Interval.of([0.1], [5.6]).cos()  # width 5.5 < 2π: π inside, neither 0 nor 2π
    assert r.lo[0] == -1.0 and r.hi[0] == _up(max(np.cos(0.1), np.cos(5.6)), 4)
    assert Interval.of([1e-9], [0.5]).cos().hi[0] == 1.0  # cos(1e-9) rounds to 1: clamped, not above
    assert Interval.of([np.pi + 1e-9], [np.pi + 0.5]).cos().lo[0] == -1.0


def test_stack_puts_the_new_axis_last_and_takes_a_single_part():
    a = Interval.of(np.zeros((2, 3)), np.ones((2, 3)))
    s = stack([a, a, a, a])
    assert s.lo.shape == (2, 3, 4)
    one = stack([Interval.of([1.0], [2.0])])
    _eq(one, [[1.0]], [[2.0]])


@pytest.mark.parametrize("lo", [0.0, np.pi], ids=["even-k", "odd-k"])
def test_cos_just_under_two_pi_wide_keeps_the_extremum_two_multiples_in(lo):
    # width < 2π (not "wide"), yet k_hi = k_lo + 2 through the test's margin: the extremum at
    # (k_lo + 1)·π lies inside and must be in the bound (an equality test would drop it)
    x = Interval(np.array([lo]), np.array([lo + 2 * np.pi - 1e-13]))
    c = x.cos()
    assert c.lo[0] == -1.0 and c.hi[0] == 1.0


def test_angle_near_holds_every_sampled_angle_and_refuses_only_what_it_cannot_bound():
    rng = np.random.default_rng(7)
    xlo = np.array([0.2, 0.5, -2.0, 3.0])  # boxes off the origin, two with x.lo inside (0, 1]
    ylo = np.array([-0.1, 0.6, 1.0, -0.5])
    x, y = Interval(xlo, xlo + 0.3), Interval(ylo, ylo + 0.2)
    ref = np.arctan2(y.mid, x.mid)
    ang = x.angle_near(y, ref)
    px = xlo + 0.3 * rng.random((2000, 4))
    py = ylo + 0.2 * rng.random((2000, 4))
    a = ref + np.remainder(np.arctan2(py, px) - ref + np.pi, 2 * np.pi) - np.pi
    assert np.all(ang.lo <= a) and np.all(a <= ang.hi)
    with pytest.raises(Unbounded, match="contains zero"):
        Interval(np.array([-0.1]), np.array([0.1])).angle_near(Interval(np.array([-0.1]), np.array([0.1])), np.zeros(1))
    with pytest.raises(Unbounded, match="wider than π"):  # a box beside the origin spanning more than a half-turn
        Interval(np.array([-1.0]), np.array([1.0])).angle_near(Interval(np.array([1e-12]), np.array([1.0])), np.full(1, np.pi / 2))



def test_angle_near_bounds_a_box_left_of_the_origin_whose_y_range_straddles_zero():
    # x wholly negative, y across 0: the box misses the origin (its angles cross ±π), so it is bounded,
    # not refused as a box holding the origin
    x, y = Interval(np.array([-0.3]), np.array([-1e-3])), Interval(np.array([-0.1]), np.array([0.1]))
    out = x.angle_near(y, np.array([np.pi]))
    px, py = np.linspace(-0.3, -1e-3, 41)[:, None], np.linspace(-0.1, 0.1, 41)[None, :]
    a = np.pi + np.remainder(np.arctan2(py, px), 2 * np.pi) - np.pi
    assert out.lo[0] <= a.min() and a.max() <= out.hi[0] and out.hi[0] - out.lo[0] < np.pi


def test_an_unbounded_error_names_the_rows_of_its_mask_and_none_for_a_scalar():
    assert Unbounded("x", np.array([True, False, True])).rows.tolist() == [True, False, True]
    assert Unbounded("x", np.array([[False, True], [False, False]])).rows.tolist() == [True, False]
    assert Unbounded("x", np.True_).rows is None and Unbounded("x").rows is None
