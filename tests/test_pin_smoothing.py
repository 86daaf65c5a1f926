"""Pins of the policy-smoothing certificates' math (certify/smoothing/bounds.py): exact values on small
hand-made returns (ties, thresholds at sample values, the support's ends), the union split over
thresholds, the Clopper-Pearson parameters, the Gaussian shift, and the refusals. Fast; the
oracles are plain loops written apart from the module."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import beta, binomtest, norm

from certify.smoothing import bounds as sm


def test_the_gaussian_shift_is_phi_of_phi_inverse_minus_the_ratio():
    for p, r in ((0.9, 0.5), (0.5, 0.0), (0.2, 2.0), (0.999, 0.1)):
        assert float(sm.shifted(p, r)) == pytest.approx(norm.cdf(norm.ppf(p) - r), rel=1e-14)
    assert float(sm.shifted(0.0, 1.0)) == 0.0 and float(sm.shifted(1.0, 0.0)) == 1.0
    assert float(sm.shifted(1.0, 0.5)) == 1.0 and float(sm.shifted(1.3, 0.5)) == 1.0  # clipped into [0, 1]
    assert float(sm.shifted(-0.2, 0.0)) == 0.0


def test_the_dkw_epsilon_is_massarts():
    assert sm.dkw_epsilon(50, 0.1) == pytest.approx(math.sqrt(math.log(10) / 100), rel=1e-15)


def _dkw_oracle(g, lo, hi, ratio, delta):
    """lo + ∫_lo^hi Φ(Φ⁻¹(max(0, Ŝ(x) - ε)) - r) dx with Ŝ(x) = #{G > x}/n, by a fine Riemann sum on
    the exact steps (Ŝ is constant between sorted samples)."""
    g = sorted(g)
    n, eps, total = len(g), math.sqrt(math.log(1 / delta) / (2 * len(g))), 0.0
    edges = [lo, *g, hi]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if b <= a:
            continue
        x = 0.5 * (a + b)
        s = sum(1 for v in g if v > x) / n
        total += (b - a) * norm.cdf(norm.ppf(max(0.0, s - eps)) - ratio)
    return lo + total


@pytest.mark.parametrize("g, lo, hi", [([1.0, 2.0, 3.0, 4.0], 0.0, 5.0), ([2.0, 2.0, 2.0, 5.0, 5.0], 1.0, 5.0),
                                       ([0.0, 0.0, 1.0], 0.0, 1.0), ([-3.0, -1.0], -4.0, 0.0)])  # fmt: skip
def test_the_dkw_certificate_equals_its_integral(g, lo, hi):
    for ratio in (0.0, 0.7):
        got = sm.smoothed_return_lower_bound(np.array(g), lo, hi, ratio, 0.2)
        assert got == pytest.approx(_dkw_oracle(g, lo, hi, ratio, 0.2), rel=1e-12, abs=1e-12)


def _cp_low(k, n, delta):
    return 0.0 if k == 0 else binomtest(k, n, alternative="greater").proportion_ci(confidence_level=1 - delta).low


def test_survival_bounds_count_strictly_above_and_split_delta_over_the_thresholds():
    g = np.array([1.0, 1.0, 2.0, 3.0, 3.0, 3.0])
    x = np.array([0.5, 1.0, 2.0, 3.0])
    got = sm.survival_lower_bounds(g, x, 0.08)
    for j, k in enumerate((6, 4, 3, 0)):
        assert got[j] == pytest.approx(_cp_low(k, 6, 0.02), abs=1e-12)


def _grid_oracle(g, lo, hi, ratio, delta, thresholds):
    x = sorted({min(max(t, lo), hi) for t in thresholds} - {lo, hi})
    m, n, total = len(x), len(g), 0.0
    edges = [lo, *x, hi]
    for j in range(len(edges) - 1):
        right = edges[j + 1]
        k = sum(1 for v in g if v > right)
        s = 0.0 if j == len(edges) - 2 else (0.0 if k == 0 else beta.ppf(delta / m, k, n - k + 1))
        total += (edges[j + 1] - edges[j]) * norm.cdf(norm.ppf(s) - ratio)
    return lo + total


@pytest.mark.parametrize("thresholds", [[1.5, 2.5], [1.0, 2.0, 3.0], [-5.0, 2.0, 9.0], [0.0, 4.0, 2.0, 2.0]])
def test_the_grid_certificate_equals_its_sum_over_the_thresholds(thresholds):
    """The interval ends are the thresholds clipped into (lo, hi), each interval valued by the
    survival bound at its right end (the last by 0), with δ/m per threshold."""
    g = np.array([1.0, 2.0, 2.0, 3.0, 3.0, 3.5])
    for ratio in (0.0, 0.3):
        got = sm.smoothed_return_lower_bound_grid(g, 0.0, 4.0, ratio, 0.1, thresholds)
        assert got == pytest.approx(_grid_oracle(list(g), 0.0, 4.0, ratio, 0.1, thresholds), rel=1e-12, abs=1e-12)


def test_a_grid_with_no_interior_threshold_certifies_the_lower_end():
    assert sm.smoothed_return_lower_bound_grid(np.array([1.0, 2.0]), 0.0, 3.0, 0.2, 0.1, [0.0, 3.0, 7.0]) == 0.0


def test_the_probability_bound_is_clopper_pearson_then_the_shift():
    for k, n, r, d in ((7, 10, 0.5, 0.05), (10, 10, 0.0, 0.1), (0, 10, 0.3, 0.05), (1, 1, 1.0, 0.2)):
        assert sm.smoothed_probability_lower_bound(k, n, r, d) == pytest.approx(
            float(norm.cdf(norm.ppf(_cp_low(k, n, d)) - r)), abs=1e-12)


def test_the_pilot_grid_has_the_quantiles_and_points_below_the_minimum():
    p = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    got = sm.grid_from_pilot(p, levels=5)
    want = np.unique(np.r_[np.quantile(p, np.linspace(0, 1, 5)), 0.0 - 4.0 * np.array([4, 2, 1, 0.5, 0.25, 0.1])])
    np.testing.assert_allclose(got, want, rtol=0, atol=0)


def test_sigma_is_the_pilots_best_with_ties_to_the_smaller():
    assert sm.choose_sigma({1.0: -3.0, 2.0: -2.0, 4.0: -2.0, 8.0: -5.0}) == 2.0
    assert sm.choose_sigma({16.0: 1.0}) == 16.0
    assert sm.SIGMA_RATIOS == (0.0625, 0.125, 0.25, 0.5, 1.0)


@pytest.mark.parametrize("call, message", [
    (lambda: sm.smoothed_return_lower_bound(np.array([1.0, 9.0]), 0.0, 5.0, 0.1, 0.1), "within the support"),
    (lambda: sm.smoothed_return_lower_bound(np.array([-1.0, 1.0]), 0.0, 5.0, 0.1, 0.1), "within the support"),
    (lambda: sm.smoothed_return_lower_bound_grid(np.array([1.0, 9.0]), 0.0, 5.0, 0.1, 0.1, [1.0]), "within the support"),
    (lambda: sm.smoothed_return_lower_bound(np.array([]), 0.0, 5.0, 0.1, 0.1), "non-empty"),
    (lambda: sm.smoothed_return_lower_bound(np.array([np.nan]), 0.0, 5.0, 0.1, 0.1), "finite numbers"),
    (lambda: sm.smoothed_return_lower_bound(np.array([1.0]), 0.0, 5.0, 0.1, 0.0), "delta must be in"),
    (lambda: sm.smoothed_return_lower_bound(np.array([1.0]), 0.0, 5.0, 0.1, 1.0), "delta must be in"),
    (lambda: sm.smoothed_return_lower_bound(np.array([1.0]), 0.0, 5.0, -0.1, 0.1), "ratio must be finite"),
    (lambda: sm.smoothed_return_lower_bound(np.array([1.0]), 0.0, 5.0, np.inf, 0.1), "ratio must be finite"),
    (lambda: sm.smoothed_probability_lower_bound(5, 4, 0.1, 0.1), "0 <= successes <= n"),
    (lambda: sm.smoothed_probability_lower_bound(-1, 4, 0.1, 0.1), "0 <= successes <= n"),
    (lambda: sm.smoothed_probability_lower_bound(0, 0, 0.1, 0.1), "n >= 1"),
    (lambda: sm.smoothed_probability_lower_bound(1, 4, 0.1, 1.5), "delta must be in"),
])  # fmt: skip
def test_bad_inputs_are_refused_with_the_projects_message(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_the_ends_of_the_support_are_allowed():
    assert sm.smoothed_return_lower_bound(np.array([0.0, 5.0]), 0.0, 5.0, 0.0, 0.5) >= 0.0
    assert sm.smoothed_return_lower_bound_grid(np.array([0.0, 5.0]), 0.0, 5.0, 0.0, 0.5, [2.5]) >= 0.0


def _row_with_spied_flights(monkeypatch, threat):
    """certify_budget's row with _returns replaced by a spy: every flight's (seed, attack,
    smoothed) recorded, fixed returns given back (no episode is flown)."""
    from types import SimpleNamespace

    import certify.smoothing.certificate as C
    from envs import EnvConfig

    calls = []

    def spy(s, threat, sigma, n, seed, attack=None, smoothed=True):
        calls.append((seed, attack, smoothed))
        g = np.linspace(-20.0, -5.0, n)
        return g, np.ones(n, bool), np.ones(n, bool)

    def spy_episodes(s, threat, sigma, n, seed, attack=None, smoothed=True):  # the gnss-seq row's clean flights
        calls.append((seed, attack, smoothed))
        rew = [np.full(60, -0.2 - 0.01 * i) for i in range(n)]
        return SimpleNamespace(rew=rew, terminated=np.ones(n, bool), conflict_steps=np.zeros(n, int),
                               discounted_returns=lambda gamma: np.array([np.sum(r * gamma ** np.arange(60)) for r in rew]))  # fmt: skip

    monkeypatch.setattr(C, "_returns", spy)
    monkeypatch.setattr(C, "_episodes", spy_episodes)
    s = SimpleNamespace(support=(-50.0, 0.0), env_config=EnvConfig(), pilot_episodes=20, episodes=40, attack_episodes=10,
                        delta=0.05, seed=11, gamma=0.99)  # fmt: skip
    return C.certify_budget(s, threat, 0.05), calls, s


@pytest.mark.parametrize("threat", ["gnss", "gnss-seq"])
def test_the_rows_flights_use_seeds_of_their_own_and_label_the_bias_they_fly(monkeypatch, threat):
    import certify.smoothing.certificate as C

    row, calls, s = _row_with_spied_flights(monkeypatch, threat)
    pilots = [c for c in calls if c[1] is None and c[0] != s.seed]
    cert = [c for c in calls if c[1] is None and c[0] == s.seed]
    attacked = [c for c in calls if c[1] is not None]
    assert {c[0] for c in pilots} == {s.seed + C.PILOT_SEED_OFFSET} and len(cert) == 1
    assert attacked and {c[0] for c in attacked} == {s.seed + 1}  # never the certificate's episodes
    aware = sum(isinstance(c[1], C.AdaptiveBias) and c[1].noise_draws > 0 for c in attacked)
    assert aware == (threat == "gnss-seq")  # the noise-aware spoofer flies the smoothed pipeline only: on the plain
    assert sum(c[2] for c in attacked) == len(row["attacks"]) == len(attacked) - sum(c[2] for c in attacked) + aware
    labels = [r["attack"] for r in row["attacks"]]
    assert labels[:3] == ["bias (0.05, 0, 0)", "bias (0, 0.05, 0)", "bias (0, 0, 0.05)"]
    assert labels[3:6] == ["bias (-0.05, 0, 0)", "bias (0, -0.05, 0)", "bias (0, 0, -0.05)"]
    np.testing.assert_allclose(attacked[0][1][0], [0.05, 0.0, 0.0])  # the label's vector is the one flown
    assert any(lab.startswith("MPC spoofer") for lab in labels) == (threat == "gnss-seq")


@pytest.mark.parametrize("threat, per_step", [("gnss", False), ("gnss-seq", True)])
def test_each_gnss_row_draws_its_own_kind_of_smoothing_noise(monkeypatch, threat, per_step):
    """The constant-bias row smooths with one offset per episode, the sequence row with a fresh one
    every step (certificate.py's per_step choice)."""
    from types import SimpleNamespace

    import certify.smoothing.certificate as C
    from envs import EnvConfig

    seen = []

    class Spy:
        def __init__(self, sigma, inner=None, per_step=False):
            seen.append(per_step)
            raise RuntimeError("stop here")

    monkeypatch.setattr(C, "PositionSmoothing", Spy)
    with pytest.raises(RuntimeError, match="stop here"):
        C._returns(SimpleNamespace(env_config=EnvConfig()), threat, 0.1, 2, 0)
    assert seen == [per_step]


def test_every_bound_of_the_row_is_taken_at_a_third_of_delta(monkeypatch):
    import certify.smoothing.certificate as C

    deltas = []
    real = C.smoothed_return_lower_bound_grid
    monkeypatch.setattr(C, "smoothed_return_lower_bound_grid", lambda *a: deltas.append(a[4]) or real(*a))
    _, _, s = _row_with_spied_flights(monkeypatch, "gnss")
    assert deltas and all(d == s.delta / 3 for d in deltas)  # the pilots' and the certificate's


def test_the_observation_rows_transfer_attack_spends_exactly_its_l2_budget_over_the_episode():
    from types import SimpleNamespace

    import certify.smoothing.certificate as C
    from envs import EnvConfig

    s = SimpleNamespace(norm_std=np.ones(9), env_config=EnvConfig(), critic=None)
    (label, r), = C._attacks("obs", 2.0, s)
    assert r * math.sqrt(9 * s.env_config.max_steps) == pytest.approx(2.0, rel=1e-12) and "transfer" in label


def test_the_smoothed_attack_draws_the_rows_noise_scale_and_spends_its_budget_over_the_burst(monkeypatch):
    from types import SimpleNamespace

    import certify.smoothing.certificate as cert

    got = {}
    import agents.obs_attacks as oa

    monkeypatch.setattr(oa, "SmoothedCriticPGD", lambda radius, scale: got.update(radius=radius, scale=scale))
    s = SimpleNamespace(actor=SimpleNamespace(normalizer=None), critic=None, norm_std=np.array([1.0, 2.0, 4.0]))
    cert._smoothed_attack(s, 3.0, 2.0, 0)
    np.testing.assert_array_equal(got["scale"], [3.0, 6.0, 12.0])
    assert got["radius"] == 2.0 / math.sqrt(3 * cert.BURST_STEPS)


def test_the_smoothed_policy_acts_on_the_observation_plus_its_scaled_noise():
    # SmoothedPolicy (certify/smoothing/certificate.py): the actor on obs + σ·σ_norm·ξ, ξ ~ N(0, I)
    # from its own stream; an oracle written apart: the same stream, the sum by hand
    from pathlib import Path

    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from certify.smoothing.certificate import SmoothedPolicy

    bundle = load_policy(Path(__file__).resolve().parents[1] / "policies" / "ddpg")
    std = bundle.actor.normalizer.std.detach().double().numpy()
    obs = np.random.default_rng(3).normal(2.0, 3.0, (16, std.size))
    plain = NumpyPolicy(bundle.actor)
    for sigma, seed in ((0.5, 7), (2.0, 11)):
        smoothed = SmoothedPolicy(bundle.actor, std, sigma, seed)
        rng = np.random.default_rng([seed, 0x5300])
        for _ in range(2):  # a fresh draw per call
            noise = rng.standard_normal(obs.shape)
            np.testing.assert_array_equal(smoothed(obs), plain(obs + sigma * std * noise))
    np.testing.assert_array_equal(SmoothedPolicy(bundle.actor, std, 0.0, 1)(obs), plain(obs))


def test_the_adaptive_spoofer_is_noise_blind_unless_given_draws_and_blind_on_the_plain_policy():
    from certify.smoothing.certificate import AdaptiveBias

    assert AdaptiveBias(0.05).noise_draws == 0  # the noise-blind MPC spoofer
    aware = AdaptiveBias(0.05, 4)
    assert aware.flown_on(True) == aware and aware.flown_on(False) == AdaptiveBias(0.05)
