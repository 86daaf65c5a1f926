"""The monitor's thresholds (certify.monitor.calibration): the PAC rule's k against the Beta law of
a uniform order statistic, its false-alarm guarantee for the calibration drawn (by simulation,
continuous and tied maxima), the conformal rule's weaker one beside it, refusals; and the
evaluation's windows of equal length and its undecided episodes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from certify.monitor.calibration import conformal_threshold, episodes_needed, pac_k, pac_threshold, threshold


@pytest.mark.parametrize("n,alpha,delta", [(59, 0.05, 0.05), (200, 0.05, 0.05), (500, 0.01, 0.05), (1000, 0.1, 0.01)])
def test_pac_k_is_the_least_order_statistic_whose_beta_law_clears_one_minus_delta(n, alpha, delta):
    """U_(k) ~ Beta(k, n - k + 1) for uniform order statistics: the threshold's false-alarm rate is
    <= α exactly when U_(k) >= 1 - α, so P(that) = beta.sf(1 - α, k, n - k + 1) must be >= 1 - δ
    at k and below it at k - 1 (an independent formula from the binomial one the code uses)."""
    k = pac_k(n, alpha, delta)
    assert k is not None and 1 <= k <= n
    assert stats.beta.sf(1 - alpha, k, n - k + 1) >= 1 - delta - 1e-12
    if k > 1:
        assert stats.beta.sf(1 - alpha, k - 1, n - k + 2) < 1 - delta


def test_the_pac_threshold_holds_for_the_calibration_drawn_and_the_conformal_one_only_on_average():
    rng = np.random.default_rng(11)
    alpha, delta, n, draws = 0.05, 0.05, 200, 2000
    law = stats.gamma(2.0)
    pac, conf = [], []
    for _ in range(draws):
        m = law.rvs(size=n, random_state=rng)
        pac.append(law.sf(pac_threshold(m, alpha, delta)["threshold"]))  # the exact false-alarm rate of the draw's threshold
        conf.append(law.sf(conformal_threshold(m, alpha)["threshold"]))
    pac, conf = np.array(pac), np.array(conf)
    slack = 3 * np.sqrt(delta * (1 - delta) / draws)
    assert np.mean(pac <= alpha) >= 1 - delta - slack
    assert np.mean(conf) <= alpha + 0.002  # the conformal guarantee: on average over draws
    assert np.mean(conf <= alpha) < 0.75  # ... while many single draws exceed α
    assert np.mean(pac) < 2 * alpha  # and the PAC rule is not vacuous


def test_the_pac_threshold_holds_with_tied_maxima():
    """Integer-valued maxima (ties): an alarm is a strict exceedance, so ties only lower the rate."""
    rng = np.random.default_rng(5)
    alpha, delta, n = 0.1, 0.05, 100
    law = stats.poisson(4.0)
    ok = [law.sf(pac_threshold(law.rvs(size=n, random_state=rng), alpha, delta)["threshold"]) <= alpha
          for _ in range(1000)]  # fmt: skip
    assert np.mean(ok) >= 1 - delta - 3 * np.sqrt(delta * (1 - delta) / 1000)


def test_too_few_calibration_episodes_are_refused_naming_how_many_are_needed():
    assert episodes_needed("pac", 0.05, 0.05) == 59 and episodes_needed("conformal", 0.05) == 19
    assert pac_k(58, 0.05, 0.05) is None and pac_k(59, 0.05, 0.05) == 59
    with pytest.raises(ValueError, match="need at least 59"):
        pac_threshold(np.arange(58.0), 0.05, 0.05)
    with pytest.raises(ValueError, match="need at least 19"):
        conformal_threshold(np.arange(18.0), 0.05)
    with pytest.raises(ValueError, match="unknown threshold rule"):
        threshold("bonferroni", np.arange(100.0), 0.05)
    t = threshold("pac", np.arange(100.0), 0.05, 0.05)
    assert t["rule"] == "pac" and "training-conditional" in t["guarantee"] and t["threshold"] == t["k"] - 1


def test_equal_windows_start_at_the_onset_and_undecided_episodes_are_not_misses():
    from certify.monitor.evaluation import _detection, common_window, equal_length_roc

    clean = [np.full(100, 1.0) for _ in range(10)]
    attacked = [np.r_[np.zeros(150), np.full(150, 2.0)] for _ in range(10)]  # rises exactly at the onset
    onsets = np.full(10, 150)
    L = common_window(clean, attacked, onsets)
    assert L == 100
    r = equal_length_roc(clean, attacked, onsets, L)
    assert r["auc"] == pytest.approx(1.0) and r["attacked_episodes"] == 10 and r["left_out"] == 0
    short = equal_length_roc(clean, attacked + [np.zeros(160)], np.r_[onsets, 150], L)
    assert short["left_out"] == 1 and short["attacked_episodes"] == 10
    # an episode that ends while the window warms up after the onset is undecided, not missed
    paths = [np.r_[np.full(20, np.nan), np.full(30, 0.1)], np.full(8, np.nan), np.r_[np.full(20, np.nan), np.full(30, 5.0)]]
    det = _detection(paths, np.array([0, 0, 0]), 1.0)
    assert (det["detected"], det["missed"], det["undecided"]) == (1, 1, 1)


def test_each_rule_returns_exactly_its_kth_smallest_maximum():
    m = np.random.default_rng(0).permutation(np.arange(100.0))
    c = conformal_threshold(m, 0.05)
    assert c["k"] == 96 and c["threshold"] == 95.0  # k = ceil(101 * 0.95)
    p = pac_threshold(m, 0.05, 0.05)
    assert p["threshold"] == float(p["k"] - 1) and p["k"] == pac_k(100, 0.05, 0.05)
