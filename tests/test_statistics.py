"""Coverage of every statistical term, by simulation against a known truth. Each test also has
the power to see a wrong implementation: a zero slack or a degenerate interval turns it red."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from certify.rademacher import concentration_term, empirical_rademacher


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


def test_concentration_term_covers_a_mean_at_one_minus_delta():
    delta, c, n, reps = 0.05, 3.0, 40, 4000
    rng = np.random.default_rng(4)
    dev = np.abs(_bernoulli_means(rng, n, reps, c, 0.5) - c * 0.5)
    t = concentration_term(c, n, delta)
    assert np.mean(dev <= t) >= 1 - delta
    assert np.mean(dev <= 0.3 * t) < 1 - delta
