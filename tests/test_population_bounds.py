"""Population bounds by simulation against a known truth: the betting bounds on a mean, the
episode-level bootstrap bound on W1, and the policy-smoothing certificate. Every coverage test
is paired with one that shows the harness can see a broken bound (a planted bug turns it red)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from certify.smoothing.bounds import (
    grid_from_pilot,
    shifted,
    smoothed_probability_lower_bound,
    smoothed_return_lower_bound,
    smoothed_return_lower_bound_grid,
)
from certify.stats.bounded_means import (
    _bets,
    betting_lower_bound,
    betting_upper_bound,
    empirical_bernstein_lower_bound,
    hoeffding_lower_bound,
    log_capital,
    normal_half_width,
)
from certify.stats.episode_bootstrap import w1_upper_bound_episodes
from certify.stats.wasserstein import w1

DELTA = 0.05
SLACK = 0.02  # coverage must be at least 1 - delta - SLACK


def coverage(bound, sampler, truth: float, reps: int, seed: int) -> float:
    """Fraction of repetitions in which the lower bound `bound(sample)` is <= truth."""
    rng = np.random.default_rng(seed)
    return float(np.mean([bound(sampler(rng)) <= truth for _ in range(reps)]))


# -- laws with a known mean ------------------------------------------------------------------
def beta_law(rng, n=200):
    return rng.beta(2.0, 5.0, n)  # mean 2/7 on [0, 1]


def rare_low_law(rng, n=30):
    """Mass 0.02 at 0, else 1: a normal interval from 30 samples misses it about half the time."""
    return np.where(rng.random(n) < 0.02, 0.0, 1.0)


def report_like_law(rng, n=300):
    """Returns like the report's (mean -54, sd 2.5) inside the sound support [-527.6, 2.4]."""
    return np.clip(-54.0 + 2.5 * rng.standard_normal(n), -527.6, 2.4)


@pytest.mark.parametrize("law,truth,lo,hi", [(beta_law, 2 / 7, 0.0, 1.0), (rare_low_law, 0.98, 0.0, 1.0),
                                            (report_like_law, -54.0, -527.6, 2.4)])  # fmt: skip
def test_betting_bounds_cover_the_mean_at_one_minus_delta(law, truth, lo, hi):
    w = hi - lo
    assert coverage(lambda x: betting_lower_bound(x, lo, DELTA, w), law, truth, 300, 1) >= 1 - DELTA - SLACK
    assert coverage(lambda x: -betting_upper_bound(x, hi, DELTA, w), law, -truth, 300, 2) >= 1 - DELTA - SLACK


def test_the_coverage_harness_sees_a_bound_that_is_too_narrow():
    # the normal approximation on a rare low mass, and a betting bound moved up by half its width
    normal = coverage(lambda x: x.mean() - normal_half_width(x, DELTA) if x.std() > 0 else x.mean(), rare_low_law,
                      0.98, 300, 3)  # fmt: skip
    assert normal < 1 - DELTA - SLACK
    half = coverage(lambda x: (x.mean() + betting_lower_bound(x, 0.0, DELTA, 1.0)) / 2, beta_law, 2 / 7, 300, 4)
    assert half < 1 - DELTA - SLACK


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 10, allow_nan=False), min_size=2, max_size=40), st.floats(0.01, 10))
def test_capital_is_non_increasing_in_the_candidate_mean(xs, m0):
    y = np.asarray(xs)
    bets = _bets(y, DELTA, 10.0)
    grid = np.linspace(m0 / 10, m0, 16)
    k = log_capital(y, grid, bets)
    assert np.all(np.diff(k) <= 1e-9)


def test_betting_is_within_1_5x_the_normal_width_when_the_support_is_tight():
    # the Issue's width target, where the support does not dominate: [0, 1] data, 1,000 samples
    rng = np.random.default_rng(5)
    x = rng.beta(2.0, 5.0, 1000)
    width = x.mean() - betting_lower_bound(x, 0.0, DELTA, 1.0)
    assert 0 < width <= 1.5 * normal_half_width(x, DELTA)


def test_reference_bounds_match_their_formulas():
    rng = np.random.default_rng(6)
    x = rng.random(50)
    v = np.var(x, ddof=1)
    eb = x.mean() - math.sqrt(2 * v * math.log(2 / DELTA) / 50) - 7 * math.log(2 / DELTA) / (3 * 49)
    assert empirical_bernstein_lower_bound(x, 0, 1, DELTA) == pytest.approx(eb)
    assert hoeffding_lower_bound(x, 0, 1, DELTA) == pytest.approx(x.mean() - math.sqrt(math.log(1 / DELTA) / 100))
    # betting beats both on low-variance data
    y = 0.5 + 0.01 * rng.standard_normal(2000)
    assert betting_lower_bound(y, 0, DELTA, 1.0) > empirical_bernstein_lower_bound(y, 0, 1, DELTA)


def test_betting_refuses_a_sample_outside_its_support():
    with pytest.raises(ValueError, match="lower end"):
        betting_lower_bound(np.array([0.0, -1.0, 2.0]), 0.0, DELTA, 1.0)


# -- episode-level bootstrap of W1 -------------------------------------------------------------
def clustered(rng, n, shift, tau=1.0, t_max=12):
    """Episodes with a random level each (the dependence that transition resampling ignores)."""
    lens = rng.integers(t_max // 2, t_max + 1, n)
    level = rng.normal(0.0, tau, n)
    return np.concatenate([shift + level[i] + 0.3 * rng.standard_normal(lens[i]) for i in range(n)]), lens


def _population_w1(shift: float, seed: int) -> float:
    rng = np.random.default_rng(seed)
    a, la = clustered(rng, 60_000, shift)
    k, lk = clustered(rng, 60_000, 0.0)
    return w1(a, k)


@pytest.fixture(scope="module")
def true_w1_shifted():
    return _population_w1(0.5, 100)


def _w1_coverage(truth, shift, reps, per_episode=True, seed=7):
    rng = np.random.default_rng(seed)
    hits = 0
    for r in range(reps):
        a, la = clustered(rng, 30, shift)
        k, lk = clustered(rng, 30, 0.0)
        if not per_episode:  # the planted bug: every transition its own unit
            la, lk = np.ones(a.size, dtype=int), np.ones(k.size, dtype=int)
        hits += w1_upper_bound_episodes(a, la, k, lk, DELTA, resamples=1000, seed=r).upper >= truth
    return hits / reps


def test_w1_upper_bound_covers_on_clustered_episodes_and_transition_resampling_does_not(true_w1_shifted):
    assert _w1_coverage(true_w1_shifted, 0.5, 120) >= 1 - DELTA - SLACK
    assert _w1_coverage(true_w1_shifted, 0.5, 120, per_episode=False) < 1 - DELTA - SLACK


def test_w1_upper_bound_covers_when_the_laws_are_equal():
    # truth 0: an upper bound covers whenever it is >= 0; it must also not be degenerate (all > 0)
    rng = np.random.default_rng(8)
    for r in range(20):
        a, la = clustered(rng, 30, 0.0)
        k, lk = clustered(rng, 30, 0.0)
        res = w1_upper_bound_episodes(a, la, k, lk, DELTA, resamples=1000, seed=r)
        assert res.upper >= res.estimate * 0.999 and res.upper > 0
        assert res.estimate == pytest.approx(w1(a, k))


# -- policy smoothing ------------------------------------------------------------------------
def test_smoothing_bound_meets_the_known_worst_case_of_a_threshold_policy():
    """1-D: reward 1 iff x + δ + η > 0, η ~ N(0, σ²), x = 1. The worst attacker within |δ| <= B moves
    x to 1 - B: P = Φ((1 - B)/σ), exactly the Gaussian shift of the clean Φ(1/σ). The certificate
    from clean samples must stay below it and come within the sampling slack of it."""
    rng = np.random.default_rng(9)
    sigma, B, n = 1.0, 0.5, 20_000
    clean = (1.0 + sigma * rng.standard_normal(n) > 0).astype(float)
    worst = norm.cdf((1.0 - B) / sigma)
    for cert in (smoothed_return_lower_bound(clean, 0.0, 1.0, B / sigma, DELTA),
                 smoothed_probability_lower_bound(int(clean.sum()), n, B / sigma, DELTA)):  # fmt: skip
        assert worst - 0.03 <= cert <= worst
    # a planted bug (half the shift) certifies more than the worst attacker leaves: red
    assert smoothed_probability_lower_bound(int(clean.sum()), n, B / (2 * sigma), DELTA) > worst


def test_smoothing_bound_is_below_an_adaptive_attack_on_a_multi_step_toy():
    """H steps, reward 1 per step with x_t + δ_t + η_t > 0; the attacker spends its total budget B
    evenly (B/sqrt(H) per step, total ℓ2 = B). The certified expected return stays below."""
    rng = np.random.default_rng(10)
    H, sigma, B, n = 5, 1.0, 1.0, 20_000
    x = np.array([0.8, 1.2, 0.5, 1.0, 1.5])
    clean = np.sum(x + sigma * rng.standard_normal((n, H)) > 0, axis=1).astype(float)
    attacked = np.sum(x - B / math.sqrt(H) + sigma * rng.standard_normal((n, H)) > 0, axis=1)
    cert = smoothed_return_lower_bound(clean, 0.0, H, B / sigma, DELTA)
    assert cert <= attacked.mean() - 3 * attacked.std() / math.sqrt(n)


def test_grid_certificate_covers_the_attacked_mean_and_is_tighter_than_dkw_with_a_loose_support():
    """Returns in a narrow band far above the support's lower end (as on the UAV): the worst
    attacker within B shifts the Gaussian input; its mean return is known in closed form."""
    sigma, B, lo, hi = 1.0, 0.5, -60.0, -40.0

    def episode(z):  # a smooth, increasing function of the smoothed input
        return -50.0 + 3.0 * np.tanh(z)

    rng = np.random.default_rng(12)
    attacked = episode(-B + sigma * rng.standard_normal(400_000)).mean()
    grid = grid_from_pilot(episode(sigma * rng.standard_normal(500)))
    hits = bug_hits = 0
    for _ in range(100):
        g = episode(sigma * rng.standard_normal(4000))
        cert = smoothed_return_lower_bound_grid(g, lo, hi, B / sigma, DELTA, grid)
        hits += cert <= attacked
        assert cert > smoothed_return_lower_bound(g, lo, hi, B / sigma, DELTA)  # tighter than the DKW band
        # a planted bug, a quarter of the Gaussian shift: the harness must see it fail
        bug_hits += smoothed_return_lower_bound_grid(g, lo, hi, B / (4 * sigma), DELTA, grid) <= attacked
    assert hits / 100 >= 1 - DELTA - SLACK
    assert bug_hits / 100 < 1 - DELTA - SLACK


def test_smoothing_at_zero_radius_is_a_dkw_lower_bound_on_the_mean():
    rng = np.random.default_rng(11)
    reps, n = 300, 100
    hits = 0
    for _ in range(reps):
        g = rng.beta(2, 5, n)
        b = smoothed_return_lower_bound(g, 0.0, 1.0, 0.0, DELTA)
        assert g.mean() - math.sqrt(math.log(1 / DELTA) / (2 * n)) - 1e-12 <= b <= g.mean()
        hits += b <= 2 / 7
    assert hits / reps >= 1 - DELTA - SLACK


def test_the_gaussian_shift_keeps_certain_events_and_impossible_ones():
    assert shifted(0.0, 1.0) == 0.0 and shifted(1.0, 0.0) == 1.0
    assert shifted(0.5, 1.0) == pytest.approx(norm.cdf(-1.0))


# -- the sound return support ----------------------------------------------------------------
@pytest.mark.parametrize("attack,kwargs", [("none", {}), ("fixed", {"bias": 3.0}), ("dynamic", {})])
def test_every_reward_and_return_lies_inside_the_sound_support(attack, kwargs):
    from certify.stats.return_support import return_support, reward_bounds_per_step
    from envs import EnvConfig
    from envs.rollout import make_attacked_vector_env

    cfg = EnvConfig(num_obstacles=4, spoof_planner=True, max_steps=300, start_jitter=2.0)
    lo, _, hi_goal = reward_bounds_per_step(cfg)
    g_lo, g_hi = return_support(cfg, 0.99)
    env = make_attacked_vector_env(cfg, 64, attack, **kwargs)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    active, ret = np.ones(64, dtype=bool), np.zeros(64)
    for t in range(cfg.max_steps):
        # extreme random actions: the flow field's parameters at their limits, so the UAV wanders
        _, r, term, trunc, _ = env.step(rng.choice([-1.0, 1.0], size=(64, 3)))
        assert np.all((lo[t] <= r[active]) & (r[active] <= hi_goal[t]))
        ret[active] += 0.99**t * r[active]
        active &= ~(term | trunc)
        if not active.any():
            break
    assert np.all((g_lo <= ret) & (ret <= g_hi))
    # tighter than the constant per-step range times the horizon (the previous sound range)
    assert g_hi - g_lo < (hi_goal.max() - lo.min()) * (1 - 0.99**cfg.max_steps) / 0.01 / 2


def test_the_goal_bonus_ends_the_episode_where_it_is_paid():
    """At d_goal == goal_radius exactly the bonus is paid, so the episode must end there (the sound
    support counts the bonus once). The dynamics do not depend on goal_radius: a twin env with the
    radius set to the distance one step reaches lands on the boundary exactly."""
    from envs import EnvConfig, UAVDeconflictionVectorEnv

    probe = UAVDeconflictionVectorEnv(1, config=EnvConfig(start_jitter=0.0, goal=(0.5, 2.0, 5.0)))
    probe.reset(seed=0)
    probe.step(np.zeros((1, 3)))
    d = float(np.linalg.norm(probe.true_position[0] - np.asarray(probe.config.goal)))
    env = UAVDeconflictionVectorEnv(1, config=EnvConfig(start_jitter=0.0, goal=(0.5, 2.0, 5.0), goal_radius=d))
    env.reset(seed=0)
    _, r, term, trunc, _ = env.step(np.zeros((1, 3)))
    assert float(np.linalg.norm(env.true_position[0] - np.asarray(env.config.goal))) == d  # on the boundary
    bonus = env.config.reward_weights[1] * env.config.goal_bonus
    assert r[0] > bonus - 1.0 and term[0]  # paid, and the episode ends where it is paid
