"""The environment at its edges: extreme configurations and reset options refused naming the field, no
NaN or inf for any accepted corner configuration, and the rollout engine's accounting of rows that end."""

from __future__ import annotations

import numpy as np
import pytest

from envs import EnvConfig, UAVDeconflictionEnv, UAVDeconflictionVectorEnv
from envs.config import ConfigError


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"start": (1e200, 0.0, 0.0)}, "start"),
        ({"goal": (0.0, 1e200, 0.0)}, "goal"),
        ({"obstacle_axes": (1e-300, 1.0, 1.0)}, "obstacle_axes"),
        ({"start_jitter": 1e300}, "start_jitter"),
        ({"dt": 1e300}, "dt"),
        ({"max_speed": 1e300}, "max_speed"),
        ({"obstacle_exponent": 1e6}, "obstacle_exponent"),
        ({"max_steps": 10**12}, "max_steps"),
        ({"reward_weights": (1e300, 1.0, 1.0)}, "reward_weights"),
        ({"spoof_planner": "yes"}, "spoof_planner"),
        ({"num_obstacles": True}, "num_obstacles"),
    ],
)
def test_extreme_but_finite_configurations_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        EnvConfig(**kwargs)


def test_extreme_reset_options_are_refused():
    env = UAVDeconflictionEnv()
    with pytest.raises(ValueError, match="start_position"):
        env.reset(seed=0, options={"start_position": [1e200, 0.0, 0.0]})


def _corner_configs():
    """Configurations at the corners of every accepted range, with a few densities."""
    from envs.config import RANGES, VECTOR_RANGES

    rng = np.random.default_rng(7)
    out = []
    for _ in range(14):  # receiver_sigma's corners included
        kw = {}
        for name, (lo, hi) in RANGES.items():
            kw[name] = float(rng.choice([lo, hi, (lo + hi) / 2]))
        kw["action_low"], kw["action_high"] = sorted((kw["action_low"], kw["action_high"]))
        if kw["action_low"] == kw["action_high"]:
            kw["action_low"] = kw["action_high"] / 2
        for name, (lo, hi) in VECTOR_RANGES.items():
            kw[name] = tuple(float(v) for v in rng.choice([lo, hi, (lo + hi) / 2, 1.0], 3))
        if np.allclose(kw["start"], kw["goal"]):
            kw["goal"] = (0.0, 0.0, 1.0)
        kw["num_obstacles"] = int(rng.integers(1, 9))
        kw["max_steps"] = 20
        try:
            out.append(EnvConfig(**kw))
        except ConfigError:
            continue
    assert len(out) >= 10
    # the farthest an episode can fly, around the smallest, sharpest obstacles
    out.append(EnvConfig(max_speed=1e3, dt=10.0, max_steps=100, obstacle_axes=(1e-2, 1e-2, 1e-2), obstacle_exponent=8.0,
                         start=(1e4, 1e4, -1e4), goal=(-1e4, -1e4, 1e4), num_obstacles=8))  # fmt: skip
    return out


@pytest.mark.parametrize("cfg", _corner_configs())
def test_no_nan_or_inf_reaches_an_observation_or_reward_for_any_accepted_config(cfg):
    venv = UAVDeconflictionVectorEnv(4, config=cfg)
    obs, _ = venv.reset(seed=1)
    rng = np.random.default_rng(0)
    assert np.all(np.isfinite(obs))
    for _ in range(max(25, cfg.max_steps + 2)):
        obs, rew, *_ = venv.step(rng.uniform(-1, 1, (4, 3)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    env = UAVDeconflictionEnv(config=cfg)
    obs, _ = env.reset(seed=1, options={"start_position": [1e4, -1e4, 1e4]})
    for _ in range(5):
        obs, rew, term, trunc, _ = env.step(rng.uniform(-1, 1, 3))
        assert np.all(np.isfinite(obs)) and np.isfinite(rew)
        if term or trunc:
            break


class _ScheduledEnv:
    """Rows end at known steps (row i after ends[i] steps); afterwards, next-step autoreset flies a
    new episode whose rewards (100) must not count."""

    def __init__(self, ends):
        self.ends = np.asarray(ends)
        self.calls = 0

    def _info(self, start):
        n = len(self.ends)
        return {"clearance_true": np.full(n, 5.0 - self.calls), "clearance_perceived": np.full(n, 6.0 - self.calls),
                "conflict": np.ones(n, dtype=bool), "episode_start": start}  # fmt: skip

    def reset(self, seed=None):
        self.calls = 0
        return np.zeros((len(self.ends), 2)), self._info(np.ones(len(self.ends), dtype=bool))

    def step(self, action):
        self.calls += 1
        over = self.calls > self.ends
        term = self.calls == self.ends
        reward = np.where(over, 100.0, 1.0)
        return np.full((len(self.ends), 2), float(self.calls)), reward, term, np.zeros_like(term), self._info(over)


def test_the_rollout_engine_stops_at_the_last_episode_end_and_counts_no_step_after_a_rows_end():
    from certify.attacks.threats import Threat
    from certify.runner.collect import TrajectoryRecorder
    from envs.rollout import MetricsRecorder, fly

    env = _ScheduledEnv([2, 4, 3])
    metrics, traj = MetricsRecorder(), TrajectoryRecorder(10)
    fly(env, lambda o: np.zeros((o.shape[0], 3)), 10, [metrics, traj], seed=0)
    assert env.calls == 4  # no step after every row has ended
    m = metrics.metrics()
    np.testing.assert_array_equal(m.reward, [2, 4, 3])
    np.testing.assert_array_equal(m.steps, [2, 4, 3])
    np.testing.assert_array_equal(m.conflict_steps, [2, 4, 3])
    np.testing.assert_array_equal(m.success, [True, True, True])
    np.testing.assert_array_equal(m.min_clearance_true, [3.0, 1.0, 2.0])  # 5 - steps flown
    ep = traj.episodes(Threat("clean"))
    assert [len(r) for r in ep.rew] == [2, 4, 3] and [len(o) for o in ep.obs] == [3, 5, 4]
    np.testing.assert_array_equal(ep.obs[1][:, 0], [0, 1, 2, 3, 4])
    env = _ScheduledEnv([5, 5])
    fly(env, lambda o: np.zeros((o.shape[0], 3)), 3, [MetricsRecorder()], seed=0)
    assert env.calls == 3  # the step budget
