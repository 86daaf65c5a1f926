"""Pins of the affine values' column layout (certify/reach/symbol_columns.py: a value keeps the
columns of the symbols it has, not one per symbol allocated) and of the Unbounded rows that spare
the verifier its halving search (certify/reach/step_interval._unbounded_rows)."""

from __future__ import annotations

import numpy as np
import pytest

from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval, Unbounded
from certify.reach.step_interval import _halving, _unbounded_rows
from certify.reach.symbol_columns import positions, spread, union


def _box(rng, sym, shape):
    c = rng.uniform(-1, 1, shape)
    return Aff.from_interval(Interval(c - rng.uniform(0.01, 0.3, shape), c + rng.uniform(0.01, 0.3, shape)), sym)


def _at(x: Aff, eps: np.ndarray) -> np.ndarray:
    return x.c + x._pad(len(eps)) @ eps


def test_a_fresh_box_holds_only_its_own_columns_and_a_constant_none():
    sym = Symbols()
    _box(np.random.default_rng(0), sym, (4, 3))
    b = _box(np.random.default_rng(1), sym, (4, 3))
    assert b.cols.tolist() == [3, 4, 5] and b.G.shape == (4, 3, 3)
    assert Aff.point(np.ones((4, 3)), sym).G.shape == (4, 3, 0)


def test_values_on_disjoint_columns_combine_exactly_at_every_symbol_value():
    """x + y, x·y, x - y for values whose columns interleave (each a gap the other fills):
    every sampled symbol vector's exact value inside, and the linear ones exact to rounding,
    so a coefficient spread onto the wrong column turns this red."""
    rng = np.random.default_rng(2)
    sym = Symbols()
    a, b, c = _box(rng, sym, (16, 3)), _box(rng, sym, (16, 3)), _box(rng, sym, (16, 3))
    x = (a * 1.5).sqr() + c  # columns of a, its square's fresh ones, c's
    y = b.tanh() - a  # b's, tanh's fresh ones, a's: a gap where c and x's fresh symbols sit
    assert not np.array_equal(x.cols, y.cols)
    for _ in range(200):
        eps = rng.uniform(-1, 1, sym.n)
        vx, vy = _at(x, eps), _at(y, eps)
        for out, exact in ((x + y, vx + vy), (x - y, vx - vy), (x * y, vx * vy)):
            assert np.all((out.lo <= exact) & (exact <= out.hi))
        lin = x + y
        assert np.allclose(_at(lin, eps), vx + vy, rtol=0, atol=1e-12)
        assert np.allclose(_at(x - y, eps), vx - vy, rtol=0, atol=1e-12)


def test_spread_places_each_column_and_zeros_the_others():
    G = np.arange(6.0).reshape(2, 3)
    out = spread(G, np.array([1, 4, 7]), np.array([0, 1, 2, 4, 7, 9]))
    assert out.tolist() == [[0, 0, 0, 1, 2, 0], [0, 3, 0, 4, 5, 0]]
    run = spread(G, np.array([2, 3, 4]), np.array([0, 2, 3, 4]))  # a contiguous run: a slice
    assert run.tolist() == [[0, 0, 1, 2], [0, 3, 4, 5]]
    assert spread(G, np.array([1, 2, 3]), np.array([1, 2, 3])) is G
    gaps = spread(G, np.array([0, 2, 4]), np.arange(5))  # two gaps: no run, whatever two of it look like
    assert gaps.tolist() == [[0, 0, 1, 0, 2], [3, 0, 4, 0, 5]]
    assert union([np.array([1, 5]), np.array([2, 5, 8]), np.array([], dtype=int)]).tolist() == [1, 2, 5, 8]
    pos, has = positions(np.array([2, 5, 8]), np.array([5, 6, 8, 1]))
    assert has.tolist() == [True, False, True, False] and pos[has].tolist() == [1, 2]


def test_the_dense_layout_and_the_coefficients_of_named_symbols():
    sym = Symbols()
    rng = np.random.default_rng(3)
    _box(rng, sym, (2, 3))
    b = _box(rng, sym, (2, 3))  # columns 3..5
    dense = b._pad(sym.n)
    assert dense.shape == (2, 3, 6) and np.all(dense[..., :3] == 0)
    assert np.array_equal(dense[..., 3:], b.G)
    co = b.coefficients(np.array([4, 0]))
    assert np.array_equal(co[..., 0], b.G[..., 1]) and np.all(co[..., 1] == 0)


def test_an_elementwise_choice_keeps_each_sources_own_radius():
    rng = np.random.default_rng(4)
    sym = Symbols()
    a = _box(rng, sym, (8, 3)).exp()
    b = _box(rng, sym, (8, 3)).sqr()
    pick = rng.random((8, 3)) < 0.5
    both = Aff.where(pick, a, b)
    np.testing.assert_array_equal(both.rad, np.where(pick, a.rad, b.rad))
    for _ in range(100):
        eps = rng.uniform(-1, 1, sym.n)
        v = np.where(pick, _at(a, eps), _at(b, eps))
        assert np.all((both.lo <= v) & (v <= both.hi))


def test_a_fresh_symbol_on_values_of_another_computation_is_refused():
    s1, s2 = Symbols(), Symbols()
    rng = np.random.default_rng(5)
    x = _box(rng, s1, (2,))
    _box(rng, s1, (2,))
    y = Aff(x.c, x.G, x.d, s2, x.cols)  # symbol 0 of s1 carried onto s2, which allocates 0 again
    with pytest.raises(ValueError, match="different Symbols"):
        y.sqr()


# -- the rows an Unbounded names ------------------------------------------------------------------


def _failing_on(bad: set[int], named: bool):
    calls = []

    def fn(rows):
        calls.append(rows.size)
        hit = np.array([r in bad for r in rows])
        if hit.any():
            raise Unbounded("x", hit if named else None)

    return fn, calls


@pytest.mark.parametrize("named", [True, False])
def test_the_failing_rows_are_found_exactly_with_or_without_their_names(named):
    bad = {3, 17, 18, 40}
    fn, calls = _failing_on(bad, named)
    try:
        fn(np.arange(64))
    except Unbounded as e:
        first = e
    assert _unbounded_rows(fn, 64, first).tolist() == sorted(bad)
    # named: the first run, then one on the rest; unnamed: the halving's many runs
    assert len(calls) == 2 if named else len(calls) > 8
    assert _halving(fn, np.arange(64)) == sorted(bad)


def test_an_error_that_names_part_of_the_rows_is_finished_by_halving():
    """Rows failing a second, unnamed test after the named ones are set aside."""
    named, unnamed = {5}, {9, 30}

    def fn(rows):
        hit = np.isin(rows, list(named))
        if hit.any():
            raise Unbounded("named", hit)
        if np.isin(rows, list(unnamed)).any():
            raise Unbounded("unnamed")

    try:
        fn(np.arange(40))
    except Unbounded as e:
        assert _unbounded_rows(fn, 40, e).tolist() == [5, 9, 30]


def test_an_error_on_part_of_a_batch_names_the_batch_rows():
    e = Unbounded("x", np.array([[True, False], [False, False], [False, True]]))
    assert e.rows.tolist() == [True, False, True]
    up = e.at(np.array([1, 4, 6]), 8)
    assert np.flatnonzero(up.rows).tolist() == [1, 6]
    assert Unbounded("x").at(np.array([0]), 3).rows is None


def test_a_union_whose_first_list_is_empty_keeps_every_other_column():
    empty = np.array([], dtype=np.int64)
    assert union([empty, np.array([1, 5]), np.array([2, 8])]).tolist() == [1, 2, 5, 8]
    assert union([empty, np.array([3, 4])]).tolist() == [3, 4]
    assert union([empty, empty]).size == 0


def test_positions_of_symbols_beyond_the_last_column_are_absent():
    pos, has = positions(np.array([2, 5, 8]), np.array([9, 8, 0]))
    assert has.tolist() == [False, True, False] and pos[1] == 2
    pos, has = positions(np.array([4]), np.array([7, 4, 1]))
    assert has.tolist() == [False, True, False]
    x = Aff.from_interval(Interval(np.zeros((1, 3)), np.ones((1, 3))), Symbols())
    assert np.all(x.coefficients(np.array([0, 7, 2]))[..., 1] == 0)


def test_the_square_of_a_box_is_its_exact_range_at_both_ends():
    """x² over [1, 3] is [1, 9]: the affine form reaches 9 exactly (its remainder 0.5·r² on a
    fresh symbol, the centre c² + 0.5·r²); over [-1, 1] the form's top is 1 (and its bottom is cut
    at 0). A larger remainder or centre shift is sound but looser: this pins the tight one."""
    for lo, hi, top in ((1.0, 3.0, 9.0), (-1.0, 1.0, 1.0), (-3.0, -2.0, 9.0)):
        sq = Aff.from_interval(Interval(np.array([lo]), np.array([hi])), Symbols()).sqr()
        assert top <= sq.hi[0] <= top * (1 + 1e-12)
        assert sq.lo[0] >= -1e-12


def test_a_mean_value_remainder_is_never_below_its_exact_bound():
    """sin's fresh coefficient covers max|cos(X) - cos(c)|·rad(x) with its rounding margin on top
    (above, never below: a factor under 1 loses the rounding of the product)."""
    x = Aff.from_interval(Interval(np.array([0.2, 1.0, -0.7]), np.array([0.5, 1.2, -0.1])), Symbols())
    out = x.sin()
    X, c = x.interval(), Interval.point(x.c)
    alpha = c.cos().mid
    dX = X.cos()
    rem = np.maximum(np.abs(dX.hi - alpha), np.abs(dX.lo - alpha)) * x.rad
    fresh = np.abs(out.G[..., -1])
    assert np.all(fresh >= rem * (1 + 4 * 2.0**-53))


def test_a_value_whose_symbols_run_past_the_fresh_ones_is_refused_too():
    # not only the value whose last symbol is the next fresh one: any that reaches past it
    s1, s2 = Symbols(), Symbols()
    rng = np.random.default_rng(6)
    for _ in range(4):
        x = _box(rng, s1, (2,))  # x's symbols are s1's last ones, well past s2's first fresh ones
    y = Aff(x.c, x.G, x.d, s2, x.cols)
    assert y.cols[-1] > 2
    with pytest.raises(ValueError, match="different Symbols"):
        y.sqr()
