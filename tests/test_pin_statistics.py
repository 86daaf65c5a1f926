"""Pins of the statistics a certificate rests on (certify/stats/bounded_means.py, episode_bootstrap.py,
wasserstein.py): exact values on small hand-made cases, each function's defining property, and
refusals matched on the project's own message. Fast (the mutation runs use them: `make mutation`).
The oracles here are written independently of the code (plain loops), so a changed operator in
the module disagrees with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from certify.stats import bounded_means as bm
from certify.stats import episode_bootstrap as eb
from certify.stats.wasserstein import checked_sample, w1

# -- bounded_means ---------------------------------------------------------------------------------


def _bets_oracle(y, delta, scale):
    n, out = len(y), []
    for i in range(n):
        prev = y[:i]
        mu = (scale / 2 + sum(prev)) / (i + 1)
        mus = [(scale / 2 + sum(y[:j])) / (j + 1) for j in range(i)]  # the mean before sample j
        var = ((scale / 2) ** 2 + sum((y[j] - mus[j]) ** 2 for j in range(i))) / (i + 1)
        del mu
        out.append(math.sqrt(2 * math.log(1 / delta) / (n * var)))
    return np.array(out)


def test_bets_equal_their_plug_in_formula_on_a_small_case():
    y = np.array([0.2, 0.8, 0.5, 0.0, 1.0])
    np.testing.assert_allclose(bm._bets(y, 0.1, 1.0), _bets_oracle(list(y), 0.1, 1.0), rtol=1e-13)
    np.testing.assert_allclose(bm._bets(y * 3, 0.05, 2.0), _bets_oracle(list(y * 3), 0.05, 2.0), rtol=1e-13)


@pytest.mark.parametrize("k", [0, 3, 6])
def test_a_bet_never_sees_the_sample_it_bets_on_nor_any_later_one(k):
    """Predictability (Ville's inequality needs it): changing sample k changes no bet up to and
    including bet k, and does change bet k + 1."""
    y = np.array([0.3, 0.9, 0.1, 0.5, 0.7, 0.2, 0.4, 0.6])
    z = y.copy()
    z[k] = 1.0 - z[k] + 0.05
    a, b = bm._bets(y, 0.05, 1.0), bm._bets(z, 0.05, 1.0)
    np.testing.assert_array_equal(a[: k + 1], b[: k + 1])
    assert a[k + 1] != b[k + 1]


def _log_capital_oracle(y, m, bets, cap):
    best, total = -math.inf, 0.0
    for yi, lam in zip(y, bets, strict=True):
        lam = min(lam, cap / m)  # the cap is passed in: bm.BET_CAP is pinned to 0.9 below
        total += math.log1p(lam * (yi - m))
        best = max(best, total)
    return best


def test_the_log_capital_is_the_running_maximum_of_the_capped_bets_log_wealth():
    y = np.array([0.9, 0.1, 0.7, 0.8, 0.95])
    bets = np.array([3.0, 0.5, 1.2, 9.0, 0.1])
    m = np.array([0.05, 0.3, 0.6, 0.99])
    got = bm.log_capital(y, m, bets)
    for g, mm in zip(got, m, strict=True):
        assert g == pytest.approx(_log_capital_oracle(y, mm, bets, 0.9), rel=1e-13, abs=1e-15)
    assert bm.log_capital(y, m, bets, cap=0.5)[0] == pytest.approx(_log_capital_oracle(y, 0.05, bets, 0.5), rel=1e-13)


def _boundary(y, delta, scale):
    """The smallest candidate mean not rejected (bisection on the oracle)."""
    bets = _bets_oracle(list(y), delta, scale)
    lo, hi = 1e-300, float(max(y))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _log_capital_oracle(y, mid, bets, 0.9) >= math.log(1 / delta):
            lo = mid
        else:
            hi = mid
    return lo


@pytest.mark.parametrize("x, lo", [(np.array([0.3, 0.9, 0.6, 0.8, 0.7, 0.75, 0.65, 0.9, 0.85, 0.6] * 3), 0.0),
                                   (np.array([2.0, 2.0, 3.0, 3.0, 3.0, 4.0] * 5), 1.5),
                                   (np.array([-5.0, -4.0, -4.5, -4.2] * 8), -6.0)])  # fmt: skip
def test_the_betting_lower_bound_is_the_rejection_boundary_from_below(x, lo):
    got = bm.betting_lower_bound(x, lo, 0.05, 2.0)
    edge = lo + _boundary(x - lo, 0.05, 2.0)
    assert got <= edge + 1e-12  # never above the boundary: a value known to be rejected
    assert edge - got <= 1e-6 * (x.max() - lo)  # and within the search's resolution of it
    assert bm.betting_upper_bound(x, x.max() + 1.0, 0.05, 2.0) == pytest.approx(
        -bm.betting_lower_bound(-x, -(x.max() + 1.0), 0.05, 2.0), rel=1e-15)


def test_a_sample_at_its_lower_end_and_a_bound_that_rejects_nothing_return_lo():
    assert bm.betting_lower_bound(np.full(5, 2.0), 2.0, 0.05, 1.0) == 2.0
    assert bm.betting_lower_bound(np.array([0.0, 1e-9]), 0.0, 0.05, 1.0) == 0.0


def test_the_betting_lower_bound_holds_with_its_level_on_repeated_draws():
    rng = np.random.default_rng(0)
    below = sum(bm.betting_lower_bound(rng.beta(1, 3, 40), 0.0, 0.2, 1.0) <= 0.25 for _ in range(200))
    assert below >= 200 * 0.8 - 6  # E X = 1/4: covered with probability >= 1 - 0.2 (up to sampling)


def test_empirical_bernstein_and_hoeffding_and_the_normal_half_width_are_their_formulas():
    from scipy.stats import norm

    x = np.array([0.0, 1.0, 0.5, 0.25])
    v, n = np.var(x, ddof=1), 4
    assert bm.empirical_bernstein_lower_bound(x, 0.0, 2.0, 0.1) == pytest.approx(
        x.mean() - math.sqrt(2 * v * math.log(20) / n) - 7 * 2.0 * math.log(20) / (3 * (n - 1)), abs=1e-14)
    assert bm.empirical_bernstein_upper_bound(x, 0.0, 2.0, 0.1) == pytest.approx(
        x.mean() + math.sqrt(2 * v * math.log(20) / n) + 7 * 2.0 * math.log(20) / (3 * (n - 1)), abs=1e-14)
    assert bm.hoeffding_lower_bound(x, -1.0, 2.0, 0.1) == pytest.approx(x.mean() - 3.0 * math.sqrt(math.log(10) / 8))
    assert bm.normal_half_width(x, 0.1) == pytest.approx(norm.ppf(0.9) * x.std(ddof=1) / 2, rel=1e-14)


@pytest.mark.parametrize("call, message", [
    (lambda: bm.betting_lower_bound([0.5], 0.0, 0.05, 1.0), "at least 2"),
    (lambda: bm.betting_lower_bound([[0.5, 0.2]], 0.0, 0.05, 1.0), "1-D sample"),
    (lambda: bm.betting_lower_bound([0.5, np.nan], 0.0, 0.05, 1.0), "must be finite"),
    (lambda: bm.betting_lower_bound([0.5, 0.2], 0.0, 0.0, 1.0), "delta must be in"),
    (lambda: bm.betting_lower_bound([0.5, 0.2], 0.0, 1.0, 1.0), "delta must be in"),
    (lambda: bm.betting_lower_bound([0.5, -0.2], 0.0, 0.05, 1.0), "lower end lo"),
    (lambda: bm.betting_lower_bound([0.5, 0.2], np.inf, 0.05, 1.0), "lower end lo"),
    (lambda: bm.betting_lower_bound([0.5, 0.2], 0.0, 0.05, 0.0), "scale must be finite and > 0"),
    (lambda: bm.betting_lower_bound([0.5, 0.2], 0.0, 0.05, np.inf), "scale must be finite and > 0"),
])  # fmt: skip
def test_bad_inputs_are_refused_with_the_projects_message(call, message):
    with pytest.raises(ValueError, match=message):
        call()


# -- wasserstein ------------------------------------------------------------------------------------


def _w1_oracle(x, y, wx=None, wy=None):
    """∫|F - G| over the merged support, by a plain loop."""
    wx = np.full(len(x), 1 / len(x)) if wx is None else np.asarray(wx, float) / np.sum(wx)
    wy = np.full(len(y), 1 / len(y)) if wy is None else np.asarray(wy, float) / np.sum(wy)
    pts = sorted(set(x) | set(y))
    total = 0.0
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        f = sum(w for v, w in zip(x, wx, strict=True) if v <= a)
        g = sum(w for v, w in zip(y, wy, strict=True) if v <= a)
        total += abs(f - g) * (b - a)
    return total


@pytest.mark.parametrize("x, y, wx, wy", [
    ([0.0, 1.0], [0.5, 1.5], None, None),
    ([0.0, 0.0, 3.0], [1.0], None, None),
    ([0.0, 1.0, 2.0], [0.0, 2.0], [1.0, 2.0, 1.0], [3.0, 1.0]),
    ([-2.0, -2.0, 5.0, 5.0], [-2.0, 5.0, 5.0, 5.0], None, None),
    ([1.0], [1.0], None, None),
    ([1e300, -1e300], [0.0, 1e300], None, None),
])  # fmt: skip
def test_w1_equals_the_area_between_the_cdfs(x, y, wx, wy):
    assert w1(x, y, wx, wy) == pytest.approx(_w1_oracle(x, y, wx, wy), rel=1e-12, abs=1e-300)
    assert w1(y, x, wy, wx) == pytest.approx(_w1_oracle(x, y, wx, wy), rel=1e-12, abs=1e-300)


def test_w1_refuses_what_it_cannot_measure():
    for bad, message in (([], "at least one"), ([[1.0]], "1-D"), ([1j], "real numbers"), ([np.inf], "finite")):
        with pytest.raises(ValueError, match=message):
            w1(bad, [0.0])
    with pytest.raises(ValueError, match="non-negative weights"):
        w1([0.0, 1.0], [0.0], [1.0, -1.0], None)
    with pytest.raises(ValueError, match="non-negative weights"):
        w1([0.0, 1.0], [0.0], [0.0, 0.0], None)
    with pytest.raises(OverflowError):
        w1([-1.7e308, -1.7e308], [1.7e308, 1.7e308])
    assert checked_sample([1, 2], "x").dtype == np.float64


# -- episode_bootstrap -----------------------------------------------------------------------------


class _Counts:
    """A generator whose multinomial draws are the given count matrices, in turn."""

    def __init__(self, draws):
        self.draws = list(draws)

    def multinomial(self, n, p, size):
        out = self.draws.pop(0)
        assert out.shape == (size, len(p)) and np.all(out.sum(axis=1) == n)
        return out


def _episodes():
    td_a, len_a = np.array([0.1, -0.3, 0.5, 0.9, -1.0, 0.2]), np.array([2, 3, 1])
    td_k, len_k = np.array([0.0, 0.4, -0.2, 0.3]), np.array([1, 1, 2])
    return td_a, len_a, td_k, len_k


def test_unit_resample_counts_give_the_exact_w1_of_the_samples(monkeypatch):
    td_a, len_a, td_k, len_k = _episodes()
    ones = [np.ones((eb.CHUNK, 3), dtype=np.int64), np.ones((eb.CHUNK, 3), dtype=np.int64)]
    monkeypatch.setattr(eb.np.random, "default_rng", lambda seed: _Counts(ones))
    got = eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, delta=0.1, resamples=eb.CHUNK)
    assert got.upper == pytest.approx(w1(td_a, td_k), rel=1e-12) and got.estimate == pytest.approx(w1(td_a, td_k))


def test_the_upper_bound_is_the_higher_1_minus_delta_quantile_of_the_episode_resamples(monkeypatch):
    """Each resample weights a transition by its episode's count over the resample's transition
    count: the W1 of the weighted samples (oracle: certify.stats.wasserstein.w1 with weights)."""
    td_a, len_a, td_k, len_k = _episodes()
    rng = np.random.default_rng(5)
    resamples = 70  # more than one chunk
    ca = rng.multinomial(3, [1 / 3] * 3, size=resamples)
    ck = rng.multinomial(3, [1 / 3] * 3, size=resamples)
    draws = [ca[:eb.CHUNK], ck[:eb.CHUNK], ca[eb.CHUNK:], ck[eb.CHUNK:]]
    monkeypatch.setattr(eb.np.random, "default_rng", lambda seed: _Counts(draws))
    got = eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, delta=0.1, resamples=resamples)
    stats = [w1(td_a, td_k, np.repeat(a, len_a), np.repeat(k, len_k)) for a, k in zip(ca, ck, strict=True)]
    assert got.upper == pytest.approx(float(np.quantile(stats, 0.9, method="higher")), rel=1e-10)
    assert got.resamples == resamples and got.episodes == (3, 3) and got.delta == 0.1


def test_the_bootstrap_says_where_its_coverage_is_not_established():
    td_a, len_a, td_k, len_k = _episodes()
    assert not eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, resamples=10).coverage_established
    n = eb.COVERAGE_MIN_EPISODES
    ok = eb.W1Upper(0.1, 0.2, 0.05, 10, (n, n))
    short = eb.W1Upper(0.1, 0.2, 0.05, 10, (n, n - 1))
    assert ok.coverage_established and not short.coverage_established


@pytest.mark.parametrize("lengths, message", [([6], "lengths_a must be >= 2"), ([2, 3], "summing to the sample size"),
                                              ([3, 3.0], "lengths_a"), ([7, -1], "positive")])  # fmt: skip
def test_bootstrap_refusals_name_what_is_wrong(lengths, message):
    td_a, _, td_k, len_k = _episodes()
    with pytest.raises(ValueError, match=message):
        eb.w1_upper_bound_episodes(td_a, np.array(lengths), td_k, len_k, resamples=10)
    with pytest.raises(ValueError, match="0 < delta < 1"):
        eb.w1_upper_bound_episodes(td_a, np.array([2, 3, 1]), td_k, len_k, delta=1.0, resamples=10)


# -- the survivors of a mutation run, each pinned (docs/MUTATION.md) ---------------------------------


def test_w1_of_zeros_of_unit_scale_of_mismatched_sizes_and_of_one_sided_weights():
    assert w1([0.0, 0.0], [0.0]) == 0.0
    assert w1([1.0], [0.0]) == 1.0 and w1([-1.0, 1.0], [1.0, 1.0]) == 1.0
    assert w1([0.0, 1.0], [0.0, 0.5, 2.0]) == pytest.approx(_w1_oracle([0.0, 1.0], [0.0, 0.5, 2.0]), rel=1e-14)
    assert w1([0.0, 1.0], [0.0, 2.0], [1.0, 3.0]) == pytest.approx(_w1_oracle([0.0, 1.0], [0.0, 2.0], [1.0, 3.0]))
    assert w1([0.0, 1.0], [0.0, 2.0], None, [1.0, 3.0]) == pytest.approx(_w1_oracle([0.0, 1.0], [0.0, 2.0], None, [1.0, 3.0]))
    assert w1([0.0, 1.0], [0.0], [1e308, 1e308]) == pytest.approx(0.5)  # huge weights do not overflow
    for bad in ([1.0, 2.0, 3.0], [1.0]):  # weights of the wrong length, longer or shorter
        with pytest.raises(ValueError, match="non-negative weights"):
            w1([0.0, 1.0], [0.0], bad)
    with pytest.raises(ValueError, match="1-D"):
        w1(5.0, [0.0])


def test_the_bootstrap_is_scale_equivariant_and_reproducible_for_a_seed():
    td_a, len_a, td_k, _ = _episodes()
    len_k = np.array([2, 1, 1])  # its last episode has one transition
    base = eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, delta=0.1, resamples=100, seed=3)
    big = eb.w1_upper_bound_episodes(10 * td_a, len_a, 10 * td_k, len_k, delta=0.1, resamples=100, seed=3)
    assert big.upper == pytest.approx(10 * base.upper, rel=1e-12) and big.estimate == pytest.approx(10 * base.estimate)
    assert base.episodes == (3, 3)
    assert base.upper == pytest.approx(0.5142857142857143, rel=1e-12)  # same seed, same number (pinned 2026-12-17)
    again = eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, delta=0.1, resamples=100, seed=3)
    assert again == base
    with pytest.raises(AttributeError):
        base.upper = 0.0  # frozen: a bound is not edited after it is made


def test_the_bootstrap_defaults_and_its_coverage_threshold_are_as_documented():
    import inspect

    sig = inspect.signature(eb.w1_upper_bound_episodes).parameters
    assert (sig["delta"].default, sig["resamples"].default, sig["seed"].default) == (0.05, 1000, 0)
    assert eb.COVERAGE_MIN_EPISODES == 100 and eb.CHUNK == 64
    assert eb.W1Upper(0.1, 0.2, 0.05, 10, (100, 100)).coverage_established
    assert eb.W1Upper(0.1, 0.2, 0.05, 10, (105, 140)).coverage_established
    assert not eb.W1Upper(0.1, 0.2, 0.05, 10, (99, 140)).coverage_established


@pytest.mark.parametrize("kw, ok", [({"delta": -0.5}, False), ({"delta": 0.0}, False), ({"delta": 1.5}, False),
                                    ({"resamples": 0}, False), ({"resamples": 1}, True)])  # fmt: skip
def test_the_bootstraps_delta_and_resample_count_are_checked(kw, ok):
    td_a, len_a, td_k, len_k = _episodes()
    if ok:
        assert eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, **kw).resamples == kw["resamples"]
    else:
        with pytest.raises(ValueError, match="0 < delta < 1 and resamples >= 1"):
            eb.w1_upper_bound_episodes(td_a, len_a, td_k, len_k, **kw)


@pytest.mark.parametrize("lengths, ok", [([3, 3], True), ([5, 1], True), ([6, 0], False), ([[3, 3]], False),
                                         ([3, 2], False), ([4, 3], False)])  # fmt: skip
def test_episode_lengths_are_two_or_more_positive_counts_summing_to_the_sample(lengths, ok):
    td_a, _, td_k, len_k = _episodes()
    if ok:
        assert eb.w1_upper_bound_episodes(td_a, np.array(lengths), td_k, len_k, resamples=2).episodes[0] == len(lengths)
    else:
        with pytest.raises(ValueError, match="lengths_a must be >= 2 positive"):
            eb.w1_upper_bound_episodes(td_a, np.array(lengths), td_k, len_k, resamples=2)
    with pytest.raises(ValueError, match="lengths_a"):
        eb.w1_upper_bound_episodes(td_a, np.array(6), td_k, len_k, resamples=2)


def test_the_betting_search_reaches_its_stated_resolution():
    """Each of the 5 rounds keeps one of the 65 gaps of a 64-point grid: the bound returned is
    within top/65^5 below the rejection boundary, whatever the data's offset."""
    assert (bm._GRID, bm._ROUNDS) == (64, 5)
    for x, lo in ((np.array([0.3, 0.9, 0.6, 0.8, 0.7, 0.75, 0.65, 0.9, 0.85, 0.6] * 3), 0.0),
                  (np.array([-5.0, -4.0, -4.5, -4.2] * 8), -6.0), (np.array([1.0, 0.5, 0.75, 1.0] * 6), 0.0)):  # fmt: skip
        got = bm.betting_lower_bound(x, lo, 0.05, 2.0)
        top = float(np.max(x - lo))
        edge = lo + _boundary(x - lo, 0.05, 2.0)
        assert got <= edge + 1e-12 and edge - got <= top / 65**5 * (1 + 1e-6), (edge - got, top / 65**5)
        assert got > lo + 0.3 * (np.mean(x) - lo)  # data whose top is exactly 1 is no special case


def test_the_bet_cap_and_the_check_of_delta_and_scale():
    assert bm.BET_CAP == 0.9
    y, bets, m = np.array([0.9, 0.1]), np.array([50.0, 50.0]), np.array([0.5])
    assert bm.log_capital(y, m, bets)[0] == pytest.approx(math.log1p(1.8 * 0.4))  # capped at 0.9/0.5
    for delta in (-0.5, 1.5):
        with pytest.raises(ValueError, match="delta must be in"):
            bm.betting_lower_bound([0.5, 0.2], 0.0, delta, 1.0)
    with pytest.raises(ValueError, match="scale must be finite and > 0"):
        bm.betting_lower_bound([0.5, 0.2], 0.0, 0.05, -1.0)


def test_the_empirical_bernstein_upper_bound_mirrors_the_support():
    x = np.array([0.0, 1.0, 0.5, 0.25])
    v, n, width = np.var(x, ddof=1), 4, 3.0  # support [-1, 2]
    assert bm.empirical_bernstein_upper_bound(x, -1.0, 2.0, 0.1) == pytest.approx(
        x.mean() + math.sqrt(2 * v * math.log(20) / n) + 7 * width * math.log(20) / (3 * (n - 1)), abs=1e-14)
