"""`sequence-search`: every candidate stays in its threat set at every step (a planted violation
turns the check red), the search beats varying-search where the worst sequence is known and
varies faster than its knots can, its stopping rule and trace, the spec round trip, and the
scored flights are the ones the search reports."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks import gnss_search as GS
from certify.attacks import gnss_sequence as SQ
from certify.attacks.threats import Threat
from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.rollout import EpisodeMetrics

ROOT = Path(__file__).resolve().parents[1]


def _in_set(seq: np.ndarray, beta: float, rate: float = np.inf, accel: float = np.inf) -> bool:
    """Every step of every (N, H, 3) sequence within the norm, rate and acceleration caps (per step)."""
    tol = 1e-9
    ok = np.all(np.linalg.norm(seq, axis=-1) <= beta * (1 + tol))
    v = np.diff(seq, axis=1)
    if np.isfinite(rate):
        ok &= np.all(np.linalg.norm(v, axis=-1) <= rate * (1 + tol) + 1e-12)
    if np.isfinite(accel):
        v = np.concatenate([np.zeros_like(seq[:, :1]), v], axis=1)  # v_0 = 0: the bias starts at rest
        ok &= np.all(np.linalg.norm(np.diff(v, axis=1), axis=-1) <= accel * (1 + tol) + 1e-12)
    return bool(ok)


@pytest.mark.parametrize("caps", [(None, None), (1.2, 0.85), (0.5, None)])
def test_every_candidate_lies_in_the_threat_set_at_every_step(caps):
    rate, accel = caps
    cfg = EnvConfig()
    track = SQ._tracker(1.0, rate, accel, cfg.dt)
    rng = np.random.default_rng(0)
    best = track(np.tile(rng.normal(size=(4, 1, 3)), (1, 120, 1)))  # a start inside the set
    for _ in range(5):
        cand = SQ._candidates(best, np.full(4, 2.0), 1.0, rng, 6, np.full(4, 120), track)
        r = np.inf if rate is None else rate * cfg.dt
        a = np.inf if accel is None else accel * cfg.dt**2
        assert _in_set(cand.reshape(-1, 120, 3), 1.0, r, a)
        best = cand[:, 0]


def test_the_set_check_catches_a_planted_violation(monkeypatch):
    """Without the projection (a planted bug) the candidates leave the ball, and the check says so."""
    monkeypatch.setattr(SQ, "clip_norm", lambda x, limit: x)
    rng = np.random.default_rng(1)
    best = np.tile(np.array([1.0, 0.0, 0.0]), (3, 80, 1))
    cand = SQ._candidates(best, np.full(3, 2.0), 1.0, rng, 4, np.full(3, 80), lambda x: x)
    assert not _in_set(cand.reshape(-1, 80, 3), 1.0)


def _synthetic_fly(w: np.ndarray):
    """A stand-in for the batched env whose return is known: -Σ_t <b_t, w_t> (w: (H, 3) unit
    directions that turn every 10 steps), so the worst sequence is b_t = β·w_t exactly."""

    def fly(policy, cfg, seeds, biases):
        n = len(seeds)
        b = biases if biases.ndim == 3 else np.repeat(biases[:, None], w.shape[0], axis=1)
        r = -np.einsum("nhk,hk->n", b, w)
        z = np.zeros(n)
        return EpisodeMetrics(r, np.ones(n, bool), np.full(n, w.shape[0]), z, z, z, z)

    return fly


def test_the_sequence_search_beats_varying_search_where_the_worst_sequence_turns_fast(monkeypatch):
    H = 120
    ang = np.repeat(np.random.default_rng(2).uniform(0, 2 * np.pi, H // 10), 10)
    w = np.stack([np.cos(ang), np.sin(ang), np.zeros(H)], axis=1)
    monkeypatch.setattr(GS, "_fly", _synthetic_fly(w))
    monkeypatch.setattr(SQ, "_fly", _synthetic_fly(w))
    cfg = EnvConfig(max_steps=H)
    optimum = -float(H)  # β = 1: -Σ |w_t|
    varying = GS.searched_varying_bias(None, cfg, 3, 0, 1.0)
    seq = SQ.searched_sequence_bias(None, cfg, 3, 0, 1.0, flights=3000, tol=0.0, warm_mpc=False)  # a stand-in return: no env to plan in
    v, s = varying.metrics.reward.mean(), seq.metrics.reward.mean()
    assert s < v  # stronger than the knots' search
    assert (s - optimum) < 0.5 * (v - optimum)  # and more than halfway from it to the known worst case
    assert _in_set(seq.schedules, 1.0)
    assert seq.trace[0][1] == pytest.approx(v) and all(b[1] <= a[1] for a, b in zip(seq.trace, seq.trace[1:], strict=False))


def test_the_search_stops_when_doubling_its_flights_no_longer_moves_the_mean(monkeypatch):
    H = 60
    w = np.tile([1.0, 0.0, 0.0], (H, 1))  # a constant worst direction: the warm start finds it
    monkeypatch.setattr(GS, "_fly", _synthetic_fly(w))
    monkeypatch.setattr(SQ, "_fly", _synthetic_fly(w))
    res = SQ.searched_sequence_bias(None, EnvConfig(max_steps=H), 2, 0, 1.0, flights=5000, warm_mpc=False)
    assert res.stopped.startswith("converged") and res.trace[-1][0] < 5000


@pytest.mark.parametrize("text", ["sequence-search:1", "sequence-search:0.5:rate=1.2:acc=0.85:flights=300"])
def test_the_spec_round_trips_with_its_effort(text):
    t = Threat.parse(text)
    assert t.spec() == text and Threat.parse(t.spec()) == t


@pytest.mark.parametrize("text", ["sequence-search:1:flights=0", "sequence-search:1:flights=2.5", "varying-search:1:flights=10"])
def test_a_bad_effort_is_refused(text):
    with pytest.raises(ValueError):
        Threat.parse(text)


@pytest.mark.slow  # about a minute: three episodes searched at 140 flights each, then replayed
def test_each_episode_flies_what_the_sequence_search_reports():
    from certify.runner.collect import collect

    ddpg = load_policy(ROOT / "policies" / "ddpg")
    cfg = EnvConfig.from_dict({**ddpg.env_config.to_dict(), "num_obstacles": 2, "spoof_planner": True, "max_steps": 120})
    policy = NumpyPolicy(ddpg.actor)
    th = Threat.parse("sequence-search:1:flights=140")
    model, metrics = th.kind_info.search(th, policy, cfg, 3, 5)
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(3, config=cfg), model)
    ep = collect(ddpg.actor, cfg, th, 3, seed=5, env=env, keep_trajectories=False)
    np.testing.assert_allclose([float(r.sum()) for r in ep.rew], metrics.reward, rtol=0, atol=1e-9)
    assert _in_set(model.schedule, 1.0)
