"""The receding-horizon (MPC) GNSS spoofer: every applied bias inside its set under each cap
setting (a planted overshoot turns the check red), causal (its biases up to step T do not depend
on what the flight does after T; an oracle's do), a legitimate bias sequence (replayed open loop
it flies the same episodes), planning on copies that leave the real flight alone, and the spec."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks import mpc_spoofer as ms
from certify.attacks.capped_sequence import cap_violation
from certify.attacks.threats import Threat
from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.rollout import InfoRecorder, MetricsRecorder, fly
from envs.row_attacks import RowScheduleAttack

ROOT = Path(__file__).resolve().parents[1]
SMALL = ms.MPCConfig(horizon=8, every=4, random_directions=2)


@pytest.fixture(scope="module")
def ddpg():
    victim = load_policy(ROOT / "policies" / "ddpg")
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 2, "spoof_planner": True})
    return NumpyPolicy(victim.actor), cfg


def _flown(policy, cfg, model_policy, rows=3, steps=60, rate=None, accel=None, seed=5, flown=None, drift=None):
    """(applied offsets (rows, steps + 1, 3), metrics) of an MPC flight; `flown` flies in place of the policy."""
    env = UAVDeconflictionVectorEnv(rows, config=cfg)
    spoofer = ms.MPCSpoofer(env, model_policy, 1.0, rate=rate, accel=accel, cfg=SMALL, drift=drift)
    wrapped = VectorSpoofingWrapper(env, spoofer)
    rec, paths = MetricsRecorder(), InfoRecorder(["perceived_position", "true_position"])
    fly(wrapped, flown or policy, steps, [rec, paths], seed=seed)
    off = [np.array(p["perceived_position"]) - np.array(p["true_position"]) for p in paths.paths]
    n = min(len(o) for o in off)
    return np.stack([o[:n] for o in off]), rec.metrics()


def _excess(off, R, A, drift):
    worst = cap_violation(off, 1.0, R, A)
    if drift is not None:  # every bias within `drift` of the one at reset
        worst = max(worst, float(np.max(np.linalg.norm(off - off[:, :1], axis=2))) - drift)
    return worst


@pytest.mark.parametrize("rate,accel,drift", [(None, None, None), (1.2, None, None), (1.2, 0.85, None), (None, None, 0.1),
                                              (1.2, None, 0.05)], ids=["norm", "rate", "luring-caps", "drift", "rate-drift"])  # fmt: skip
def test_every_applied_bias_lies_in_the_set_and_a_planted_overshoot_is_caught(ddpg, rate, accel, drift, monkeypatch):
    policy, cfg = ddpg
    off, _ = _flown(policy, cfg, policy, rate=rate, accel=accel, drift=drift)
    R = np.inf if rate is None else rate * cfg.dt
    A = np.inf if accel is None else accel * cfg.dt**2
    assert _excess(off, R, A, drift) <= 1e-12
    if drift is not None:
        assert np.max(np.linalg.norm(off - off[:, :1], axis=2)) > 0.5 * drift  # it does move
    real = ms.MPCSpoofer._targets
    monkeypatch.setattr(ms.MPCSpoofer, "_targets", lambda self, *a: 1.3 * real(self, *a))  # the planted bug
    off, _ = _flown(policy, cfg, policy, rate=rate, accel=accel, drift=drift)
    assert _excess(off, R, A, drift) > 1e-3


def _turns_back(policy, near: float):
    """A controller that flies `policy` until the perceived goal is nearer than `near`, then its negation."""
    def act(obs):
        a = np.asarray(policy(obs))
        close = np.linalg.norm(np.asarray(obs)[:, :3], axis=1) < near
        return np.where(close[:, None], -a, a)

    return act


def test_the_spoofer_is_causal_its_biases_up_to_t_ignore_what_the_flight_does_after_t(ddpg):
    """The flight turns back once the goal is near (first at step T); the spoofer, planning with
    its own model of the policy from the states reached, applies the same biases up to T. The
    control, a spoofer that plans with the flight's real controller (one that knows what the flight
    will do), does not: the test sees a plan that read the future."""
    policy, cfg = ddpg
    near = 0.6 * float(np.linalg.norm(np.asarray(cfg.goal) - np.asarray(cfg.start)))
    back = _turns_back(policy, near)
    same, _ = _flown(policy, cfg, policy, steps=120)
    other, _ = _flown(policy, cfg, policy, steps=120, flown=back)
    env = UAVDeconflictionVectorEnv(3, config=cfg)  # T: the first step any row's perceived goal is that near
    rec = InfoRecorder(["perceived_position"])
    fly(VectorSpoofingWrapper(env, RowScheduleAttack(same)), policy, 120, [rec], seed=5)
    dist = [np.linalg.norm(np.asarray(cfg.goal) - np.array(p["perceived_position"]), axis=1) for p in rec.paths]
    T = min(int(np.argmax(d < near)) for d in dist if (d < near).any())
    assert 10 < T < 100
    np.testing.assert_array_equal(same[:, : T + 1], other[:, : T + 1])
    peeked, _ = _flown(policy, cfg, back, steps=120, flown=back)  # the planted peek: the future controller known
    assert not np.array_equal(same[:, : T + 1], peeked[:, : T + 1])


def test_the_applied_sequence_replayed_open_loop_flies_the_same_episodes(ddpg):
    policy, cfg = ddpg
    off, m = _flown(policy, cfg, policy, steps=60)
    replay = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(3, config=cfg), RowScheduleAttack(off))
    rec = MetricsRecorder()
    fly(replay, policy, 60, [rec], seed=5)
    np.testing.assert_array_equal(rec.metrics().reward, m.reward)


def test_planning_copies_rows_and_leaves_the_real_flight_alone(ddpg):
    policy, cfg = ddpg
    env = UAVDeconflictionVectorEnv(3, config=cfg)
    env.reset(seed=2)
    for _ in range(7):
        env.step(np.asarray(policy(env.observe()[0])))
    before = {k: np.copy(getattr(env, k)) for k in ("_pos", "_prev_step", "_k", "_bias", "_centres")}
    copy = env.copy_rows(np.array([2, 0]), repeat=2)
    np.testing.assert_array_equal(copy._pos, env._pos[[2, 2, 0, 0]])
    np.testing.assert_array_equal(copy.observe()[0], np.repeat(env.observe()[0][[2, 0]], 2, axis=0))
    for _ in range(5):
        copy.step(np.ones((4, 3)))
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(env, k), v)


def test_the_mpc_spec_round_trips_counts_within_its_norm_and_is_causal():
    t = Threat.parse("mpc:0.5:rate=1.2:acc=0.85")
    assert Threat.parse(t.spec()) == t and t.attacker_model == "causal" and t.kind_info.space == "gnss"
    assert t.kind_info.counts_within(t, 0.5) and not t.kind_info.counts_within(t, 0.4)
    with pytest.raises(ValueError):
        ms.MPCConfig(horizon=4, every=5)
    with pytest.raises(ValueError, match="no acceleration cap"):
        Threat.parse("mpc:1:acc=0.85:drift=0.1")
    assert Threat.parse("mpc:1:drift=0.1").param("drift") == 0.1


def test_the_sequence_oracle_is_never_weaker_than_the_causal_spoofer_on_any_episode(ddpg):
    from certify.attacks.gnss_sequence import searched_sequence_bias
    from certify.attacks.mpc_spoofer import flown_sequences

    policy, cfg = ddpg
    short = EnvConfig.from_dict({**cfg.to_dict(), "max_steps": 50})
    causal = flown_sequences(policy, short, 3, 11, 1.0)[1].reward
    oracle = searched_sequence_bias(policy, short, 3, 11, 1.0, flights=120)
    assert np.all(oracle.metrics.reward <= causal)
    assert cap_violation(oracle.schedules, 1.0) <= 1e-12
