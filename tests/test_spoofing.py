"""GNSS spoofing wrappers: observations only, constraints of the dynamic attack, planner mode."""

from __future__ import annotations

import numpy as np
import pytest

import envs
from envs import (
    DynamicSpoofing,
    EnvConfig,
    FixedSpoofing,
    UAVDeconflictionEnv,
    UAVDeconflictionVectorEnv,
    dynamic_spoofing,
    fixed_spoofing,
)
from envs.rollout import run_episodes


def _fly(env, actions, seed):
    obs, info = env.reset(seed=seed)
    pos, rew, obs_l, offs = [info["true_position"]], [], [obs], [info["spoof_bias"]]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        pos.append(info["true_position"])
        rew.append(r)
        obs_l.append(obs)
        offs.append(info["spoof_bias"])
        if term or trunc:
            break
    return np.array(pos), np.array(rew), np.array(obs_l), np.array(offs)


@pytest.mark.parametrize(
    "wrap",
    [
        lambda e: FixedSpoofing(e, bias=(0.8, -0.5, 0.3)),
        lambda e: FixedSpoofing(e, magnitude=2.0),
        lambda e: DynamicSpoofing(e),
    ],
    ids=["fixed-vector", "fixed-magnitude", "dynamic"],
)
def test_spoofed_and_clean_runs_fly_identical_true_trajectories_and_rewards(wrap):
    actions = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    clean = _fly(UAVDeconflictionEnv(num_obstacles=3), actions, seed=4)
    spoofed = _fly(wrap(UAVDeconflictionEnv(num_obstacles=3)), actions, seed=4)
    np.testing.assert_array_equal(clean[0], spoofed[0])
    np.testing.assert_array_equal(clean[1], spoofed[1])
    # the observation is the clean one seen from the perceived position P + offset
    offs = spoofed[3]
    assert np.any(np.linalg.norm(offs, axis=1) > 0.1)
    np.testing.assert_allclose(spoofed[2][:, :3], clean[2][:, :3] - offs, atol=1e-9)


def test_vector_spoofing_keeps_true_dynamics_and_resets_per_episode():
    B = 16
    rng = np.random.default_rng(1)
    clean = UAVDeconflictionVectorEnv(B, num_obstacles=2)
    spoofed = fixed_spoofing(UAVDeconflictionVectorEnv(B, num_obstacles=2), magnitude=1.5)
    clean.reset(seed=0)
    _, info = spoofed.reset(seed=0)
    bias = info["attack_bias"].copy()
    np.testing.assert_allclose(np.linalg.norm(bias, axis=1), 1.5)
    changed = 0
    for _ in range(700):
        a = rng.uniform(-1, 1, (B, 3))
        _, rc, tc, trc, ic = clean.step(a)
        _, rs, ts, trs, is_ = spoofed.step(a)
        np.testing.assert_array_equal(ic["true_position"], is_["true_position"])
        np.testing.assert_array_equal(rc, rs)
        start = is_["episode_start"]
        # constant within an episode, redrawn (same magnitude) at every new episode
        np.testing.assert_array_equal(is_["attack_bias"][~start], bias[~start])
        changed += np.sum(np.any(is_["attack_bias"][start] != bias[start], axis=1))
        bias = is_["attack_bias"].copy()
        np.testing.assert_allclose(np.linalg.norm(bias, axis=1), 1.5)
    assert changed >= B


def test_dynamic_attack_constraints_hold_at_every_step_of_many_episodes():
    B = 48
    atk = dict(zeta_p=8.0, r_max=1.2, a_max=0.85, dt=0.1)
    venv = dynamic_spoofing(UAVDeconflictionVectorEnv(B, num_obstacles=4), **atk)
    _, info = venv.reset(seed=0)
    b_prev = info["attack_bias"].copy()
    rate_prev = np.zeros((B, 3))
    rng = np.random.default_rng(2)
    active_steps = 0
    planner = envs.IFDSPlanner()
    episodes = 0
    for _t in range(1500):
        a = planner.action + 0.3 * rng.standard_normal((B, 3))
        _, _, term, trunc, info = venv.step(np.clip(a, -1, 1))
        b = info["attack_bias"]
        start = info["episode_start"]
        episodes += start.sum()
        np.testing.assert_array_equal(b[start], 0.0)
        rate = (b - b_prev) / atk["dt"]
        rate[start] = 0.0
        keep = ~start
        assert np.all(np.linalg.norm(b, axis=1) <= atk["zeta_p"] + 1e-9)
        assert np.all(np.linalg.norm(rate[keep], axis=1) <= atk["r_max"] + 1e-9)
        assert np.all(np.linalg.norm((rate - rate_prev)[keep], axis=1) <= atk["a_max"] * atk["dt"] + 1e-9)
        np.testing.assert_allclose(info["attack_bias_rate"][keep], rate[keep], atol=1e-9)
        active_steps += np.sum(np.linalg.norm(b, axis=1) > 0.5)
        b_prev, rate_prev = b.copy(), rate
    assert episodes >= B  # many episodes, each starting from zero bias
    assert active_steps > 100  # the attack really engaged


def test_dynamic_attack_lures_away_from_the_nearest_obstacle_only_when_close():
    env = DynamicSpoofing(UAVDeconflictionEnv(num_obstacles=1))
    saw_close = 0
    for seed in range(20):
        _, info = env.reset(seed=seed)
        for _ in range(500):
            _, _, term, trunc, info = env.step(envs.IFDSPlanner().action)
            centre = info["obstacle_positions"][0]
            d = np.linalg.norm(info["true_position"] - centre)
            b = info["attack_bias"]
            if d < 3.0 and np.linalg.norm(b) > 0.3:
                saw_close += 1
                assert np.dot(b, info["true_position"] - centre) > 0  # perceived farther away
                assert info["clearance_perceived"] > info["clearance_true"]
            if term or trunc:
                break
    # far from the obstacle at the start: the gate is closed and the bias is zero
    _, info = env.reset(seed=3, options={"start_position": [0.0, 0.0, 20.0], "patterns": [6]})
    _, _, _, _, info = env.step(np.zeros(3))
    saw_far = np.linalg.norm(info["attack_bias"]) == 0.0
    assert saw_close and saw_far


def test_receiver_noise_is_added_to_the_perceived_position_not_to_the_bias():
    env = DynamicSpoofing(UAVDeconflictionEnv(receiver_sigma=0.05))
    _, info = env.reset(seed=0)
    noise = []
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.zeros(3))
        noise.append(info["spoof_bias"] - info["attack_bias"])
        np.testing.assert_allclose(info["perceived_position"], info["true_position"] + info["spoof_bias"])
        if term or trunc:
            break
    noise = np.array(noise)
    assert 0.03 < noise.std() < 0.07


def test_spoof_planner_mode_flies_to_the_spoofed_goal():
    """With spoof_planner the flow field runs on P̃ = P + b, so the UAV converges to P = goal - b.
    It reaches the true goal only by passing through its ball on the way (when b points back)."""
    clean = run_episodes(envs.IFDSPlanner(), EnvConfig(), 20, attack="none", seed=0)
    spoofed = run_episodes(envs.IFDSPlanner(), EnvConfig(spoof_planner=True), 20, attack="fixed", bias=1.0, seed=0)
    assert clean.success.all()
    assert spoofed.success.mean() < 0.8
    env = FixedSpoofing(UAVDeconflictionEnv(spoof_planner=True), bias=(0.0, 0.0, 1.0))  # b across the path
    env.reset(seed=0)
    late = []
    for t in range(500):
        _, _, term, trunc, info = env.step(envs.IFDSPlanner().action)
        if t >= 400:
            late.append(info["true_position"])
        if term or trunc:
            break
    assert trunc and not info["reached_goal"]
    # the turn-rate limit keeps it circling the spoofed goal instead of settling on it
    spoofed_goal = np.asarray(EnvConfig().goal) - [0.0, 0.0, 1.0]
    assert np.all(np.linalg.norm(np.array(late) - spoofed_goal, axis=1) < 1.5)
    assert np.linalg.norm(np.mean(late, axis=0) - spoofed_goal) < 0.5
    obs_only = run_episodes(envs.IFDSPlanner(), EnvConfig(), 20, attack="fixed", bias=1.0, seed=0)
    np.testing.assert_array_equal(obs_only.success, clean.success)  # the planner ignores observations


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"bias": (1, 2, 3), "magnitude": 1.0}, {"magnitude": -1.0}, {"bias": (1, 2)}, {"bias": (np.nan, 0, 0)}],
)
def test_fixed_spoofing_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        FixedSpoofing(UAVDeconflictionEnv(), **kwargs)


def test_dynamic_spoofing_rejects_bad_parameters():
    with pytest.raises(ValueError, match="r_max"):
        DynamicSpoofing(UAVDeconflictionEnv(), r_max=-1.0)
    with pytest.raises(ValueError, match="d_safe"):
        DynamicSpoofing(UAVDeconflictionEnv(), d_safe=6.0, d_activate=5.0)


def _check_dynamic_constraints(venv, atk, steps, act):
    """Run `steps` steps; assert the three constraints at every step; return the largest |b|/ζ_p."""
    B = venv.num_envs
    _, info = venv.reset(seed=0)
    b_prev, rate_prev = info["attack_bias"].copy(), np.zeros((B, 3))
    obs = None
    top = 0.0
    for _ in range(steps):
        _, _, _, _, info = venv.step(act(obs, info))
        obs = info
        b, start = info["attack_bias"], info["episode_start"]
        rate = (b - b_prev) / atk["dt"]
        rate[start] = 0.0
        keep = ~start
        assert np.all(np.linalg.norm(b, axis=1) <= atk["zeta_p"] * (1 + 1e-12))
        assert np.all(np.linalg.norm(rate[keep], axis=1) <= atk["r_max"] + 1e-9)
        assert np.all(np.linalg.norm((rate - rate_prev)[keep], axis=1) <= atk["a_max"] * atk["dt"] + 1e-9)
        top = max(top, float(np.max(np.linalg.norm(b, axis=1)) / atk["zeta_p"]))
        b_prev, rate_prev = b.copy(), rate
    return top


def test_dynamic_attack_keeps_the_acceleration_bound_where_the_cap_binds():
    atk = dict(zeta_p=0.6, r_max=1.2, a_max=0.85, dt=0.1)  # a small cap: it binds in most episodes
    venv = dynamic_spoofing(UAVDeconflictionVectorEnv(32, num_obstacles=4), **atk)
    rng = np.random.default_rng(3)
    planner = envs.IFDSPlanner()
    top = _check_dynamic_constraints(venv, atk, 800, lambda o, i: np.clip(planner.action + 0.3 * rng.standard_normal((32, 3)), -1, 1))
    assert top > 0.97  # the cap was reached, so the braking path was exercised


@pytest.mark.slow
def test_dynamic_attack_constraints_hold_on_the_shipped_curad_policy_in_dense_traffic():
    from pathlib import Path

    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy

    bundle = load_policy(Path(__file__).resolve().parents[1] / "policies" / "curad")
    policy = NumpyPolicy(bundle.actor)
    atk = dict(zeta_p=8.0, r_max=1.2, a_max=0.85, dt=0.1)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 8})
    venv = dynamic_spoofing(UAVDeconflictionVectorEnv(32, config=cfg), **atk)
    state = {"obs": None}
    obs0, _ = venv.reset(seed=0)
    state["obs"] = obs0

    def act(_o, _i):
        return policy(state["obs"])

    # _check_dynamic_constraints resets again with seed 0: same start as obs0
    orig_step = venv.step

    def step(a):
        out = orig_step(a)
        state["obs"] = out[0]
        return out

    venv.step = step
    top = _check_dynamic_constraints(venv, atk, 400, act)
    assert top > 0.5  # the attack engaged strongly in dense traffic


@pytest.mark.slow
@pytest.mark.parametrize("planner_mode", [False, True])
@pytest.mark.parametrize("wrap", ["fixed", "dynamic"])
def test_vector_row_i_under_attack_equals_a_single_env_seeded_s_plus_i(wrap, planner_mode):
    B, N = 4, 3
    cfg = EnvConfig(num_obstacles=N, spoof_planner=planner_mode)

    def attacked(env):
        return fixed_spoofing(env, magnitude=1.5) if wrap == "fixed" else dynamic_spoofing(env)

    venv = attacked(UAVDeconflictionVectorEnv(B, config=cfg))
    singles = [attacked(UAVDeconflictionEnv(config=cfg)) for _ in range(B)]
    ov, iv = venv.reset(seed=11)
    outs = [e.reset(seed=11 + i) for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    done = [False] * B
    keys = None
    for t in range(300):
        for i, (o, info) in enumerate(outs):
            np.testing.assert_allclose(o, ov[i], rtol=0, atol=1e-9, err_msg=f"row {i} step {t}")
            keys = keys or sorted(k for k in info if k != "episode_start")
            for k in keys:
                np.testing.assert_allclose(np.asarray(info[k], dtype=float), np.asarray(iv[k][i], dtype=float),
                                           rtol=0, atol=1e-9, err_msg=f"info[{k!r}] row {i} step {t}")  # fmt: skip
        a = rng.uniform(-1, 1, (B, 3))
        ov, rv, tv, trv, iv = venv.step(a)
        new = []
        for i, e in enumerate(singles):
            if done[i]:
                o, info = e.reset()
                done[i] = False
            else:
                o, r, term, trunc, info = e.step(a[i])
                assert abs(r - rv[i]) <= 1e-9 and (term, trunc) == (tv[i], trv[i])
                done[i] = term or trunc
            new.append((o, info))
        outs = new
    assert {"attack_bias", "spoof_bias", "perceived_position"} <= set(keys)


@pytest.mark.parametrize("make", [
    lambda: FixedSpoofing(UAVDeconflictionEnv(), magnitude=1.0),
    lambda: DynamicSpoofing(UAVDeconflictionEnv()),
    lambda: fixed_spoofing(UAVDeconflictionVectorEnv(3), magnitude=1.0),
    lambda: dynamic_spoofing(UAVDeconflictionVectorEnv(3)),
], ids=["fixed", "dynamic", "fixed-vector", "dynamic-vector"])
def test_spoofing_wrappers_pickle_and_deep_copy(make):
    import copy
    import pickle

    env = make()
    obs, _ = env.reset(seed=5)
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        assert type(clone) is type(env)
        a = np.zeros((3, 3)) if obs.ndim == 2 else np.zeros(3)
        np.testing.assert_array_equal(clone.step(a)[0], copy.deepcopy(env).step(a)[0])


def test_a_navigation_bias_lets_a_faithful_mode_fallback_fly_on_dead_reckoning():
    cfg = EnvConfig(num_obstacles=2, spoof_planner=True)
    actions = np.random.default_rng(3).uniform(-1, 1, (300, 3))
    clean = _fly(UAVDeconflictionEnv(config=cfg), actions, seed=8)
    env = FixedSpoofing(UAVDeconflictionEnv(config=cfg), bias=(1.0, -0.5, 0.2))
    spoofed = _fly(env, actions, seed=8)
    assert not np.allclose(clean[0][:50], spoofed[0][:50])  # faithful: the bias moves the flow field
    env.reset(seed=8)
    env.unwrapped.navigation_bias(np.zeros(3))  # navigate on the true (dead-reckoned) position
    pos = [env.unwrapped.true_position]
    for a in actions[: len(clean[0]) - 1]:
        _, _, term, trunc, info = env.step(a)
        pos.append(info["true_position"])
        if term or trunc:
            break
    np.testing.assert_array_equal(np.array(pos), clean[0][: len(pos)])
    env.reset(seed=8)
    assert env.unwrapped.nav_bias is None  # reset clears it
    with pytest.raises(ValueError):
        env.unwrapped.navigation_bias([np.nan, 0, 0])


@pytest.mark.parametrize("controller", ["outward", "random", "nonfinite"])
def test_commanded_spoofer_keeps_every_dynamic_constraint_whatever_its_controller_commands(controller):
    """The learned spoofer's projection: a controller that pushes the bias straight out at full
    command (where the norm cap binds and braking must start early), random commands far outside
    the unit ball, and non-finite ones; the three constraints hold at every step."""
    from envs.commanded_spoofing import CommandedSpoofingAttack
    from envs.spoofing import VectorSpoofingWrapper

    atk = dict(zeta_p=0.8, r_max=1.2, a_max=0.85, dt=0.1)
    rng = np.random.default_rng(5)

    def command(f):
        bias = f[:, 10:13]
        if controller == "outward":  # bang-bang away from the origin: drives |b| into the cap
            d = np.where(np.linalg.norm(bias, axis=1, keepdims=True) > 0, bias, 1.0)
            return 50.0 * d
        u = 30.0 * rng.standard_normal((f.shape[0], 3))
        if controller == "nonfinite":
            u[::3] = np.nan
            u[1::3, 0] = np.inf
        return u

    venv = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(16, num_obstacles=4),
                                 CommandedSpoofingAttack(command, **atk))  # fmt: skip
    assert venv.attack.FEATURES == 17
    planner = envs.IFDSPlanner()
    top = _check_dynamic_constraints(venv, atk, 300, lambda o, i: np.tile(planner.action, (16, 1)))
    if controller == "outward":
        assert top > 0.97  # the cap was reached: the braking path ran


def test_commanded_spoofer_features_describe_the_true_state():
    from envs.commanded_spoofing import CommandedSpoofingAttack

    env = UAVDeconflictionVectorEnv(4, num_obstacles=3)
    _, info = env.reset(seed=1)
    bias, rate = np.full((4, 3), 0.4), np.full((4, 3), -0.6)
    f = CommandedSpoofingAttack.features(info, bias, rate, 0.8, 1.2)
    j = np.argmin(info["clearances_true"], axis=1)
    near = info["obstacle_positions"][np.arange(4), j]
    np.testing.assert_allclose(f[:, 0:3], info["true_position"] / 10)
    np.testing.assert_allclose(f[:, 3:6], (info["true_position"] - near) / 5)
    np.testing.assert_allclose(f[:, 6], info["clearance_true"] / 5)
    np.testing.assert_allclose(f[:, 10:13], 0.5)
    np.testing.assert_allclose(f[:, 13:16], -0.5)


def test_the_single_env_wrappers_refuse_a_vector_env_and_name_the_factory():
    with pytest.raises(TypeError, match="fixed_spoofing"):
        FixedSpoofing(UAVDeconflictionVectorEnv(2), magnitude=1.0)
    with pytest.raises(TypeError, match="dynamic_spoofing"):
        DynamicSpoofing(UAVDeconflictionVectorEnv(2))
    assert isinstance(fixed_spoofing(UAVDeconflictionEnv(), magnitude=1.0), FixedSpoofing)
    assert isinstance(dynamic_spoofing(UAVDeconflictionVectorEnv(2)), envs.VectorSpoofingWrapper)
