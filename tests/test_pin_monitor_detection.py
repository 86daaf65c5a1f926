"""Pins of the monitor's detection counts (certify/monitor/evaluation.py `_detection`) and its
exact binomial interval on hand-made statistic paths: each count, the rate's denominator (the
episodes the attack was active in), and the interval's ends."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import beta

from certify.monitor.evaluation import _clopper_pearson, _detection


def test_detections_delays_misses_and_the_rates_denominator_are_counted_exactly():
    nan = np.nan
    paths = [np.array([0.0, 0.1, 0.9, 0.2]),  # onset 1: alarm at 2, delay 1
             np.array([0.8, 0.1, 0.1, 0.1]),  # onset 2: an alarm before the onset, none after: missed
             np.array([nan, nan, nan, nan]),  # onset 1: never decided
             np.array([0.0, 0.0, 0.0, 0.0]),  # no attack in this episode (onset -1)
             np.array([0.0, 0.0, 0.0, 0.7])]  # onset 0: alarm at 3, delay 3
    out = _detection(paths, np.array([1, 2, 1, -1, 0]), 0.5)
    assert (out["detected"], out["missed"], out["undecided"], out["alarm_before_onset"]) == (2, 1, 1, 1)
    assert out["attack_active_episodes"] == 4 and out["detection_rate"] == pytest.approx(2 / 4)
    assert out["delays"] == [1, 3] and out["delay_mean"] == 2.0 and out["delay_median"] == 2.0


def test_an_alarm_counts_before_the_first_conflict_only_if_it_comes_first():
    paths = [np.array([0.0, 0.9, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 0.9])]
    conflicts = [np.array([False, False, True, True]), np.array([False, True, False, False])]
    out = _detection(paths, np.array([0, 0]), 0.5, conflicts)
    assert out["episodes_with_a_conflict"] == 2 and out["detected_before_first_conflict"] == 1
    assert out["conflict_steps_before_alarm_mean"] == pytest.approx((0 + 1) / 2)


@pytest.mark.parametrize("k, n", [(0, 10), (10, 10), (3, 10), (1, 500)])
def test_the_interval_is_clopper_pearsons_with_exact_ends(k, n):
    lo, hi = _clopper_pearson(k, n)
    assert lo == (0.0 if k == 0 else pytest.approx(beta.ppf(0.025, k, n - k + 1), rel=1e-12))
    assert hi == (1.0 if k == n else pytest.approx(beta.ppf(0.975, k + 1, n - k), rel=1e-12))


def test_the_common_window_is_the_shortest_clean_episode_or_attacked_tail_after_its_onset():
    from certify.monitor.evaluation import common_window

    clean = [np.zeros(50), np.zeros(60)]
    attacked = [np.zeros(100), np.zeros(80)]
    assert common_window(clean, attacked, np.array([70, -1])) == 30  # 100 - 70; the unattacked one left out
    assert common_window(clean, attacked, np.array([-1, -1])) == 50


def test_the_monitor_defaults_to_the_clis_false_alarm_rate_and_receiver():
    from pathlib import Path

    from certify.monitor.evaluation import MonitorConfig

    cfg = MonitorConfig(policy=Path("p"))
    assert (cfg.false_alarm, cfg.threshold_delta, cfg.receiver_sigma) == (0.01, 0.05, 0.05)


def test_the_roc_runs_from_0_0_to_1_1_and_its_auc_is_the_pairwise_probability_with_ties_halved():
    from certify.monitor.evaluation import roc

    rng = np.random.default_rng(5)
    for _ in range(6):
        clean = rng.integers(0, 8, 37).astype(float)  # ties within and across the two sets
        attacked = rng.integers(2, 11, 29).astype(float)
        out = roc(clean, attacked)
        assert out["fpr"][0] == 0.0 and out["tpr"][0] == 0.0 and out["fpr"][-1] == 1.0 and out["tpr"][-1] == 1.0
        pairs = [(a > c) + 0.5 * (a == c) for a in attacked for c in clean]  # an oracle apart: every pair
        assert out["auc"] == pytest.approx(float(np.mean(pairs)), abs=1e-12)


def test_the_equal_length_roc_windows_start_at_the_onset_and_leave_out_short_episodes():
    from certify.monitor.evaluation import equal_length_roc

    clean = [np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.5]), np.array([0.2, 0.1])]  # the last too short
    # attacked: a 9 before the onset must not count; the window [on, on + 3) holds the 5 or the 4
    attacked = [np.array([9.0, 0.0, 5.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 4.0, 0.0, 0.0]), np.array([3.0, 3.0])]
    out = equal_length_roc(clean, attacked, np.array([1, 2, 0]), 3)
    assert out["clean_episodes"] == 2 and out["attacked_episodes"] == 2
    assert out["auc"] == pytest.approx(1.0)  # 5 and 4 both above the clean windows' 1.0 and 0.5
    short = equal_length_roc(clean, attacked, np.array([1, 2, 0]), 4)  # one clean window fits, both attacked ones
    assert short["clean_episodes"] == 1 and short["attacked_episodes"] == 2 and short["auc"] == pytest.approx(1.0)
    none = equal_length_roc(clean, attacked, np.array([1, 2, 0]), 5)
    assert none["clean_episodes"] == 0 and none["attacked_episodes"] == 0 and none["auc"] is None
