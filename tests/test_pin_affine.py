"""Pins of the affine arithmetic's soundness where a cap cannot hide a wrong remainder: each
unary function and product over random boxes, then minus a multiple of its own input, composed
with another function, and multiplied by a dependent form, must contain every sampled value (zero
tolerance). A 1-D range alone is not enough: `_within` replaces a too-wide form by the function's
interval bound, which still contains the samples; f(x) - k·x keeps the dependence and so exposes a
remainder that is too small (the review's planted bug: the mean-value remainder from the upper end
of f'(X) only; tanh(x) - x then escaped its bound by 0.29)."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval, Unbounded

UNARY = {
    "tanh": (lambda a: a.tanh(), np.tanh, None),
    "atan": (lambda a: a.atan(), np.arctan, None),
    "sin": (lambda a: a.sin(), np.sin, None),
    "cos": (lambda a: a.cos(), np.cos, None),
    "exp": (lambda a: a.exp(), np.exp, (-6.0, 4.0)),
    "sqrt": (lambda a: a.sqrt(), np.sqrt, (0.0, 9.0)),
    "log": (lambda a: a.log(), np.log, (1e-3, 9.0)),
    "reciprocal": (lambda a: a.reciprocal(), lambda x: 1.0 / x, (0.05, 9.0)),
    "sqr": (lambda a: a.sqr(), np.square, None),
}


def _boxes(rng, n: int, domain):
    """n random 1-element rows: centres over the domain (or around 0, so inflections and the
    mean-value form's branch are hit), radii from tiny to wide."""
    lo_d, hi_d = domain if domain is not None else (-3.0, 3.0)
    c = rng.uniform(lo_d, hi_d, n)
    r = np.exp(rng.uniform(np.log(1e-3), np.log(2.0), n))
    lo, hi = np.maximum(c - r, lo_d), np.minimum(c + r, hi_d)
    if domain is None:  # half of them straddle 0, where tanh/atan take the mean-value form
        half = n // 2
        lo[:half], hi[:half] = -r[:half] * rng.uniform(0.2, 1, half), r[:half] * rng.uniform(0.2, 1, half)
    return lo, hi


def _samples(rng, lo, hi, m: int = 256):
    t = np.concatenate([np.zeros(1), np.ones(1), rng.random(m - 2)])  # both ends and inside
    return lo[:, None] + (hi - lo)[:, None] * t[None, :]


def _contains(form: Aff, values: np.ndarray) -> np.ndarray:
    return (form.lo[:, None] <= values) & (values <= form.hi[:, None])


@pytest.mark.parametrize("name", sorted(UNARY))
@pytest.mark.parametrize("k", [0.0, 1.0, -1.0, 0.5, 2.0])
def test_f_of_x_minus_k_x_contains_every_sample(name, k):
    """f(x) - k·x: the dependence on x is kept, so no interval cap can cover a remainder too small."""
    f_aff, f_np, domain = UNARY[name]
    rng = np.random.default_rng(zlib.crc32(f"{name}{k}".encode()))
    lo, hi = _boxes(rng, 300, domain)
    sym = Symbols()
    x = Aff.from_interval(Interval(lo, hi), sym)
    try:
        y = f_aff(x) - x.scale(k)
    except Unbounded:
        pytest.skip(f"{name}: a box the form cannot bound")
    xs = _samples(rng, lo, hi)
    ok = _contains(y, f_np(xs) - k * xs)
    assert ok.all(), f"{name}(x) - {k}x escapes on {np.count_nonzero(~ok.all(axis=1))} of {len(lo)} boxes"


@pytest.mark.parametrize("outer,inner", [("tanh", "sin"), ("atan", "sqr"), ("exp", "tanh"), ("sin", "atan"),
                                         ("sqrt", "exp"), ("cos", "tanh"), ("tanh", "tanh")])  # fmt: skip
def test_compositions_contain_every_sample(outer, inner):
    (fo, fo_np, _), (fi, fi_np, _) = UNARY[outer], UNARY[inner]
    rng = np.random.default_rng(zlib.crc32(f"{outer}{inner}".encode()))
    lo, hi = _boxes(rng, 200, (-2.0, 2.0))
    x = Aff.from_interval(Interval(lo, hi), Symbols())
    y = fo(fi(x)) - x.scale(0.7)
    xs = _samples(rng, lo, hi)
    assert _contains(y, fo_np(fi_np(xs)) - 0.7 * xs).all()


@pytest.mark.parametrize("name", ["tanh", "atan", "sin", "exp", "sqr"])
def test_a_product_of_dependent_forms_contains_every_sample(name):
    f_aff, f_np, domain = UNARY[name]
    rng = np.random.default_rng(len(name))
    lo, hi = _boxes(rng, 200, domain if domain else (-2.0, 2.0))
    x = Aff.from_interval(Interval(lo, hi), Symbols())
    y = x * f_aff(x) - f_aff(x) + x
    xs = _samples(rng, lo, hi)
    assert _contains(y, xs * f_np(xs) - f_np(xs) + xs).all()


def test_two_inputs_sharing_symbols_keep_their_difference_exact_and_sound():
    """x - y + (x·y) over a 2-D box: the shared symbols cancel where they should, and the bilinear
    term's remainder still covers every sampled corner and interior point."""
    rng = np.random.default_rng(11)
    lo = rng.uniform(-2, 1, (100, 2))
    hi = lo + rng.uniform(0.01, 2, (100, 2))
    v = Aff.from_interval(Interval(lo, hi), Symbols())
    x, y = v[:, 0], v[:, 1]
    z = (x - y) + x * y - (x - y)
    t = rng.random((100, 2, 300))
    pts = lo[:, :, None] + (hi - lo)[:, :, None] * t
    vals = pts[:, 0] * pts[:, 1]
    assert _contains(z, vals).all()
    d = (x - x).interval()
    assert np.all(d.lo <= 0) and np.all(d.hi >= 0) and np.all(d.hi - d.lo < 1e-12)


def test_rows_are_bounded_each_by_its_own_form_whatever_the_rows_beside_it():
    """One row straddling 0 (mean-value form) beside one that does not (Chebyshev form): each row's
    bound is the one it has alone, and both are sound."""
    lo, hi = np.array([-0.7, 0.3]), np.array([0.8, 1.9])
    both = Aff.from_interval(Interval(lo, hi), Symbols())
    y = both.tanh() - both
    for i in range(2):
        alone = Aff.from_interval(Interval(lo[i:i + 1], hi[i:i + 1]), Symbols())
        ya = alone.tanh() - alone
        assert np.allclose([y.lo[i], y.hi[i]], [ya.lo[0], ya.hi[0]], rtol=1e-12, atol=1e-15)
    xs = _samples(np.random.default_rng(0), lo, hi)
    assert _contains(y, np.tanh(xs) - xs).all()


def test_intersect_with_wider_keeps_a_form_whose_range_overshoots_by_less_than_that_factor():
    """Aff.intersect(lo, hi, wider=w): an element leaving [lo, hi] is replaced only if its range is
    more than w times as wide as [lo, hi]; otherwise the value itself (its dependency) is kept."""
    from certify.reach.affine import Aff, Symbols
    from certify.reach.interval import Interval

    x = Aff.from_interval(Interval(np.array([[-1.2]]), np.array([[1.2]])), Symbols())
    assert x.intersect(-1.0, 1.0, wider=2.0) is x  # 2.4 wide against 2: kept
    cut = x.intersect(-1.0, 1.0)  # wider 0: any overshoot is cut
    assert cut is not x and cut.lo[0, 0] >= -1.0 - 1e-12 and cut.hi[0, 0] <= 1.0 + 1e-12
    assert x.intersect(-0.5, 0.5, wider=2.0) is not x  # 2.4 wide against 1: replaced
