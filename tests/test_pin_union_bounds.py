"""Pins of every union bound a certificate states, by counting its statements: each inner bound's
δ is recorded where it is computed, and the shares of one statement must add up to the δ it
claims (a share too large makes the stated confidence false; the review's planted bugs ran the
four betting bounds at δ/2 each and the three smoothing statements at δ each). Also the
multi-seed percentile intervals at their level, and VecNormalize's variances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from certify.bounds import certificate as C
from certify.smoothing import certificate as SC
from certify.stats import bounded_means as BM
from certify.stats import multiseed as MS


def _recording(monkeypatch, module, names: list[str], calls: list):
    """Wrap module.name for each name: calls gets (name, delta) for every outermost call (delta
    found by the parameter's name or position; a wrapped function calling another, as an upper
    bound calls the lower one on the mirrored sample, is one statement, not two)."""
    import inspect

    depth = [0]
    for name in names:
        real = getattr(module, name)
        params = list(inspect.signature(real).parameters)
        at = params.index("delta")

        def wrapped(*a, _real=real, _name=name, _at=at, **kw):
            if depth[0] == 0:
                calls.append((_name, kw["delta"] if "delta" in kw else a[_at]))
            depth[0] += 1
            try:
                return _real(*a, **kw)
            finally:
                depth[0] -= 1

        monkeypatch.setattr(module, name, wrapped)


@pytest.mark.parametrize("delta", [0.05, 0.01, 0.2])
def test_the_four_betting_bounds_of_the_population_statement_share_its_delta(monkeypatch, delta):
    calls: list = []
    _recording(monkeypatch, BM, ["betting_lower_bound", "betting_upper_bound"], calls)
    rng = np.random.default_rng(0)
    a, k = rng.uniform(-60, -20, 40), rng.uniform(-60, -20, 50)
    pop = C.population_bounds(a, k, (-100.0, 0.0), delta)
    assert [n for n, _ in calls].count("betting_lower_bound") == 2 and len(calls) == 4
    assert math.fsum(d for _, d in calls) == pytest.approx(delta, rel=1e-12)  # the union: exactly δ, no more
    assert pop.delta == delta


def test_the_four_betting_bounds_each_cover_at_their_share_and_the_union_is_tight():
    """Each bound is the one-sided bound at δ/4: recomputed apart at δ/4 it is equal; at δ/2 it is narrower."""
    rng = np.random.default_rng(1)
    a, k = rng.uniform(-60, -20, 40), rng.uniform(-60, -20, 50)
    pop = C.population_bounds(a, k, (-100.0, 0.0), 0.05)
    assert pop.lower_a == BM.betting_lower_bound(a, -100.0, 0.05 / 4, 100.0)
    assert pop.upper_k == BM.betting_upper_bound(k, 0.0, 0.05 / 4, 100.0)
    assert BM.betting_lower_bound(a, -100.0, 0.05 / 2, 100.0) > pop.lower_a


class _Counted:
    """Stand-ins for the flights of certify_budget: synthetic returns, no env."""

    def __init__(self):
        self.rng = np.random.default_rng(3)

    def returns(self, s, threat, sigma, n, seed, attack=None, smoothed=True):
        g = self.rng.uniform(-80, -20, n)
        return g, self.rng.random(n) < 0.9, self.rng.random(n) < 0.95


@pytest.mark.parametrize("delta", [0.05, 0.1])
def test_the_smoothing_rows_three_statements_share_its_delta(monkeypatch, delta):
    from types import SimpleNamespace

    stub = _Counted()
    monkeypatch.setattr(SC, "_returns", stub.returns)
    monkeypatch.setattr(SC, "_attacks", lambda threat, budget, s: [("a stand-in attack", None)])
    calls: list = []
    _recording(monkeypatch, SC, ["smoothed_return_lower_bound_grid", "smoothed_probability_lower_bound"], calls)
    s = SimpleNamespace(support=(-100.0, 0.0), pilot_episodes=60, episodes=300, attack_episodes=20, delta=delta, seed=0)
    row = SC.certify_budget(s, "gnss", 0.5)
    n_pilots = len(SC.SIGMA_RATIOS)
    stated = calls[n_pilots:]  # the pilots choose σ on other episodes: no statement rests on them
    assert [n for n, _ in stated] == ["smoothed_return_lower_bound_grid"] + ["smoothed_probability_lower_bound"] * 2
    assert math.fsum(d for _, d in stated) == pytest.approx(delta, rel=1e-12)
    assert row["delta"] == delta


def test_the_bootstrap_interval_is_the_percentile_interval_at_its_level():
    """The interval's ends are the (1-c)/2 and (1+c)/2 quantiles of the bootstrap values the
    statistic itself returned (recorded through the statistic: no copy of the resampling)."""
    rng = np.random.default_rng(4)
    scores = rng.normal(size=(5, 3))
    for confidence in (0.95, 0.9, 0.5):
        seen: list = []

        def stat(m, seen=seen):
            v = MS.iqm(m)
            seen.append(v)
            return v

        point, lo, hi = MS.stratified_bootstrap_ci(scores, stat, reps=400, confidence=confidence, seed=1)
        boot = np.array(seen[:400])
        a = (1 - confidence) / 2
        assert (lo, hi) == tuple(np.quantile(boot, [a, 1 - a]))
        assert point == MS.iqm(scores)


def test_the_improvement_interval_is_the_percentile_interval_at_its_level(monkeypatch):
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(5, 2)), rng.normal(size=(5, 2)) + 0.3
    seen: list = []
    real = MS.probability_of_improvement

    def rec(a, b):
        v = real(a, b)
        seen.append(v)
        return v

    monkeypatch.setattr(MS, "probability_of_improvement", rec)
    _, lo, hi = MS.poi_ci(x, y, reps=300, confidence=0.9, seed=2)
    a = (1 - 0.9) / 2
    assert (lo, hi) == tuple(np.quantile(np.array(seen[:300]), [a, 1 - a]))


def test_wider_confidence_gives_a_wider_interval_from_the_same_draws():
    scores = np.random.default_rng(6).normal(size=(6, 2))
    _, lo95, hi95 = MS.stratified_bootstrap_ci(scores, reps=500, confidence=0.95, seed=3)
    _, lo90, hi90 = MS.stratified_bootstrap_ci(scores, reps=500, confidence=0.90, seed=3)
    assert lo95 < lo90 and hi90 < hi95


@pytest.mark.parametrize("var", [[-1.0, 1.0, 1.0], [1.0, -1e-12, 1.0], [float("nan"), 1.0, 1.0], [float("inf"), 1.0, 1.0]])
def test_a_vecnormalize_with_a_negative_or_non_finite_variance_is_refused(tmp_path, var):
    sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed")
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from certify.foreign.sb3_zip import ForeignModelError
    from certify.foreign.vecnormalize import load_vecnormalize

    assert sb3
    v = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    v.obs_rms.var = np.array(var)
    v.save(tmp_path / "vn.pkl")
    with pytest.raises(ForeignModelError, match="var >= 0"):
        load_vecnormalize(tmp_path / "vn.pkl")
    v.obs_rms.var = np.array([0.0, 1.0, 2.0])  # a zero variance is a constant coordinate: allowed
    v.save(tmp_path / "ok.pkl")
    np.testing.assert_array_equal(load_vecnormalize(tmp_path / "ok.pkl").var, [0.0, 1.0, 2.0])


def test_a_foreign_reports_two_sided_population_bound_splits_its_delta(monkeypatch):
    from certify.foreign import report as FR

    calls: list = []
    _recording(monkeypatch, FR, ["betting_lower_bound", "betting_upper_bound"], calls)
    FR.population(np.random.default_rng(7).uniform(-10, 0, 30), -12.0, 0.0, 0.04)
    assert sorted(n for n, _ in calls) == ["betting_lower_bound", "betting_upper_bound"]
    assert math.fsum(d for _, d in calls) == pytest.approx(0.04, rel=1e-12)


def test_every_budget_of_every_threat_gets_its_own_smoothing_row(monkeypatch):
    seen = []
    monkeypatch.setattr(SC, "certify_budget", lambda s, threat, b: seen.append((threat, b)) or {"threat": threat, "budget": b})
    rows = SC.smoothing_certificates(object(), {"gnss": [0.25, 0.5], "obs": [1.0]})
    assert seen == [("gnss", 0.25), ("gnss", 0.5), ("obs", 1.0)] and [r["budget"] for r in rows] == [0.25, 0.5, 1.0]


def test_the_smoothing_flags_are_the_episodes_own_goal_and_conflict_free_outcomes(monkeypatch):
    """_returns' flags are what the probability bounds count: reached the goal, and no conflict step at all."""
    from types import SimpleNamespace

    conflicts = np.array([0, 3, 0, 1, 0])
    terminated = np.array([True, False, True, True, False])

    class Ep:
        def discounted_returns(self, gamma):
            return np.arange(5.0) * gamma

    ep = Ep()
    ep.terminated, ep.conflict_steps = terminated, conflicts
    monkeypatch.setattr(SC, "collect", lambda *a, **k: ep)
    s = SimpleNamespace(actor=None, norm_std=np.ones(9), nominal=None, gamma=0.5, env_config=None)
    for threat in ("gnss", "obs"):
        g, goal, safe = SC._returns(s, threat, 0.5, 5, 0, smoothed=False)
        np.testing.assert_array_equal(g, np.arange(5.0) * 0.5)
        assert goal.tolist() == terminated.tolist() and safe.tolist() == [True, False, True, False, True]
