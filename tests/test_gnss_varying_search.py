"""The searched time-varying GNSS bias (certify/attacks/gnss_search.py, `varying-search:β`): every
sequence it flies keeps ||b_t|| <= β at every step, the env applies the sequence step by step,
the search is never weaker than the constant search it starts from, and what it reports for an
episode is what that episode flies under the sequence it chose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks import gnss_search as gs
from certify.attacks.threats import Threat, kinds
from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.rollout import EpisodeMetrics, MetricsRecorder, fly
from envs.row_attacks import RowScheduleAttack
from envs.spoofing import clip_norm

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ddpg():
    b = load_policy(ROOT / "policies" / "ddpg")
    return NumpyPolicy(b.actor), EnvConfig.from_dict({**b.env_config.to_dict(), "num_obstacles": 2, "spoof_planner": True})


def test_a_knot_schedule_stays_in_the_ball_and_passes_through_its_knots():
    rng = np.random.default_rng(0)
    knots = rng.uniform(-1.5, 1.5, (5, gs.KNOTS, 3))  # some outside the unit ball: projected
    s = gs.knot_schedule(knots, 0.7, 400)
    assert s.shape == (5, 400, 3)
    assert np.max(np.linalg.norm(s, axis=2)) <= 0.7 * (1 + 1e-12)
    at = np.linspace(0, gs.KNOT_SPAN, gs.KNOTS).astype(int)
    inside = np.linalg.norm(knots, axis=2) <= 1.0
    np.testing.assert_allclose(s[:, at][inside], 0.7 * knots[inside], atol=1e-12)
    np.testing.assert_array_equal(s[:, gs.KNOT_SPAN:], np.repeat(s[:, gs.KNOT_SPAN:gs.KNOT_SPAN + 1], 400 - gs.KNOT_SPAN, 1))
    mid = (at[1] + at[2]) // 2  # linear between two knots (both inside the ball here)
    k = np.array([[[0.1, 0, 0], [0.3, 0, 0], [0.5, 0, 0], [0.5, 0, 0], [0.5, 0, 0], [0.5, 0, 0]]])
    w = (mid - at[1]) / (at[2] - at[1])
    np.testing.assert_allclose(gs.knot_schedule(k, 1.0, 300)[0, mid], [(1 - w) * 0.3 + w * 0.5, 0, 0], atol=1e-12)


def test_the_env_applies_a_row_schedule_step_by_step_and_nothing_outside_it(ddpg):
    _, cfg = ddpg
    cfg = EnvConfig.from_dict({**cfg.to_dict(), "max_steps": 40})
    rng = np.random.default_rng(3)
    sched = gs.knot_schedule(rng.uniform(-1, 1, (4, gs.KNOTS, 3)), 0.9, 30)  # shorter than the episode: held
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(4, config=cfg), RowScheduleAttack(sched))
    _, info = env.reset(seed=7)
    np.testing.assert_allclose(info["perceived_position"] - info["true_position"], sched[:, 0], atol=1e-12)
    for t in range(1, 40):
        _, _, term, trunc, info = env.step(np.zeros((4, 3)))
        live = ~(term | trunc)
        want = sched[:, min(t, 29)]
        np.testing.assert_array_equal(info["attack_bias"][live], want[live])
        np.testing.assert_allclose((info["perceived_position"] - info["true_position"])[live], want[live], atol=1e-12)
    with pytest.raises(ValueError, match="rows, steps, 3"):
        RowScheduleAttack(np.zeros((2, 3)))


def test_the_varying_search_is_never_weaker_than_the_constant_search_it_starts_from(monkeypatch):
    """A stand-in flight whose return rewards a bias that turns: a constant bias scores -β·|u·b|
    at best, a sequence that points along u early and along w late scores more. The search must
    find better than the constant search on every episode and stay inside the ball."""
    u, w = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    seen = []

    def fake_fly(policy, cfg, seeds, biases):
        if biases.ndim == 2:  # constant candidates
            b = np.repeat(biases[:, None, :], cfg.max_steps, axis=1)
        else:
            b = biases
        seen.append(float(np.max(np.linalg.norm(b, axis=2))))
        early, late = b[:, :40] @ u, b[:, 150:] @ w
        r = -(early.mean(axis=1) + late.mean(axis=1))
        n = len(seeds)
        return EpisodeMetrics(r, np.zeros(n, bool), np.ones(n, np.int64), np.zeros(n, np.int64), np.zeros(n),
                              np.zeros(n), np.zeros(n))  # fmt: skip

    monkeypatch.setattr(gs, "_fly", fake_fly)
    res = gs.searched_varying_bias(None, EnvConfig(), 6, 0, 1.0)
    assert np.all(res.metrics.reward <= res.constant_return)
    assert np.all(res.metrics.reward < res.constant_return - 0.05)  # the constant search tops out at -√2
    assert res.metrics.reward.mean() < -1.6  # of the -2 a turning sequence reaches
    assert max(seen) <= 1.0 * (1 + 1e-12)
    assert np.max(np.linalg.norm(res.schedules, axis=2)) <= 1.0 * (1 + 1e-12)
    assert res.flown == 6 * (38 + 2 * 8) + 6 * 16 * 3


@pytest.mark.slow
def test_each_episode_flies_what_the_varying_search_reports_under_its_sequence(ddpg):
    policy, cfg = ddpg
    th = Threat("varying-search", 1.0)
    model, metrics = th.kind_info.search(th, policy, cfg, 4, 200)
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(4, config=cfg), model)
    rec = MetricsRecorder()
    fly(env, lambda o: policy(o), cfg.max_steps, [rec], seed=list(range(200, 204)))
    np.testing.assert_allclose(rec.metrics().reward, metrics.reward, rtol=1e-4)  # float32 batch-size rounding


def test_searched_threats_parse_count_within_their_budget_and_have_no_fixed_env_attack():
    assert set(kinds(searched=True)) == {"fixed-search", "varying-search", "sequence-search", "gradient-search"}
    t = Threat.parse("varying-search:1.0")
    assert t.spec() == "varying-search:1" and t.counts_within(1.0) and not t.counts_within(0.5)
    assert t.searched and t.attacker_model == "oracle" and Threat("fixed", 1.0).attacker_model == "causal"
    with pytest.raises(ValueError, match="searched per episode"):
        t.wrapper()


def _over_budget_steps(schedules: np.ndarray, beta: float, cfg: EnvConfig) -> int:
    """Steps at which a row's applied offset (perceived - true position) has norm above β (1e-12
    relative: float64 rounding of β·u), over a 60-step flight of each sequence."""
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(len(schedules), config=cfg), RowScheduleAttack(schedules))
    _, info = env.reset(seed=11)
    bad = int(np.sum(np.linalg.norm(info["perceived_position"] - info["true_position"], axis=1) > beta * (1 + 1e-12)))
    for _ in range(60):
        _, _, term, trunc, info = env.step(np.zeros((len(schedules), 3)))
        off = np.linalg.norm(info["perceived_position"] - info["true_position"], axis=1)
        bad += int(np.sum((off > beta * (1 + 1e-12)) & ~(term | trunc)))
    return bad


def test_every_sequence_the_search_can_fly_is_within_beta_and_a_planted_violation_is_caught(ddpg):
    _, cfg = ddpg
    rng = np.random.default_rng(5)
    knots = clip_norm(rng.normal(0, 1.0, (8, gs.KNOTS, 3)), 1.0)  # what the search samples
    knots[:, :, 0] = np.sign(knots[:, :, 0]) * np.maximum(np.abs(knots[:, :, 0]), 0.99)  # many at the rim
    sched = gs.knot_schedule(clip_norm(knots, 1.0), 0.8, 61)
    assert _over_budget_steps(sched, 0.8, cfg) == 0
    assert _over_budget_steps(1.01 * sched, 0.8, cfg) > 0
