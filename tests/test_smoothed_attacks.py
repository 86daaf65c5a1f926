"""Attacks built for smoothed policies (agents/obs_attacks.py): the smoothed attack stays in its
ℓ∞ ball and lowers the smoothed policy's expected-action value more than the point attack does;
the budgeted burst never spends more than its total ℓ2 budget over an episode, and a planted
overspend is caught; the smoothing certificate runs it against the smoothed policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agents.checkpoint import load_policy
from agents.obs_attacks import BudgetedBurst, CriticPGD, SmoothedCriticPGD
from envs import EnvConfig, UAVDeconflictionVectorEnv

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ddpg():
    return load_policy(ROOT / "policies" / "ddpg")


def _states(bundle, n: int, seed: int) -> torch.Tensor:
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 4})
    env = UAVDeconflictionVectorEnv(n, config=cfg)
    obs, _ = env.reset(seed=seed)
    for _ in range(40):  # toward the obstacles, where the actions matter
        with torch.no_grad():
            act = bundle.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)
        obs, *_ = env.step(act)
    return torch.as_tensor(obs, dtype=torch.float32)


def _smoothed_value(bundle, clean, x, scale, draws: int = 512) -> torch.Tensor:
    """Q(s, E_ξ[μ(x + ξ)]) per row, the expectation over fresh draws (not the attack's)."""
    g = torch.Generator().manual_seed(99)
    xi = torch.as_tensor(scale, dtype=torch.float32) * torch.randn((draws, *x.shape), generator=g)
    with torch.no_grad():
        a = bundle.actor((x[None] + xi).reshape(-1, x.shape[1])).reshape(draws, x.shape[0], -1).mean(dim=0)
        return bundle.critic(clean, a)


def test_the_smoothed_attack_stays_in_its_ball_and_beats_the_point_attack_on_the_smoothed_policy(ddpg):
    obs = _states(ddpg, 64, 3)
    scale = 1.0 * ddpg.normalizer.std.numpy()  # σ = 1 in normalised units: noise that hides the point gradient
    radius = 0.5 * ddpg.normalizer.std.reshape(1, -1)
    smoothed = SmoothedCriticPGD(0.5, scale, samples=16).perturb(obs, ddpg, radius, torch.Generator().manual_seed(0))
    point = CriticPGD(0.5).perturb(obs, ddpg, radius, torch.Generator().manual_seed(0))
    assert torch.all((smoothed - obs).abs() <= radius * (1 + 1e-6))
    v_smoothed = _smoothed_value(ddpg, obs, smoothed, scale)
    v_point = _smoothed_value(ddpg, obs, point, scale)
    v_clean = _smoothed_value(ddpg, obs, obs, scale)
    assert v_smoothed.mean() < v_point.mean() < v_clean.mean() + 1e-3
    assert (v_smoothed < v_point).float().mean() > 0.5


def _spent_per_row(bundle, budget: float, eps: float, steps: int = 80) -> np.ndarray:
    """Each row's total ℓ2 (normalised units) between what the victim saw and the clean observation."""
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 4})
    scale = 0.5 * bundle.normalizer.std.numpy()
    env = BudgetedBurst(UAVDeconflictionVectorEnv(16, config=cfg), SmoothedCriticPGD(eps, scale, samples=4, restarts=1),
                        bundle, budget, trigger=6.0, seed=1)  # fmt: skip
    sigma = bundle.normalizer.std.numpy().astype(np.float64)
    obs, info = env.reset(seed=5)
    total = np.sum(((obs - info["clean_obs"]) / sigma) ** 2, axis=1)
    for _ in range(steps):
        with torch.no_grad():
            act = bundle.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)
        obs, _, term, trunc, info = env.step(act)
        step = np.sum(((obs - info["clean_obs"]) / sigma) ** 2, axis=1)
        assert np.all(np.abs(obs - info["clean_obs"]) <= eps * sigma * (1 + 1e-6) + 1e-9)  # the ℓ∞ ball per step
        total += np.where(term | trunc, 0.0, step)
        np.testing.assert_allclose(info["attack_spent"] ** 2, env.spent2)
    return np.sqrt(total)


def test_the_budgeted_burst_never_spends_more_than_its_budget_over_an_episode(ddpg):
    spent = _spent_per_row(ddpg, budget=1.0, eps=0.3)
    assert np.all(spent <= 1.0 * (1 + 1e-6))
    assert np.max(spent) > 0.99  # the budget binds: the cap is what keeps it in


def test_a_planted_overspend_is_caught(ddpg, monkeypatch):
    monkeypatch.setattr(BudgetedBurst, "budget", property(lambda self: 1e9, lambda self, v: None), raising=False)
    assert np.max(_spent_per_row(ddpg, budget=1.0, eps=0.3)) > 1.0


@pytest.mark.slow
def test_the_smoothing_certificate_runs_the_smoothed_attack_on_the_smoothed_policy(ddpg):
    from certify.smoothing.certificate import SmoothingSetup, certify_budget

    cfg = EnvConfig.from_dict({**ddpg.env_config.to_dict(), "num_obstacles": 4, "spoof_planner": True})
    setup = SmoothingSetup(ddpg.actor, ddpg.normalizer.std.numpy(), cfg, 0.99, (-530.0, 10.0), ddpg,
                           episodes=100, pilot_episodes=20, attack_episodes=20,
                           critic=ddpg.critic)  # fmt: skip
    row = certify_budget(setup, "obs", 4.0)
    labels = [a["attack"] for a in row["attacks"]]
    assert any(lbl.startswith("smoothed attack") for lbl in labels) and any(lbl.startswith("transfer") for lbl in labels)
    smoothed = next(a for a in row["attacks"] if a["attack"].startswith("smoothed attack"))
    assert row["smoothed_return_lower_bound"] <= smoothed["smoothed"]["mean_return"] + 3 * smoothed["smoothed"]["sem"]
