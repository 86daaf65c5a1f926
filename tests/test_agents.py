"""Agents: updates against hand-computed targets, α = 0 equals DDPG, SGLD, learning, checkpoints."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from agents.action_robust import ActionRobust, ARConfig
from agents.ddpg import DDPG, DDPGConfig
from agents.networks import Normalizer
from agents.sgld import PreconditionedSGLD

OBS, ACT = 9, 3


def tiny_batch(n: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(n, OBS, generator=g),
        "act": torch.rand(n, ACT, generator=g) * 2 - 1,
        "rew": torch.randn(n, generator=g),
        "next_obs": torch.randn(n, OBS, generator=g),
        "done": (torch.rand(n, generator=g) < 0.3).float(),
    }


def constant_net(module: torch.nn.Module, value: float) -> None:
    """Zero every weight and set the output bias: the network becomes the constant `value`."""
    with torch.no_grad():
        for p in module.body.parameters():
            p.zero_()
        module.body[-1 if isinstance(module.body[-1], torch.nn.Linear) else -2].bias.fill_(value)


def test_ddpg_critic_loss_matches_a_hand_computed_target():
    learner = DDPG(OBS, ACT, DDPGConfig(gamma=0.9), torch.Generator().manual_seed(0))
    constant_net(learner.critic, 0.5)
    constant_net(learner.critic_target, 2.0)
    b = tiny_batch()
    out = learner.update(b)
    y = b["rew"] + 0.9 * (1 - b["done"]) * 2.0  # Q' ≡ 2 whatever μ'(s') is
    assert out["critic_loss"] == pytest.approx(float(((0.5 - y) ** 2).mean()), rel=1e-6)


def test_ddpg_update_equals_an_independent_computation_on_random_networks():
    learner = DDPG(OBS, ACT, DDPGConfig(gamma=0.95, critic_lr=0.1, actor_lr=0.1), torch.Generator().manual_seed(1))
    b = tiny_batch(seed=3)
    critic0, actor_t, critic_t = copy.deepcopy(learner.critic), learner.actor_target, learner.critic_target
    with torch.no_grad():
        y = b["rew"] + 0.95 * (1 - b["done"]) * critic_t(b["next_obs"], actor_t(b["next_obs"]))
        expected = ((critic0(b["obs"], b["act"]) - y) ** 2).mean()
    out = learner.update(b)
    assert out["critic_loss"] == pytest.approx(float(expected), rel=1e-6)
    # the actor loss is evaluated with the freshly updated critic at Q(s, μ(s))
    with torch.no_grad():
        assert learner.critic(b["obs"], learner.actor(b["obs"])).mean() > -out["actor_loss"] - 1.0


@pytest.mark.parametrize("variant", ["nr", "pr"])
def test_action_robust_critic_target_matches_hand_computation(variant):
    alpha = 0.3
    learner = ActionRobust(
        OBS, ACT, ARConfig(alpha=alpha, variant=variant, gamma=0.9), torch.Generator().manual_seed(0)
    )
    b = tiny_batch(seed=5)
    with torch.no_grad():
        mu, nu = learner.actor_target(b["next_obs"]), learner.adversary_target(b["next_obs"])
        qt = learner.critic_target
        if variant == "nr":
            q_next = qt(b["next_obs"], (1 - alpha) * mu + alpha * nu)
        else:
            q_next = (1 - alpha) * qt(b["next_obs"], mu) + alpha * qt(b["next_obs"], nu)
        y = b["rew"] + 0.9 * (1 - b["done"]) * q_next
        expected = ((learner.critic(b["obs"], b["act"]) - y) ** 2).mean()
    assert learner.update(b)["critic_loss"] == pytest.approx(float(expected), rel=1e-6)


def test_action_robust_adversary_lowers_q_and_agent_raises_it():
    learner = ActionRobust(OBS, ACT, ARConfig(alpha=0.5, actor_lr=1e-2), torch.Generator().manual_seed(2))
    b = tiny_batch(64, seed=6)
    s = b["obs"]
    with torch.no_grad():
        q_agent0 = learner.critic(s, learner.actor(s)).mean()
        q_adv0 = learner.critic(s, learner.adversary(s)).mean()
    # freeze the critic to isolate the policy steps
    learner.critic_opt.param_groups[0]["lr"] = 0.0
    for _ in range(20):
        learner.update(b)
    with torch.no_grad():
        assert learner.critic(s, learner.actor(s)).mean() > q_agent0
        assert learner.critic(s, learner.adversary(s)).mean() < q_adv0


@pytest.mark.parametrize("variant", ["nr", "mne"])
def test_alpha_zero_action_robust_equals_ddpg(variant):
    torch.manual_seed(7)
    ddpg = DDPG(OBS, ACT, DDPGConfig(), torch.Generator().manual_seed(0))
    torch.manual_seed(7)
    cfg = ARConfig(alpha=0.0, variant=variant, sgld_psi=0.0, average_beta=1.0)
    ar = ActionRobust(OBS, ACT, cfg, torch.Generator().manual_seed(0))
    for k in range(5):
        b = tiny_batch(32, seed=k)
        ddpg.update(b)
        ar.update(b)
    for m1, m2 in ((ddpg.actor, ar.actor), (ddpg.critic, ar.critic), (ddpg.critic_target, ar.critic_target)):
        for p, q in zip(m1.parameters(), m2.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=0)


def _train_pair(psi: float):
    torch.manual_seed(0)
    a = torch.nn.Linear(5, 3)
    b = copy.deepcopy(a)
    opt_a = torch.optim.Adam(a.parameters(), lr=1e-2)
    opt_b = PreconditionedSGLD(
        b.parameters(), base=torch.optim.Adam, psi=psi, generator=torch.Generator().manual_seed(1), lr=1e-2
    )
    x = torch.randn(32, 5)
    for _ in range(10):
        for net, opt in ((a, opt_a), (b, opt_b)):
            opt.zero_grad()
            (net(x) ** 2).sum().backward()
            opt.step()
    return a, b


def test_sgld_with_zero_noise_equals_its_base_optimizer():
    a, b = _train_pair(0.0)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_sgld_with_noise_moves_away_from_the_base_optimizer():
    a, b = _train_pair(0.5)
    assert any(not torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))


def test_sgld_noise_has_the_preconditioned_variance():
    p = torch.nn.Parameter(torch.zeros(20000))
    opt = PreconditionedSGLD([p], base=torch.optim.SGD, psi=1.0, rho=0.0, centered_noise=True,
                             generator=torch.Generator().manual_seed(0), lr=1.0)  # fmt: skip
    # ρ = 0: μ_n = g_n, C_n = (g - μ_n)(g - μ_{n-1}) = 0 on the first step -> no noise
    p.grad = torch.full_like(p, 2.0)
    opt.step()
    torch.testing.assert_close(p.detach(), torch.full_like(p, -2.0))
    opt2 = PreconditionedSGLD([p], base=torch.optim.SGD, psi=1.0, rho=0.5, centered_noise=True,
                              generator=torch.Generator().manual_seed(0), lr=1.0)  # fmt: skip
    before = p.detach().clone()
    p.grad = torch.full_like(p, 2.0)
    opt2.step()  # μ = 1, C = 0.5·(2 - 1)(2 - 0) = 1 -> noise N(0, 1)
    step = before - p.detach()
    assert abs(float(step.mean()) - 2.0) < 0.05 and abs(float(step.std()) - 1.0) < 0.05


def test_normalizer_running_statistics_match_numpy():
    rng = np.random.default_rng(0)
    n = Normalizer(4)
    data = rng.normal(3.0, 2.0, (1000, 4))
    for chunk in np.array_split(data, 7):
        n.update(chunk)
    np.testing.assert_allclose(n.mean.numpy(), data.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(n.std.numpy(), np.sqrt(data.var(axis=0) + 1e-4), rtol=1e-5)
    n.frozen = True
    n.update(data * 100)
    np.testing.assert_allclose(n.mean.numpy(), data.mean(axis=0), rtol=1e-5)


def test_sa_regularizer_bounds_contain_sampled_deviations():
    from agents.sa_ddpg import SADDPG, SAConfig

    learner = SADDPG(OBS, ACT, SAConfig(), torch.Generator().manual_seed(0))
    learner.normalizer.update(np.random.default_rng(0).normal(0, 2, (500, OBS)))
    s = torch.randn(16, OBS) * 2
    eps = 0.3
    bound = learner.deviation_bound(s, eps).detach()
    std = learner.normalizer.std
    with torch.no_grad():
        mu = learner.actor(s)
        worst = torch.zeros(16)
        for _ in range(50):
            corner = s + eps * std * torch.sign(torch.randn(16, OBS))  # raw units: ε·σ per dimension
            inside = s + eps * std * (2 * torch.rand(16, OBS) - 1)
            for x in (corner, inside):
                worst = torch.maximum(worst, ((learner.actor(x) - mu) ** 2).sum(dim=1))
    assert torch.all(worst <= bound + 1e-5)
    assert torch.all(bound > 0)


def test_meta_generator_stays_in_the_ball():
    from agents.meta_adversarial import MetaAdversarial, MetaConfig

    learner = MetaAdversarial(OBS, ACT, MetaConfig(), torch.Generator().manual_seed(0))
    s = torch.randn(32, OBS)
    for eps in (0.5, 3.0):
        delta = learner.generator(s, eps)
        assert torch.all(delta.abs() <= eps * learner.normalizer.std + 1e-6)
    out = learner.update(tiny_batch(32))
    assert np.isfinite(out["actor_loss"]) and np.isfinite(out["generator_loss"])


def test_meta_tasks_wait_for_the_warm_up_then_ramp_to_their_levels():
    """Plain DDPG actor steps (the generator untouched) before task_start, then task levels
    growing linearly to their full value over task_ramp updates."""
    from agents.meta_adversarial import MetaAdversarial, MetaConfig

    cfg = MetaConfig(task_start=2, task_ramp=4)
    learner = MetaAdversarial(OBS, ACT, cfg, torch.Generator().manual_seed(0))

    def generator_params():
        return [p.detach().clone() for p in learner.generator.net.parameters()]

    gen0 = generator_params()
    scales = [learner.update(tiny_batch(32, seed=0))["task_scale"] for _ in range(2)]
    assert all(torch.equal(a, b) for a, b in zip(gen0, generator_params(), strict=True))
    scales += [learner.update(tiny_batch(32, seed=i))["task_scale"] for i in range(6)]
    assert scales == [0.0, 0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert learner.n_updates == 8
    assert not all(torch.equal(a, b) for a, b in zip(gen0, generator_params(), strict=True))


def test_td_errors_signed_and_squared_normalized_forms():
    from agents.td import mixture_actor, td_errors

    learner = ActionRobust(OBS, ACT, ARConfig(alpha=0.2, gamma=0.9), torch.Generator().manual_seed(3))
    b = tiny_batch(64, seed=9)
    nxt = mixture_actor(learner.actor_target, learner.adversary_target, 0.2)
    with torch.no_grad():
        expected = (
            b["rew"]
            + 0.9 * (1 - b["done"]) * learner.critic_target(b["next_obs"], nxt(b["next_obs"]))
            - learner.critic(b["obs"], b["act"])
        )
        signed = td_errors(learner.critic, learner.critic_target, nxt, b, 0.9)
        squared = td_errors(learner.critic, learner.critic_target, nxt, b, 0.9, squared=True)
        given = td_errors(learner.critic, learner.critic_target, nxt, b, 0.9, squared=True, sigma2=2.0)
    torch.testing.assert_close(signed, expected)
    torch.testing.assert_close(squared, expected**2 / expected.var())
    torch.testing.assert_close(given, expected**2 / 2.0)


def test_sa_kappa_schedule_warms_up_then_ramps_to_kappa():
    from agents.sa_ddpg import SAConfig

    c = SAConfig(kappa=0.2, kappa_start=100, kappa_ramp=50)
    assert c.kappa_at(0) == 0.0 and c.kappa_at(99) == 0.0
    assert c.kappa_at(100) == pytest.approx(0.2 / 50) and c.kappa_at(124) == pytest.approx(0.1)
    assert c.kappa_at(149) == pytest.approx(0.2) and c.kappa_at(10_000) == pytest.approx(0.2)
    assert SAConfig(kappa=1.0, kappa_start=0, kappa_ramp=0).kappa_at(0) == 1.0  # constant κ
