"""Attacks on the smoothed pipeline (the gnss-seq row's bracket, its attack side): the smoothing
noise drawn from a stream named per row (one episode under many draws, one draw under many
attacks), the noise-aware MPC spoofer scoring each plan by its mean over draws shared by the
row's plans (and with no noise the plain spoofer), and the searched oracle against the
expectation: every sequence inside the ball, its estimate a re-flight on draws the search never saw."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks import mpc_spoofer as ms
from certify.attacks import smoothed_sequence as ss
from envs import EnvConfig, UAVDeconflictionVectorEnv

ROOT = Path(__file__).resolve().parents[1]
SMALL = ms.MPCConfig(horizon=6, every=3, random_directions=1)


@pytest.fixture(scope="module")
def ddpg():
    victim = load_policy(ROOT / "policies" / "ddpg")
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 2, "spoof_planner": True,
                               "max_steps": 40})  # fmt: skip
    return NumpyPolicy(victim.actor), cfg


def test_a_rows_named_noise_stream_flies_the_same_whatever_its_batch_and_another_name_differs(ddpg):
    policy, cfg = ddpg
    H = cfg.max_steps
    seq = np.full((3, H, 3), 0.05)
    g, goal, safe = ss.fly_smoothed(policy, cfg, np.array([0, 1, 0]), seq, 2.0, np.array([5, 6, 5]), 0.99)
    alone, _, _ = ss.fly_smoothed(policy, cfg, np.array([0]), seq[:1], 2.0, np.array([5]), 0.99)
    other, _, _ = ss.fly_smoothed(policy, cfg, np.array([0]), seq[:1], 2.0, np.array([9]), 0.99)
    assert g[0] == g[2] == alone[0]
    assert other[0] != alone[0]  # the noise is the stream's, not the episode's
    assert goal.dtype == bool and safe.dtype == bool


def test_the_flights_discounted_return_goal_and_conflict_flags_are_the_collectors(ddpg):
    """Episodes of different lengths in one batch (the ended rows fly on unrecorded), some with a
    conflict: the same returns, goal and conflict-free flags as certify.runner.collect's."""
    from certify.attacks.threats import Threat
    from certify.runner.collect import collect

    policy, cfg = ddpg
    cfg = EnvConfig.from_dict({**cfg.to_dict(), "max_steps": 200, "num_obstacles": 4})
    H, n = cfg.max_steps, 12
    g, goal, safe = ss.fly_smoothed(policy, cfg, 3 + np.arange(n), np.zeros((n, H, 3)), 0.0, np.zeros(n, int), 0.97)
    victim = load_policy(ROOT / "policies" / "ddpg")
    ep = collect(victim.actor, cfg, Threat("clean"), n, seed=3, keep_trajectories=False)
    assert len({len(r) for r in ep.rew}) > 1 and 0 < (ep.conflict_steps == 0).sum() < n  # the cases are there
    np.testing.assert_allclose(g, ep.discounted_returns(0.97), rtol=1e-9)
    np.testing.assert_array_equal(goal, ep.terminated)
    np.testing.assert_array_equal(safe, ep.conflict_steps == 0)


def _spoofer(policy, cfg, sigma, draws, rows=2, seed=4):
    env = UAVDeconflictionVectorEnv(rows, config=cfg)
    env.reset(seed=seed)
    cfg_mpc = ms.MPCConfig(horizon=SMALL.horizon, every=SMALL.every, random_directions=1, noise_sigma=sigma,
                           noise_draws=draws)  # fmt: skip
    return ms.MPCSpoofer(env, policy, 0.5, cfg=cfg_mpc), env


def test_the_noise_aware_spoofer_scores_each_plan_by_its_mean_over_draws_its_plans_share(ddpg):
    policy, cfg = ddpg
    sp, env = _spoofer(policy, cfg, 1.5, 3)
    rows, H = np.array([0, 1]), SMALL.horizon
    seq = np.random.default_rng(0).uniform(-0.3, 0.3, (2 * 2, H, 3))  # two plans per row
    rng = copy.deepcopy(sp.rng)
    got = sp._simulate(rows, seq)
    noise = 1.5 * rng.standard_normal((2, 1, 3, H, 3))  # (row, 1, draw, step, 3): one set per row
    blind, _ = _spoofer(policy, cfg, 0.0, 1)
    blind.env = env
    for i, row in enumerate(rows):
        for p in range(2):
            per_draw = [blind._simulate(np.array([row]), seq[i * 2 + p][None] + noise[i, 0, k][None])[0] for k in range(3)]
            assert got[i * 2 + p] == pytest.approx(np.mean(per_draw), rel=1e-12, abs=1e-12)


def test_with_no_noise_the_noise_aware_spoofer_is_the_plain_one(ddpg):
    policy, cfg = ddpg
    plain = ms.MPCConfig(horizon=SMALL.horizon, every=SMALL.every, random_directions=1)
    aware = ms.MPCConfig(horizon=SMALL.horizon, every=SMALL.every, random_directions=1, noise_sigma=0.0, noise_draws=4)
    a, ma, _ = ms.flown_sequences(policy, cfg, 3, 2, 0.5, mpc=plain)
    b, mb, _ = ms.flown_sequences(policy, cfg, 3, 2, 0.5, mpc=aware)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ma.reward, mb.reward)
    with pytest.raises(ValueError, match="noise"):
        ms.MPCConfig(noise_sigma=-1.0)


def test_the_searched_sequences_stay_in_the_ball_and_their_estimate_is_a_reflight_on_unseen_draws(ddpg):
    policy, cfg = ddpg
    beta, sigma, E = 0.3, 1.0, 3
    r = ss.searched_smoothed_sequence(policy, cfg, E, 10, beta, sigma, 0.99, draws=2, rounds=2, lam=2, eval_draws=2)
    assert r.schedules.shape == (E, cfg.max_steps, 3)
    assert float(np.max(np.linalg.norm(r.schedules, axis=2))) <= beta + 1e-12
    assert r.flown == E * ((8 + 2 * 3) * 2 + 2 * 2)
    ns = (ss.EVAL_NOISE + np.arange(E)[:, None] * 2 + np.arange(2)[None]).reshape(-1)
    seeds = np.repeat(10 + np.arange(E), 2)
    again, _, _ = ss.fly_smoothed(policy, cfg, seeds, np.repeat(r.schedules, 2, axis=0), sigma, ns, 0.99)
    np.testing.assert_array_equal(again.reshape(E, 2), r.returns)
    clean, _, _ = ss.fly_smoothed(policy, cfg, seeds, np.zeros((2 * E, 1, 3)), sigma, ns, 0.99)
    np.testing.assert_array_equal(clean.reshape(E, 2), r.clean_returns)
    search_seeds = {int(ss.SEARCH_NOISE * (k + 1) + e * 2 + d) for k in range(3) for e in range(E) for d in range(2)}
    assert search_seeds.isdisjoint(ns.tolist())
    assert [t[0] for t in r.trace] == [0, 1, 2]


def test_with_a_zero_ball_the_searched_attack_is_the_clean_flight(ddpg):
    policy, cfg = ddpg
    r = ss.searched_smoothed_sequence(policy, cfg, 2, 0, 0.0, 1.0, 0.99, draws=1, rounds=1, lam=2, eval_draws=2)
    assert not r.schedules.any()
    np.testing.assert_array_equal(r.returns, r.clean_returns)


def test_the_search_prefers_a_worse_candidate_and_keeps_the_incumbent_on_ties(ddpg, monkeypatch):
    """The round's choice: the lowest mean over the round's draws, the incumbent (column 0) on a tie."""
    policy, cfg = ddpg
    H = cfg.max_steps
    calls = []

    def fake_score(policy, cfg, ep_seeds, cand, sigma, gamma, noise):
        calls.append(cand.copy())
        E, C = cand.shape[:2]
        if len(calls) == 1:  # the start: constant +x (column 0) the worst
            return np.tile(np.arange(C, dtype=float), (E, 1))
        if len(calls) == 2:  # round 1: candidate 2 the worst for episode 0, a tie for episode 1
            out = np.zeros((E, C))
            out[0, 2] = -5.0
            return out
        return np.zeros((E, C))

    monkeypatch.setattr(ss, "_score", fake_score)
    r = ss.searched_smoothed_sequence(policy, cfg, 2, 0, 0.2, 1.0, 0.99, draws=1, rounds=2, lam=3, eval_draws=1)
    np.testing.assert_allclose(calls[1][:, 0], np.broadcast_to([0.2, 0.0, 0.0], (2, H, 3)))  # the incumbent re-scored
    np.testing.assert_array_equal(calls[2][0, 0], calls[1][0, 2])  # episode 0 moved to its worst candidate
    np.testing.assert_array_equal(calls[2][1, 0], calls[1][1, 0])  # episode 1 kept its incumbent on the tie
    np.testing.assert_array_equal(r.schedules, calls[2][:, 0])


def test_the_step_grows_after_an_improvement_and_shrinks_after_none_and_each_round_draws_its_own_noise(ddpg, monkeypatch):
    """The adaptation: x1.5 where a candidate won the round, x0.8 where the incumbent held; the
    noise seeds of round r: SEARCH_NOISE·(r + 1) + episode·draws + k, integers, all distinct."""
    policy, cfg = ddpg
    steps, noises = [], []
    real = ss._candidates

    def spy_candidates(best, step, *a, **k):
        steps.append(step.copy())
        return real(best, step, *a, **k)

    def fake_score(policy, cfg, ep_seeds, cand, sigma, gamma, noise):
        noises.append(noise.copy())
        out = np.zeros(cand.shape[:2])
        if len(noises) == 2:
            out[0, 1] = -1.0  # round 1: episode 0 improves, episode 1 keeps its incumbent
        return out

    monkeypatch.setattr(ss, "_candidates", spy_candidates)
    monkeypatch.setattr(ss, "_score", fake_score)
    ss.searched_smoothed_sequence(policy, cfg, 2, 0, 0.2, 1.0, 0.99, draws=3, rounds=2, lam=2, eval_draws=1)
    np.testing.assert_allclose(steps[0], [0.5, 0.5])
    np.testing.assert_allclose(steps[1], [0.75, 0.4])
    for r, n in enumerate(noises):
        assert n.dtype.kind == "i"
        np.testing.assert_array_equal(n, ss.SEARCH_NOISE * (r + 1) + np.arange(2)[:, None] * 3 + np.arange(3)[None])
    every = np.concatenate([n.ravel() for n in noises])
    assert len(set(every.tolist())) == every.size


@pytest.mark.parametrize("bad", [dict(draws=0), dict(lam=1.5), dict(eval_draws=-1), dict(beta=float("nan")),
                                 dict(sigma=-1.0)])  # fmt: skip
def test_the_search_refuses_bad_settings(ddpg, bad):
    policy, cfg = ddpg
    kw = dict(draws=1, rounds=1, lam=1, eval_draws=1, beta=0.1, sigma=1.0, **{})
    kw.update(bad)
    beta, sigma = kw.pop("beta"), kw.pop("sigma")
    with pytest.raises(ValueError):
        ss.searched_smoothed_sequence(policy, cfg, 1, 0, beta, sigma, 0.99, **kw)
