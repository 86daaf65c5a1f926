"""The hand-written statistics held against reference implementations on the same data: the betting
bounds against confseq (Waudby-Smith & Ramdas's own package, the reference implementation of
betting confidence sequences), the Clopper-Pearson bounds against scipy's exact binomial
interval, Hoeffding's against its formula.

confseq 0.0.11 is a test-only dependency that `make install` builds (see the Makefile); where it
cannot be built its tests are skipped with the reason printed. It predates numpy 2, whose removed
alias `np.float_` it names in a type annotation at import: the alias is restored for the import.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from certify.smoothing.bounds import survival_lower_bounds
from certify.stats.bounded_means import _bets, betting_lower_bound, betting_upper_bound, hoeffding_lower_bound

BREAKS = 2000  # confseq's grid of candidate means: its answer is exact to 1/BREAKS


@pytest.fixture(scope="module")
def confseq_betting():
    if not hasattr(np, "float_"):  # numpy 2 removed the alias confseq's annotations name
        np.float_ = np.float64
    return pytest.importorskip("confseq.betting", reason="confseq is not installed (make install builds it)")


def _samples():
    rng = np.random.default_rng(1)
    return {
        "continuous": rng.beta(2, 5, 300),
        "bernoulli": rng.binomial(1, 0.3, 300).astype(float),
        "tied, five values": rng.integers(0, 5, 300) / 4,
        "small": rng.beta(5, 2, 12),
        "one value repeated, then another": np.r_[np.full(50, 0.25), np.full(3, 1.0)],
    }


@pytest.mark.parametrize("name", list(_samples()))
def test_the_betting_lower_bound_equals_confseqs_on_the_same_bets(confseq_betting, name):
    """Same data, same predictable bets (our fixed-n plug-in), same cap c/(m - lo): confseq's
    capital process and inversion give the same bound, to its grid's resolution. What remains ours
    alone is the bet formula, whose predictability tests/test_statistics.py pins."""
    x = _samples()[name]
    delta = 0.05
    ours = betting_lower_bound(x, 0.0, delta, 1.0)
    ref = confseq_betting.betting_lower_cs(x, lambdas_fns=[lambda x, m: _bets(np.asarray(x), delta, 1.0)], alpha=delta,
                                           breaks=BREAKS, running_intersection=True, trunc_scale=0.9, m_trunc=True)[-1]  # fmt: skip
    assert abs(ours - ref) <= 1.0 / BREAKS + 1e-9, (ours, ref)


@pytest.mark.parametrize("name", ["continuous", "tied, five values"])
def test_the_betting_upper_bound_is_confseqs_lower_bound_of_the_mirrored_data(confseq_betting, name):
    x = _samples()[name]
    delta = 0.1
    ours = betting_upper_bound(x, 1.0, delta, 1.0)
    y = 1.0 - x
    ref = 1.0 - confseq_betting.betting_lower_cs(y, lambdas_fns=[lambda z, m: _bets(np.asarray(z), delta, 1.0)],
                                                 alpha=delta, breaks=BREAKS, running_intersection=True,
                                                 trunc_scale=0.9, m_trunc=True)[-1]  # fmt: skip
    assert abs(ours - ref) <= 1.0 / BREAKS + 1e-9, (ours, ref)


def test_the_betting_bound_is_no_looser_than_confseqs_own_default_bets_on_a_fixed_sample(confseq_betting):
    """confseq's default bets are tuned for a sequence over all times (1/sqrt(t log t)); ours for a
    fixed n: on a fixed sample ours is the tighter lower bound, both valid."""
    x = _samples()["continuous"]
    ours = betting_lower_bound(x, 0.0, 0.05, 1.0)
    ref = confseq_betting.betting_lower_cs(x, alpha=0.05, breaks=BREAKS, running_intersection=True)[-1]
    assert ref - 1.0 / BREAKS <= ours < x.mean()


@pytest.mark.parametrize("k, n, delta", [(0, 10, 0.05), (1, 10, 0.05), (9, 10, 0.01), (10, 10, 0.05), (37, 200, 0.001),
                                         (5, 5, 0.2)])  # fmt: skip
def test_clopper_pearson_lower_bounds_equal_scipys_exact_one_sided_interval(k, n, delta):
    """survival_lower_bounds' bound on P(G > x) for one threshold (m = 1: no union split) is
    scipy's one-sided exact (Clopper-Pearson) lower limit at level 1 - δ, k counting G > x strictly."""
    g = np.r_[np.ones(k), np.zeros(n - k)]  # k values above the threshold 0.5
    ours = float(survival_lower_bounds(g, np.array([0.5]), delta)[0])
    ref = binomtest(k, n, alternative="greater").proportion_ci(confidence_level=1 - delta, method="exact").low
    assert ours == pytest.approx(ref, abs=1e-12)


def test_clopper_pearson_counts_a_threshold_equal_to_a_sample_as_not_above_and_splits_delta():
    """Ties: a return equal to the threshold is not above it (P(G > x) is strict); m thresholds
    each get δ/m (union bound)."""
    g = np.array([1.0, 1.0, 2.0, 2.0, 2.0, 3.0])
    x = np.array([1.0, 2.0, 3.0])
    ours = survival_lower_bounds(g, x, 0.06)
    for j, k in enumerate((4, 1, 0)):  # above 1: four; above 2: one; above 3: none
        ref = 0.0 if k == 0 else binomtest(k, 6, alternative="greater").proportion_ci(confidence_level=1 - 0.02).low
        assert ours[j] == pytest.approx(ref, abs=1e-12)


def test_hoeffdings_bound_is_its_formula():
    x = np.array([0.0, 0.5, 1.0, 1.0])
    assert hoeffding_lower_bound(x, 0.0, 1.0, 0.05) == pytest.approx(0.625 - np.sqrt(np.log(20) / 8), abs=1e-15)
