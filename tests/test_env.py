"""The Gymnasium environment: API, configuration errors, reward, kinematics, determinism, vector form."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import EnvConfig, UAVDeconflictionEnv, UAVDeconflictionVectorEnv
from envs.reward import reward_batched, reward_scalar


def test_check_env_passes_for_every_density():
    for n in range(1, 9):
        env = gym.make("UAVDeconfliction-v0", num_obstacles=n)
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert obs.shape == (9,) and info["obstacle_positions"].shape == (n, 3)


def test_make_vec_returns_the_batched_implementation():
    venv = gym.make_vec("UAVDeconfliction-v0", num_envs=4, vectorization_mode="vector_entry_point", num_obstacles=3)
    assert isinstance(venv, UAVDeconflictionVectorEnv)
    obs, info = venv.reset(seed=1)
    assert obs.shape == (4, 9) and info["clearances_true"].shape == (4, 3)


def test_info_carries_the_documented_keys():
    env = UAVDeconflictionEnv(num_obstacles=2)
    _, info = env.reset(seed=0)
    _, _, _, _, info2 = env.step(np.zeros(3))
    for i in (info, info2):
        for key in ("true_position", "perceived_position", "spoof_bias", "clearance_true",
                    "clearance_perceived", "conflict", "reached_goal"):  # fmt: skip
            assert key in i


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"num_obstacles": 0}, "num_obstacles"),
        ({"num_obstacles": 9}, "num_obstacles"),
        ({"obstacle_axes": (1.5, -1.0, 1.5)}, "obstacle_axes"),
        ({"dt": 0.0}, "dt"),
        ({"goal_radius": -0.2}, "goal_radius"),
        ({"max_steps": 0}, "max_steps"),
        ({"action_low": 2.0, "action_high": 1.0}, "action_high"),
        ({"nearest_k": 2}, "nearest_k"),
        ({"upsilon": float("nan")}, "upsilon"),
        ({"obstacle_exponent": 0.5}, "obstacle_exponent"),
        ({"patterns": (0, 0)}, "patterns"),
    ],
)
def test_invalid_configuration_fails_at_construction_naming_the_field(kwargs, field):
    with pytest.raises(envs.ConfigError, match=field):
        UAVDeconflictionEnv(**kwargs)
    with pytest.raises(envs.ConfigError, match=field):
        gym.make("UAVDeconfliction-v0", **kwargs)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]])
def test_non_finite_actions_raise_value_error(bad):
    env = UAVDeconflictionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array(bad))
    venv = UAVDeconflictionVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([bad, [0, 0, 0]]))


def test_wrong_shaped_action_raises_value_error():
    env = UAVDeconflictionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))


def test_out_of_range_actions_are_clipped():
    a, b = UAVDeconflictionEnv(), UAVDeconflictionEnv()
    a.reset(seed=5)
    b.reset(seed=5)
    for _ in range(30):
        oa, ra, *_ = a.step(np.array([7.0, -3.0, 1.5]))
        ob, rb, *_ = b.step(np.array([1.0, -1.0, 1.0]))
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


CFG = EnvConfig()


@pytest.mark.parametrize(
    "d_obs,d_goal,expected",
    [
        (1.0, 5.0, (1.0 - 1.5) / 1.5 - 1.0),  # inside: R1 only
        (1.5, 5.0, (1.5 - 1.5) / 1.5 - 1.0),  # on the surface counts as inside
        (1.7, 5.0, (1.7 - 1.9) / 1.9 - 0.3 - 5.0 / CFG.start_goal_distance),  # threat band: R3 + R2
        (3.0, 5.0, -5.0 / CFG.start_goal_distance),  # free flight: R2 only
        (3.0, 0.1, -0.1 / CFG.start_goal_distance + 3.0),  # at the goal: R2 + C1
    ],
)
def test_reward_components_on_hand_placed_states(d_obs, d_goal, expected):
    assert reward_scalar(d_obs, 1.5, d_goal, CFG) == pytest.approx(expected, abs=1e-12)
    assert reward_batched(np.array([d_obs]), np.array([1.5]), np.array([d_goal]), CFG)[0] == pytest.approx(
        expected, abs=1e-12
    )


def test_reward_inside_an_obstacle_lies_in_minus_two_to_minus_one_and_ignores_the_goal():
    rng = np.random.default_rng(0)
    d = rng.uniform(0, 1.5, 1000)
    inside = reward_batched(d, np.full(1000, 1.5), rng.uniform(0, 20, 1000), CFG)
    assert np.all((inside >= -2.0) & (inside <= -1.0))
    np.testing.assert_allclose(inside, (d - 1.5) / 1.5 - 1.0)  # R1 only: no goal bonus, no distance term


def test_env_reward_is_recomputed_from_the_true_state_in_info():
    env = UAVDeconflictionEnv(num_obstacles=3)
    rng = np.random.default_rng(1)
    env.reset(seed=2)
    for _ in range(200):
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        d = np.linalg.norm(info["true_position"] - info["obstacle_positions"], axis=1)
        j = np.argmin(d)
        d_goal = np.linalg.norm(info["true_position"] - np.asarray(CFG.goal))
        assert r == pytest.approx(reward_scalar(d[j], 1.5, d_goal, CFG), abs=1e-12)
        assert info["conflict"] == (d[j] <= 1.5)
        if term or trunc:
            break


def test_hand_placed_start_and_patterns():
    env = UAVDeconflictionEnv(num_obstacles=2)
    obs, info = env.reset(seed=0, options={"start_position": [1.0, 2.0, 3.0], "patterns": [0, 6]})
    np.testing.assert_array_equal(info["true_position"], [1.0, 2.0, 3.0])
    # pattern 0 at t = 0 sits at (7, 5, 5); pattern 6 at (10, 10, 5)
    np.testing.assert_allclose(info["obstacle_positions"], [[7.0, 5.0, 5.0], [10.0, 10.0, 5.0]], atol=1e-12)
    np.testing.assert_allclose(obs[:3], np.asarray(CFG.goal) - [1.0, 2.0, 3.0])


def test_obstacle_velocities_are_time_derivatives_of_their_positions():
    from envs.traffic import obstacle_states, pattern_table

    ids = np.arange(8)[None, :]
    table = pattern_table(ids)
    for t in (0.3, 4.0, 7.95, 8.05, 20.0):
        h = 1e-6
        c_plus, _ = obstacle_states(table, np.array([t + h]))
        c_minus, _ = obstacle_states(table, np.array([t - h]))
        _, v = obstacle_states(table, np.array([t]))
        np.testing.assert_allclose(v, (c_plus - c_minus) / (2 * h), atol=1e-5)
        assert np.all(np.linalg.norm(v, axis=-1) <= 2.6)  # "speeds up to about 2 units/s"


def _rollout(env, actions, seed):
    obs, info = env.reset(seed=seed)
    traj = [info["true_position"]]
    rewards, observations = [], [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        traj.append(info["true_position"])
        rewards.append(r)
        observations.append(obs)
        if term or trunc:
            break
    return np.array(traj), np.array(rewards), np.array(observations)


def test_same_seed_gives_the_same_episode():
    actions = np.random.default_rng(0).uniform(-1, 1, (300, 3))
    a = _rollout(UAVDeconflictionEnv(num_obstacles=4), actions, seed=11)
    b = _rollout(UAVDeconflictionEnv(num_obstacles=4), actions, seed=11)
    c = _rollout(UAVDeconflictionEnv(num_obstacles=4), actions, seed=12)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0][:5], c[0][:5])


@pytest.mark.parametrize("n", [1, 8])
def test_kinematic_limits_hold_on_every_step_of_random_rollouts(n):
    cfg = EnvConfig(num_obstacles=n)
    rng = np.random.default_rng(n)
    for seed in range(6):
        traj, _, obs = _rollout(UAVDeconflictionEnv(config=cfg), rng.uniform(-1, 1, (500, 3)), seed)
        assert np.all(np.isfinite(traj)) and np.all(np.isfinite(obs))
        steps = np.diff(traj, axis=0)
        steps = steps[np.linalg.norm(steps, axis=1) > 1e-12]
        heading = np.arctan2(steps[:, 1], steps[:, 0])
        climb = np.arctan2(steps[:, 2], np.hypot(steps[:, 0], steps[:, 1]))
        assert np.all(climb >= cfg.climb_angle_min - 1e-9) and np.all(climb <= cfg.climb_angle_max + 1e-9)
        turn = np.abs(np.remainder(np.diff(heading) + np.pi, 2 * np.pi) - np.pi)
        assert np.all(turn <= cfg.max_turn_per_step + 1e-7)
        assert np.all(np.abs(np.diff(climb)) <= cfg.max_climb_change_per_step + 1e-7)
        assert np.all(np.linalg.norm(steps, axis=1) <= cfg.max_speed * cfg.dt + 1e-9)


@pytest.mark.parametrize("n,k", [(1, 1), (3, 1), (4, 3), (8, 2)])
def test_vector_form_equals_single_form_step_for_step(n, k):
    B = 5
    cfg = EnvConfig(num_obstacles=n, nearest_k=k)
    venv = UAVDeconflictionVectorEnv(B, config=cfg)
    singles = [UAVDeconflictionEnv(config=cfg) for _ in range(B)]
    ov, iv = venv.reset(seed=3)
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=3 + i)
        np.testing.assert_allclose(o, ov[i], rtol=0, atol=1e-9)
    done = [False] * B
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(700):
        a = rng.uniform(-1, 1, (B, 3))
        ov, rv, tv, trv, iv = venv.step(a)
        for i, e in enumerate(singles):
            if done[i]:  # next-step autoreset, as Gymnasium 1.x vector envs do
                o, info = e.reset()
                r, term, trunc = 0.0, False, False
                assert iv["episode_start"][i]
            else:
                o, r, term, trunc, info = e.step(a[i])
            np.testing.assert_allclose(o, ov[i], rtol=0, atol=1e-9)
            assert abs(r - rv[i]) <= 1e-9
            assert (term, trunc) == (tv[i], trv[i])
            np.testing.assert_allclose(info["true_position"], iv["true_position"][i], atol=1e-9)
            assert info["conflict"] == iv["conflict"][i]
            done[i] = term or trunc
            ended += done[i]
    assert ended >= B  # autoreset really happened


def test_ifds_planner_reaches_the_goal_with_one_obstacle_in_most_episodes():
    from envs.rollout import run_episodes

    m = run_episodes(envs.IFDSPlanner(), EnvConfig(num_obstacles=1), episodes=50, seed=0)
    assert m.success.mean() >= 0.9
    assert np.all(m.steps[m.success] < 500)


def test_ifds_planner_validates_its_parameters():
    with pytest.raises(ValueError, match="rho0"):
        envs.IFDSPlanner(rho0=5.0)
    a = envs.IFDSPlanner()(np.zeros((4, 9)))
    assert a.shape == (4, 3) and np.all(np.abs(a) <= 1)
    cfg = EnvConfig()
    params = cfg.action_low + (a[0] + 1) / 2 * (cfg.action_high - cfg.action_low)
    np.testing.assert_allclose(params, [1.0, 1.5, 1.5])


def test_truncation_at_the_step_budget():
    cfg = EnvConfig(max_steps=7)
    env = UAVDeconflictionEnv(config=cfg)
    env.reset(seed=0)
    for _t in range(7):
        _, _, term, trunc, _ = env.step(np.zeros(3))
    assert trunc and not term


def test_no_nan_reaches_observations_rewards_or_positions_in_any_density():
    rng = np.random.default_rng(9)
    for n in range(1, 9):
        venv = UAVDeconflictionVectorEnv(32, num_obstacles=n)
        obs, _ = venv.reset(seed=n)
        for _ in range(300):
            # extreme corners of the action box stress the Γ^(1/ρ) numerics
            a = rng.choice([-1.0, 1.0], (32, 3)) if rng.random() < 0.5 else rng.uniform(-1, 1, (32, 3))
            obs, r, _, _, info = venv.step(a)
            assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
            assert np.all(np.isfinite(info["true_position"]))


def test_goal_termination():
    env = UAVDeconflictionEnv(num_obstacles=1)
    goal = np.asarray(CFG.goal)
    # start 0.25 from the goal, obstacle far away (pattern 6 at t=0 sits at (10, 10, 5): use pattern 2)
    env.reset(seed=0, options={"start_position": goal - [0.25, 0.0, 0.0], "patterns": [2]})
    _, r, term, trunc, info = env.step(envs.IFDSPlanner().action)
    assert term and not trunc and info["reached_goal"]
    assert r > 2.0  # includes the goal bonus C1 = 3
    assert math.dist(info["true_position"], goal) < 0.2


def test_step_before_reset_and_after_the_end_raises():
    env = UAVDeconflictionEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))
    venv = UAVDeconflictionVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 3)))
    env = UAVDeconflictionEnv(max_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        *_, term, trunc, _ = env.step(np.zeros(3))
    assert term or trunc
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(np.zeros(3))  # no more rewards from a finished episode
    env.reset()
    env.step(np.zeros(3))  # a reset starts it again


