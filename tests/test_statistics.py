"""Coverage of every statistical term, by simulation against a known truth. Each test also has
the power to see a wrong implementation: a zero slack or a degenerate interval turns it red."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from certify.stats.rademacher import concentration_term, empirical_rademacher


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


# -- one sample has no spread -------------------------------------------------------------------


def test_one_episode_has_no_spread_and_its_gap_interval_is_the_whole_line():
    from certify.bounds.certificate import mean_gap_ci
    from envs.rollout import EpisodeMetrics

    one = EpisodeMetrics(*([np.array([1.5])] * 7))
    s = one.summary()
    assert s["reward"]["mean"] == 1.5 and s["reward"]["std"] is None and s["reward"]["sem"] is None
    two = EpisodeMetrics(*([np.array([1.0, 2.0])] * 7)).summary()
    assert two["reward"]["std"] == pytest.approx(math.sqrt(0.5)) and two["reward"]["sem"] == pytest.approx(0.5)
    gap, lo, hi = mean_gap_ci(np.array([3.0]), np.array([1.0, 2.0, 0.0]))
    assert gap == 2.0 and lo == -math.inf and hi == math.inf


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, stat",
    [
        (["evaluate", "--policy", "policies/ddpg", "--episodes", "1", "--densities", "1"], "summary.json"),
        (["attack", "--policy", "policies/ddpg", "--threats", "fixed", "--episodes", "1", "--quiet"], "attacks.json"),
        (["forgetting", "--policy", "policies/ddpg", "--episodes", "2", "--repeats", "1", "--eps", "1:1:1"],
         "forgetting.json"),
    ],
)
def test_a_spread_from_one_sample_is_written_null_and_printed_n_a_never_zero(tmp_path, args, stat):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-m", "certify", *args, "--out", str(tmp_path / "o")], capture_output=True,
                       text=True, cwd=root, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "± n/a" in r.stdout and "± 0.0" not in r.stdout and "±  0.0" not in r.stdout, r.stdout
    text = (tmp_path / "o" / stat).read_text()
    doc = json.loads(text)
    spreads = []

    def walk(x, key=None):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, k)
        elif isinstance(x, list):
            for v in x:
                walk(v, key)
        elif key in ("std", "sem", "return_sem"):
            spreads.append(x)

    walk(doc)
    assert spreads and all(v is None for v in spreads), spreads
