"""Coverage of every statistical term, by simulation against a known truth. Each test also has
the power to see a wrong implementation: a zero slack or a degenerate interval turns it red."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from certify.rademacher import concentration_term, empirical_rademacher
from certify.telescoping import population_slack
from certify.wasserstein import w1_bootstrap


def test_w1_bootstrap_covers_the_true_distance_of_shifted_laws_near_its_level():
    # N(0,1) vs N(1,1): W1 = 1 exactly. A degenerate [est, est] interval covers 0% of the time.
    rng = np.random.default_rng(0)
    reps = 150
    hits = 0
    for r in range(reps):
        ci = w1_bootstrap(rng.normal(size=300), rng.normal(1.0, 1.0, size=300), resamples=200, seed=r)
        assert ci.low <= ci.estimate <= ci.high
        hits += ci.low <= 1.0 <= ci.high
    assert 0.88 <= hits / reps <= 0.99  # nominal 0.95; neither degenerate nor vacuous


def test_w1_bootstrap_is_not_a_confidence_interval_when_the_laws_are_equal():
    """Why the report labels it a spread estimate: W1 of two samples of one law is > 0, and the
    percentile interval inherits that upward bias, so it (almost) never contains the truth 0."""
    rng = np.random.default_rng(1)
    hits = sum(w1_bootstrap(rng.normal(size=300), rng.normal(size=300), resamples=200, seed=r).low <= 0.0
               for r in range(40))  # fmt: skip
    assert hits / 40 < 0.1


def _exact_rademacher(f: np.ndarray) -> float:
    n = f.shape[1]
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=n)))
    return float(np.mean(np.max(signs @ f.T, axis=1)) / n)


def test_rademacher_upper_bound_covers_the_exact_value_at_least_one_minus_delta():
    delta, reps = 0.05, 200
    covered = estimate_covered = 0
    for s in range(reps):
        f = np.random.default_rng(1000 + s).normal(size=(4, 12))
        exact = _exact_rademacher(f)  # all 2^12 sign vectors
        r = empirical_rademacher(f, draws=200, seed=s, delta=delta)
        covered += r["upper_bound"] >= exact
        estimate_covered += r["estimate"] >= exact
        assert r["mc_slack"] == pytest.approx(float(np.max(np.abs(f))) * math.sqrt(2 * math.log(2 / delta) / 200))
    assert covered / reps >= 1 - delta - 0.02
    assert estimate_covered / reps < 0.8  # without its slack the Monte Carlo mean covers about half the time


def _bernoulli_means(rng, n, reps, c, p):
    return c * rng.binomial(n, p, size=reps) / n


@pytest.mark.parametrize("n_a,n_k", [(50, 50), (20, 200)])
def test_population_slack_covers_the_population_gap_and_is_hoeffdings(n_a, n_k):
    delta, c, reps = 0.05, 7.0, 4000
    slack = population_slack(c, n_a, n_k, delta)
    assert slack == pytest.approx(c * (math.sqrt(math.log(4 / delta) / (2 * n_a)) + math.sqrt(math.log(4 / delta) / (2 * n_k))))
    rng = np.random.default_rng(3)
    # the worst case for Hoeffding: returns at the two ends of their range
    ma, mk = _bernoulli_means(rng, n_a, reps, c, 0.5), _bernoulli_means(rng, n_k, reps, c, 0.3)
    dev = np.abs((ma - mk) - c * (0.5 - 0.3))
    assert np.mean(dev <= slack) >= 1 - delta
    assert np.mean(dev <= 0.3 * slack) < 1 - delta  # the simulation can see a slack that is too small


def test_concentration_term_covers_a_mean_at_one_minus_delta():
    delta, c, n, reps = 0.05, 3.0, 40, 4000
    rng = np.random.default_rng(4)
    dev = np.abs(_bernoulli_means(rng, n, reps, c, 0.5) - c * 0.5)
    t = concentration_term(c, n, delta)
    assert np.mean(dev <= t) >= 1 - delta
    assert np.mean(dev <= 0.3 * t) < 1 - delta
