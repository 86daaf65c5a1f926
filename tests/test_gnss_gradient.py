"""The torch episode at any density (certify/reach/episode_torch.py) and the gradient GNSS search
built on it (certify/attacks/gnss_gradient.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks.gnss_gradient import searched_gradient_bias, sequence
from certify.attacks.gnss_search import _fly
from certify.reach.episode_torch import episode_returns
from envs import EnvConfig, UAVDeconflictionVectorEnv

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")


def _cfg(n: int, steps: int) -> EnvConfig:
    return EnvConfig.from_dict({**DDPG.env_config.to_dict(), "num_obstacles": n, "spoof_planner": True,
                                "max_steps": steps})  # fmt: skip


def test_the_torch_episode_gives_the_envs_returns_at_densities_1_and_4_under_varying_biases():
    for n in (1, 4):
        cfg = _cfg(n, 90)
        seeds = 300 + np.arange(5)
        rng = np.random.default_rng(n)
        sched = rng.normal(size=(5, cfg.max_steps, 3))
        sched *= 0.9 / np.maximum(np.linalg.norm(sched, axis=2, keepdims=True), 1.0)
        env_returns = _fly(NumpyPolicy(DDPG.actor), cfg, seeds, sched).reward
        env = UAVDeconflictionVectorEnv(5, config=cfg)
        env.reset(seed=[int(s) for s in seeds])
        with torch.no_grad():
            port = episode_returns(DDPG.actor, cfg, env._pos.copy(), env._patterns.copy(), torch.as_tensor(sched))
        np.testing.assert_allclose(port.numpy(), env_returns, rtol=0, atol=1e-9)


def test_the_parametrised_sequences_keep_their_norm_and_rate_caps_at_every_step():
    rng = np.random.default_rng(0)
    for beta, rate in ((1.0, None), (1.0, 0.05), (0.3, 0.0)):
        u = torch.as_tensor(rng.normal(scale=3.0, size=(16, 60, 3)))
        b = sequence(u, beta, rate).numpy()
        assert np.linalg.norm(b, axis=2).max() <= beta * (1 + 1e-12)
        if rate is not None:
            assert np.linalg.norm(np.diff(b, axis=1), axis=2).max() <= rate * (1 + 1e-12) + 1e-15


@pytest.mark.slow
def test_the_gradient_search_is_never_weaker_than_its_start_and_stays_in_its_set():
    cfg = _cfg(2, 70)
    rng = np.random.default_rng(3)
    start = rng.normal(size=(3, cfg.max_steps, 3))
    start *= 0.8 / np.linalg.norm(start, axis=2, keepdims=True)
    for rate in (None, 0.1):
        s = start if rate is None else np.repeat(start[:, :1], cfg.max_steps, axis=1)
        found = searched_gradient_bias(DDPG.actor, cfg, 3, 40, 0.8, rate=rate, iterations=2, start=s)
        assert np.all(found.metrics.reward <= found.start_return + 1e-9)
        assert np.linalg.norm(found.schedules, axis=2).max() <= 0.8 * (1 + 1e-12)
        if rate is not None:
            assert np.linalg.norm(np.diff(found.schedules, axis=1), axis=2).max() <= rate * (1 + 1e-12)
        replay = _fly(NumpyPolicy(DDPG.actor), cfg, 40 + np.arange(3), found.schedules)
        np.testing.assert_allclose(replay.reward, found.metrics.reward, rtol=0, atol=1e-9)  # what it reports, it flew


@pytest.mark.slow
def test_a_rate_capped_gradient_search_starts_from_the_varying_search_inside_the_same_cap():
    """Its start is varying-search's answer under the same rate cap (not a constant, which would
    leave it weaker than the constant search): never weaker than that."""
    from certify.attacks.gnss_search import searched_varying_bias

    cfg = _cfg(2, 70)
    rate = 0.12  # per step: the luring attack's 1.2 per second
    varying = searched_varying_bias(NumpyPolicy(DDPG.actor), cfg, 2, 60, 0.8, rate=rate / cfg.dt)
    found = searched_gradient_bias(DDPG.actor, cfg, 2, 60, 0.8, rate=rate, iterations=1)
    np.testing.assert_allclose(found.start_return, varying.metrics.reward, rtol=0, atol=1e-6)
    assert np.all(found.metrics.reward <= found.start_return + 1e-12)
    assert np.linalg.norm(np.diff(found.schedules, axis=1), axis=2).max() <= rate * (1 + 1e-9)
