"""Searched GNSS sequences under rate and acceleration caps (certify/attacks/capped_sequence.py,
`varying-search:β:rate=R:acc=A`): every tracked sequence lies in its set whatever the target, the
env applies it step by step so the offset the policy sees keeps the caps, a planted violation is
caught, the capped search is never weaker than the constant bias it starts from and finds the
turning sequence a stand-in return rewards, and the threat's spec round-trips with its caps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.attacks import gnss_search as gs
from certify.attacks.capped_sequence import cap_violation, capped_sequence
from certify.attacks.threats import Threat
from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.rollout import EpisodeMetrics
from envs.row_attacks import RowScheduleAttack

caps = st.sampled_from([np.inf, 0.0, 1e-3, 0.03, 0.12, 0.5])
accels = st.sampled_from([np.inf, 1e-4, 0.0085, 0.05])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), beta=st.floats(0.05, 3.0), rate=caps, accel=accels,
       scale=st.sampled_from([0.5, 2.0, 10.0]))  # fmt: skip
def test_a_tracked_sequence_keeps_norm_rate_and_acceleration_at_every_step(seed, beta, rate, accel, scale):
    target = np.random.default_rng(seed).normal(0, scale, (6, 80, 3))
    seq = capped_sequence(target, beta, rate, accel)
    assert cap_violation(seq, beta, rate, accel) <= 4e-16 * max(1.0, beta)


def test_a_constant_in_the_ball_is_returned_unchanged_and_a_target_in_reach_is_followed():
    c = np.repeat(np.array([[[0.6, 0.8, 0.0]]]), 50, axis=1)
    assert np.array_equal(capped_sequence(c, 1.0, 0.12, 0.0085), c)
    ramp = np.linspace(0, 0.5, 200)[None, :, None] * np.array([1.0, 0, 0])  # 0.0025 per step, no cap binds
    seq = capped_sequence(ramp, 1.0, 0.12, np.inf)
    np.testing.assert_allclose(seq, ramp, atol=1e-12)


def test_the_checker_catches_a_planted_violation_of_each_cap():
    seq = capped_sequence(np.random.default_rng(1).normal(0, 3, (4, 60, 3)), 1.0, 0.05, 0.01)
    assert cap_violation(seq, 1.0, 0.05, 0.01) <= 1e-15
    assert cap_violation(1.02 * seq, 1.0, np.inf, np.inf) > 0  # norm
    jump = seq.copy()
    jump[:, 30:] *= -1  # a sign flip: one step of up to 2β
    assert cap_violation(jump, 1.0, 0.05, np.inf) > 0
    wobble = seq.copy()
    wobble[:, 20] += 0.009 * np.array([1.0, 0, 0])  # within the rate cap, not the acceleration cap
    assert cap_violation(wobble, 1.0, np.inf, 0.01) > 0


def test_a_tracker_without_its_braking_check_leaves_the_ball(monkeypatch):
    """The planted bug: every candidate declared feasible. The norm cap then fails."""
    import certify.attacks.capped_sequence as cs

    target = np.repeat(np.array([[[5.0, 0, 0]]]), 300, axis=1)
    assert cap_violation(cs.capped_sequence(target, 1.0, 0.12, 0.0085, compiled=False), 1.0, 0.12, 0.0085) <= 1e-15
    monkeypatch.setattr(cs, "braking_distance", lambda speed, accel: np.full_like(speed, -np.inf))
    assert cap_violation(cs.capped_sequence(target, 1.0, 0.12, 0.0085, compiled=False), 1.0, 0.12, 0.0085) > 0.01


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), beta=st.floats(0.05, 3.0), rate=caps, accel=accels,
       scale=st.sampled_from([0.05, 0.5, 10.0]))  # fmt: skip
def test_the_compiled_tracker_equals_the_numpy_reference_bit_for_bit(seed, beta, rate, accel, scale):
    """The planted bugs above are caught on the reference; the compiled loop flies the searches,
    so it must be the same function (any bug in its kernel shows here as a difference)."""
    target = np.random.default_rng(seed).normal(0, scale, (5, 70, 3)).cumsum(axis=1)
    np.testing.assert_array_equal(capped_sequence(target, beta, rate, accel),
                                  capped_sequence(target, beta, rate, accel, compiled=False))  # fmt: skip


def test_the_offset_the_env_applies_keeps_the_caps_step_by_step():
    cfg = EnvConfig.from_dict({**EnvConfig().to_dict(), "num_obstacles": 2})
    R, A = 1.2 * cfg.dt, 0.85 * cfg.dt**2
    seq = capped_sequence(np.random.default_rng(3).normal(0, 4, (5, 80, 3)), 1.0, R, A)
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(5, config=cfg), RowScheduleAttack(seq))
    _, info = env.reset(seed=7)
    offsets = [info["perceived_position"] - info["true_position"]]
    for _ in range(60):
        _, _, term, trunc, info = env.step(np.zeros((5, 3)))
        assert not (term | trunc).any()
        offsets.append(info["perceived_position"] - info["true_position"])
    applied = np.stack(offsets, axis=1)
    np.testing.assert_allclose(applied, seq[:, :61], atol=1e-12)
    assert cap_violation(applied, 1.0, R * (1 + 1e-9), A * (1 + 1e-6)) <= 1e-12


def test_the_capped_search_stays_in_its_set_beats_its_constant_start_and_finds_the_turn(monkeypatch):
    """The stand-in return of the uncapped search's test (a bias along u early, along w late scores
    best): under the luring attack's caps the turn is still within reach (√2 of travel over 110
    steps), so the capped search must beat the constant search on every episode; every sequence
    it flies stays in the set."""
    u, w = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    cfg = EnvConfig()
    R, A = 1.2 * cfg.dt, 0.85 * cfg.dt**2
    worst = []

    def fake_fly(policy, cfg, seeds, biases):
        b = np.repeat(biases[:, None, :], cfg.max_steps, axis=1) if biases.ndim == 2 else biases
        worst.append(cap_violation(b, 1.0, R, A))
        r = -(b[:, :40] @ u).mean(axis=1) - (b[:, 150:] @ w).mean(axis=1)
        n = len(seeds)
        return EpisodeMetrics(r, np.zeros(n, bool), np.ones(n, np.int64), np.zeros(n, np.int64), np.zeros(n),
                              np.zeros(n), np.zeros(n))  # fmt: skip

    monkeypatch.setattr(gs, "_fly", fake_fly)
    res = gs.searched_varying_bias(None, cfg, 6, 0, 1.0, rate=1.2, accel=0.85)
    assert max(worst) <= 1e-15 and cap_violation(res.schedules, 1.0, R, A) <= 1e-15
    assert np.all(res.metrics.reward < res.constant_return - 0.05)
    free = gs.searched_varying_bias(None, cfg, 6, 0, 1.0)  # the same search without caps
    assert cap_violation(free.schedules, 1.0, R, A) > 0  # ... flies sequences outside the capped set


def test_a_capped_threat_spec_round_trips_and_bad_caps_are_refused():
    t = Threat.parse("varying-search:1:rate=1.2:acc=0.85")
    assert (t.budget, t.rate, t.accel) == (1.0, 1.2, 0.85) and Threat.parse(t.spec()) == t
    assert t.spec() == "varying-search:1:rate=1.2:acc=0.85" and t.counts_within(1.0)
    assert Threat.parse("gradient-search:0.5:rate=2").rate == 2.0
    for bad in ("fixed:1:rate=1", "gradient-search:1:acc=1", "varying-search:1:rate=x", "varying-search:1:rate",
                "varying-search:1:rate=1:rate=2", "varying-search:1:rate=-1", "varying-search:1:rate=inf"):
        with pytest.raises(ValueError):
            Threat.parse(bad)


def test_a_suite_entry_names_its_caps_once_spelled_one_way_and_runs_at_each_budget():
    from certify.attacks.threats import kinds

    attacks = kinds(attack=True)
    from certify.runner.attack_suite import chosen_threats
    from certify.user_input import UserError

    got = chosen_threats(["fixed", "varying-search:acc=0.85:rate=1.2", "varying-search", "dynamic"], attacks)
    assert got == ["fixed", "varying-search:rate=1.2:acc=0.85", "varying-search", "dynamic"]
    th = Threat.suite_entry(got[1], 0.5)
    assert (th.kind, th.budget, th.rate, th.accel) == ("varying-search", 0.5, 1.2, 0.85)
    assert Threat.suite_entry("dynamic", 0.5).spec() == "dynamic"
    for bad in (["fixed:rate=1"], ["dynamic:rate=1"], ["varying-search:rate=1", "varying-search:rate=1.0"],
                ["nope:rate=1"]):  # fmt: skip
        with pytest.raises(UserError):
            chosen_threats(bad, attacks)
