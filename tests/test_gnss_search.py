"""The searched constant GNSS bias (certify/attacks/gnss_search.py): it stays in its threat set (a constant
bias of norm β, at every step), finds a known best direction where random directions average it
away, reports for each episode what that episode flies under the direction it chose; and the
attack suite counts each threat only within the budgets it lies in (the dynamic attack, norm cap
8, is not "within budget 1")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks import gnss_search as gs
from certify.attacks.threats import Threat
from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.rollout import EpisodeMetrics, MetricsRecorder, fly
from envs.row_attacks import RowBiasAttack

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ddpg():
    b = load_policy(ROOT / "policies" / "ddpg")
    return NumpyPolicy(b.actor), EnvConfig.from_dict({**b.env_config.to_dict(), "num_obstacles": 2, "spoof_planner": True})


class _Offsets:
    """Records the applied GNSS offset (perceived - true position) of every live row at every step."""

    def reset(self, obs, info):
        self.first = info["perceived_position"] - info["true_position"]
        self.seen = []

    def step(self, t, s, active):
        off = s.info["perceived_position"] - s.info["true_position"]
        self.seen.append((off[active], s.info["attack_bias"][active], np.flatnonzero(active)))


def _violations(biases: np.ndarray, beta: float, cfg: EnvConfig, seeds) -> int:
    """Steps whose applied offset is not the row's constant bias of norm <= β (to float64 rounding:
    the norm of β·u for a unit u can exceed β by an ulp; 1e-12 on the offset, a float64 sum)."""
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(len(biases), config=cfg), RowBiasAttack(biases))
    rec = _Offsets()
    fly(env, lambda o: np.zeros((len(biases), 3)), 60, [rec], seed=list(seeds))
    cap = beta * (1 + 1e-12)
    bad = int(np.sum(np.linalg.norm(rec.first, axis=1) > cap))
    for off, bias, rows in rec.seen:
        bad += int(np.sum(np.linalg.norm(bias, axis=1) > cap))
        bad += int(np.sum(np.abs(bias - biases[rows]) > 0))
        bad += int(np.sum(np.abs(off - biases[rows]) > 1e-12))
    return bad


def test_every_candidate_is_a_constant_bias_of_norm_beta_at_every_step(ddpg):
    _, cfg = ddpg
    dirs = gs.candidate_directions(38)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(dirs[:6], np.vstack([np.eye(3), -np.eye(3)]))
    cones = gs._cone(dirs[:5], 0.3, 7, np.random.default_rng(0))
    np.testing.assert_allclose(np.linalg.norm(cones, axis=2), 1.0, atol=1e-15)
    assert np.all(np.sum(cones * dirs[:5, None, :], axis=2) >= np.cos(0.3) - 1e-12)  # inside the cone
    assert _violations(0.7 * dirs, 0.7, cfg, range(38)) == 0


def test_a_planted_budget_violation_is_caught(ddpg):
    _, cfg = ddpg
    assert _violations(0.7 * 1.01 * gs.candidate_directions(12), 0.7, cfg, range(12)) > 0


def test_the_search_finds_a_known_best_direction_that_random_directions_average_away(monkeypatch):
    """A stand-in for the flight whose return is -b·u* (u* known, off every candidate): the coarse
    sphere and the cone refinements get within a few degrees of it; random directions average 0."""
    u = np.array([0.48, -0.6, 0.64])
    u /= np.linalg.norm(u)

    def fake_fly(policy, cfg, seeds, biases):
        r = -biases @ u
        n = len(seeds)
        return EpisodeMetrics(r, np.zeros(n, bool), np.ones(n, np.int64), np.zeros(n, np.int64), np.zeros(n),
                              np.zeros(n), np.zeros(n))  # fmt: skip

    monkeypatch.setattr(gs, "_fly", fake_fly)
    res = gs.searched_constant_bias(None, EnvConfig(), 20, 0, 2.0)
    assert np.all(res.metrics.reward <= -2.0 * np.cos(np.radians(6)))
    assert np.all(res.directions @ u >= np.cos(np.radians(6)))
    coarse = gs.searched_constant_bias(None, EnvConfig(), 20, 0, 2.0, rounds=0)
    assert np.all(res.metrics.reward <= coarse.metrics.reward)  # refinement only ever improves
    rng = np.random.default_rng(1)
    d = rng.standard_normal((2000, 3))
    assert abs(np.mean(-2.0 * (d / np.linalg.norm(d, axis=1, keepdims=True)) @ u)) < 0.1
    assert res.flown == 20 * (38 + 2 * 8)


@pytest.mark.slow
def test_each_episode_flies_what_the_search_reports_under_the_direction_it_chose(ddpg):
    policy, cfg = ddpg
    res = gs.searched_constant_bias(policy, cfg, 6, 100, 1.0, candidates=14, rounds=1, refine=4)
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(6, config=cfg), RowBiasAttack(1.0 * res.directions))
    rec = MetricsRecorder()
    fly(env, lambda o: policy(o), cfg.max_steps, [rec], seed=list(range(100, 106)))
    again = rec.metrics()
    # equal up to the actor's float32 rounding at another batch size (the search flies 84 rows, this
    # 6), which a 500-step spoofed episode amplifies to about 1e-6 of its return (certify.runner.sweep)
    np.testing.assert_allclose(again.reward, res.metrics.reward, rtol=1e-4)
    np.testing.assert_array_equal(again.steps, res.metrics.steps)
    # and it is at least as strong as each axis direction on each of those episodes
    for axis in gs.candidate_directions(6):
        env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(6, config=cfg), RowBiasAttack(np.tile(axis, (6, 1))))
        r = MetricsRecorder()
        fly(env, lambda o: policy(o), cfg.max_steps, [r], seed=list(range(100, 106)))
        assert np.all(res.metrics.reward <= r.metrics().reward + 1e-4 * np.abs(r.metrics().reward))


def test_threats_count_only_within_the_budgets_they_lie_in():
    assert Threat.parse("fixed-search:1").counts_within(1.0) and not Threat.parse("fixed-search:2").counts_within(1.0)
    assert not Threat.parse("dynamic").counts_within(1.0) and Threat.parse("dynamic").counts_within(8.0)
    assert Threat.parse("fixed-search:1.0").spec() == "fixed-search:1"


@pytest.mark.slow
def test_the_suite_never_calls_the_norm_8_luring_attack_strongest_within_budget_1(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "a"
    r = subprocess.run([sys.executable, "-m", "certify", "attack", "--policy", str(ROOT / "policies" / "ddpg"),
                        "--threats", "random,fixed-search,dynamic", "--budget", "1,8", "--episodes", "4", "--density",
                        "2", "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "attacks.json").read_text())
    assert doc["budgets"]["1"]["strongest"] in ("random:1", "fixed-search:1")
    assert doc["budgets"]["1"]["strongest_at_budget"] != "dynamic"
    within8 = [t for b in ("1", "8") for t in doc["budgets"][b]["threats"]]
    assert doc["budgets"]["8"]["strongest_selection_return_mean"] == min(t["return_mean"] for t in within8)


def test_the_reports_collector_flies_the_searched_bias_never_a_clean_flight(ddpg):
    """The report certifies the suite's strongest threat; for fixed-search that condition must be
    flown under the searched biases (norm β at every step), not silently clean."""
    from certify.runner.collect import collect

    policy, cfg = ddpg
    actor = load_policy(ROOT / "policies" / "ddpg").actor
    ep = collect(actor, cfg, Threat.parse("fixed-search:1"), 3, seed=5, record=("attack_bias",))
    for bias in ep.info["attack_bias"]:
        np.testing.assert_allclose(np.linalg.norm(bias[1:], axis=1), 1.0, rtol=1e-12)
    with pytest.raises(ValueError, match="searched per episode"):
        Threat.parse("fixed-search:1").wrapper()
