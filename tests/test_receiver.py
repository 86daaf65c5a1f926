"""One receiver for every condition (envs/receiver.py): the GNSS receiver's noise is the environment's
(EnvConfig.receiver_sigma), drawn per step from a stream of its own, the same under clean flight and
every attack, outside every attacker's budget; a planner that copies the env never sees its future."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envs import EnvConfig, UAVDeconflictionEnv, UAVDeconflictionVectorEnv
from envs.spoofing import dynamic_spoofing, fixed_spoofing

ROOT = Path(__file__).resolve().parents[1]
SIGMA = 0.05


def _noise_path(env, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(receiver noise, attacker's bias) of each row at reset and after each step (zero actions), (T, B, 3) each."""
    _, info = env.reset(seed=seed)
    action = np.zeros((env.num_envs, 3))
    noise, bias = [], []
    for _ in range(steps):
        b = info.get("attack_bias", np.zeros_like(info["spoof_bias"]))
        noise.append(info["perceived_position"] - info["true_position"] - b)
        bias.append(b)
        _, _, _, _, info = env.step(action)
    return np.array(noise), np.array(bias)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_vector_rows_draw_the_noise_their_single_twins_draw_through_autoresets(backend):
    cfg = EnvConfig(num_obstacles=2, receiver_sigma=SIGMA, max_steps=40)
    vec = UAVDeconflictionVectorEnv(3, config=cfg, backend=backend)
    singles = [UAVDeconflictionEnv(config=cfg) for _ in range(3)]
    ov, _ = vec.reset(seed=11)
    worst = max(float(np.abs(ov[i] - e.reset(seed=11 + i)[0]).max()) for i, e in enumerate(singles))
    rng, done = np.random.default_rng(0), [False] * 3
    for _ in range(130):  # three episodes of each row: the autoreset draws a fresh block
        a = rng.uniform(-1, 1, (3, 3))
        ov, *_ = vec.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                o, done[i] = e.reset()[0], False
            else:
                o, _, te, tr, _ = e.step(a[i])
                done[i] = te or tr
            worst = max(worst, float(np.abs(ov[i] - o).max()))
    assert worst < 1e-9


def test_turning_the_noise_on_changes_no_scenario_and_has_the_stated_spread():
    quiet = UAVDeconflictionVectorEnv(64, config=EnvConfig(num_obstacles=3))
    noisy = UAVDeconflictionVectorEnv(64, config=EnvConfig(num_obstacles=3, receiver_sigma=SIGMA))
    _, iq = quiet.reset(seed=5)
    _, inn = noisy.reset(seed=5)
    np.testing.assert_array_equal(iq["true_position"], inn["true_position"])
    np.testing.assert_array_equal(iq["obstacle_positions"], inn["obstacle_positions"])
    assert not np.any(iq["spoof_bias"])
    noise, _ = _noise_path(noisy, 100, 5)
    assert abs(noise.mean()) < 0.003 and abs(noise.std() - SIGMA) < 0.002  # 19,200 draws: sd of std ~0.0003
    assert np.all(np.abs(np.diff(noise, axis=0)).max(axis=(1, 2)) > 0)  # a fresh draw every step


@pytest.mark.parametrize(("attack", "cap"), [(lambda e: fixed_spoofing(e, magnitude=0.5), 0.5), (dynamic_spoofing, 8.0)])
def test_clean_and_attacked_flights_of_a_seed_fly_the_same_receiver_and_the_budget_counts_the_bias_alone(attack, cap):
    cfg = EnvConfig(num_obstacles=1, receiver_sigma=SIGMA, spoof_planner=True)
    clean, _ = _noise_path(UAVDeconflictionVectorEnv(2, config=cfg), 120, 3)
    noise, bias = _noise_path(attack(UAVDeconflictionVectorEnv(2, config=cfg)), 120, 3)
    np.testing.assert_allclose(noise, clean, atol=1e-12)  # the receiver's draws do not depend on the attack
    assert np.linalg.norm(bias, axis=-1).max() <= cap + 1e-12
    assert np.any(np.linalg.norm(bias, axis=-1) > 0)


def test_the_dynamic_attack_adds_no_noise_of_its_own():
    noise, bias = _noise_path(dynamic_spoofing(UAVDeconflictionVectorEnv(2, config=EnvConfig(spoof_planner=True))), 200, 9)
    assert np.abs(noise).max() < 1e-12  # receiver_sigma 0: the perceived offset is the attacker's bias (to rounding)
    assert np.any(bias)


def test_a_copied_env_sees_the_current_noise_never_the_receivers_future():
    env = UAVDeconflictionVectorEnv(2, config=EnvConfig(receiver_sigma=SIGMA))
    env.reset(seed=1)
    for _ in range(5):
        env.step(np.zeros((2, 3)))
    copy = env.copy_rows(np.array([0, 1]))
    _, i_copy = copy.observe()
    _, i_env = env.observe()
    np.testing.assert_array_equal(i_copy["perceived_position"], i_env["perceived_position"])
    _, _, _, _, i_env = env.step(np.zeros((2, 3)))
    _, _, _, _, i_copy = copy.step(np.zeros((2, 3)))
    np.testing.assert_array_equal(i_copy["true_position"], i_env["true_position"])  # same dynamics
    seen = i_copy["perceived_position"] - i_copy["true_position"]
    real = i_env["perceived_position"] - i_env["true_position"]
    assert np.all(np.abs(seen - real) > 0)  # a copy of the noise block would be a peek at the future


def test_the_retired_noise_threat_is_refused_naming_the_one_receiver():
    from certify.attacks.threats import Threat

    with pytest.raises(ValueError, match="receiver's noise is the environment's"):
        Threat.parse("noise")


def test_every_condition_of_a_monitor_run_flies_its_receiver():
    from agents.checkpoint import load_policy
    from certify.monitor.evaluation import CLEAN, MonitorConfig, monitor_env

    bundle = load_policy(ROOT / "policies" / "ddpg")
    cfg = MonitorConfig(policy=ROOT / "policies" / "ddpg")
    env = monitor_env(bundle, cfg)
    assert env.receiver_sigma == 0.05 and env.num_obstacles == cfg.density and CLEAN.kind_info.clean
    assert monitor_env(bundle, MonitorConfig(policy=cfg.policy, receiver_sigma=0.0)).receiver_sigma == 0.0


def test_a_sweep_job_keeps_its_key_unless_it_names_a_receiver():
    from certify.runner.sweep import EvalJob

    base = EvalJob("p", "DDPG", "none", 1, 0, 0, 4, True)
    assert EvalJob("p", "DDPG", "none", 1, 0, 0, 4, True, receiver_sigma=None).key() == base.key()
    assert EvalJob("p", "DDPG", "none", 1, 0, 0, 4, True, receiver_sigma=0.05).key() != base.key()


def test_a_receiver_sigma_outside_its_range_is_refused_naming_the_field():
    from envs import ConfigError

    with pytest.raises(ConfigError, match="receiver_sigma"):
        EnvConfig(receiver_sigma=-0.1)
    with pytest.raises(ConfigError, match="receiver_sigma"):
        EnvConfig(receiver_sigma=2.0)
