"""Adversarial meta-RL baseline: first-order MAML over perturbation tasks ε_k with a learned,
task-conditioned perturbation generator (paper appendix "Meta-Adversarial RL").

The critic learns Q on clean replay as in DDPG. The generator G_ψ(Φ, ε) ∈ ε·σ_Φ·[-1, 1]^d
(tanh head, ε in standardized units) is trained to minimize Q(Φ, μ(Φ + G(Φ, ε))). The actor is
meta-trained: for each task ε_k, an inner step θ'_k = θ - β ∇_θ L_k(θ) on one batch with
L_k(θ) = -mean Q(Φ, μ_θ(Φ + G(Φ, ε_k))), then the first-order meta-gradient Σ_k ∇_{θ'} L_k(θ'_k)
on a fresh batch updates θ. Generator and agent alternate, one step each per update.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.func import functional_call

from .ddpg import DDPG, DDPGConfig, optimizer_step
from .networks import mlp


@dataclass
class MetaConfig(DDPGConfig):
    tasks: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0)
    inner_lr: float = 1e-3
    generator_lr: float = 1e-3
    generator_hidden: tuple[int, ...] = (64, 64)


class Generator(torch.nn.Module):
    """δ = ε·σ·tanh(g([z, ε])) with z the normalized observation: stays in the ℓ∞ ball."""

    def __init__(self, obs_dim: int, hidden, normalizer) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.net = mlp([obs_dim + 1, *hidden, obs_dim], torch.nn.Tanh())

    def forward(self, obs: torch.Tensor, eps: float) -> torch.Tensor:
        z = self.normalizer(obs)
        e = torch.full((obs.shape[0], 1), float(eps))
        return eps * self.normalizer.std * self.net(torch.cat([z, e], dim=1))


class MetaAdversarial(DDPG):
    algorithm = "meta"

    def __init__(self, obs_dim: int, act_dim: int, cfg: MetaConfig, generator: torch.Generator) -> None:
        super().__init__(obs_dim, act_dim, cfg, generator)
        self.generator = Generator(obs_dim, cfg.generator_hidden, self.normalizer)
        self.generator_opt = torch.optim.Adam(self.generator.net.parameters(), lr=cfg.generator_lr)

    def state_modules(self):
        return {**super().state_modules(), "generator": self.generator}

    def optimizers(self):
        return {**super().optimizers(), "generator": self.generator_opt}

    def _task_loss(self, params: dict, s: torch.Tensor, eps: float) -> torch.Tensor:
        adv = s + self.generator(s, eps).detach()
        act = functional_call(self.actor, params, (adv,))
        return -self.critic(s, act).mean()

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        critic_loss = self.critic_step(batch)
        s = batch["obs"]

        # generator: make the attacked action bad according to the critic
        gen_loss = torch.stack([self.critic(s, self.actor(s + self.generator(s, e))).mean() for e in cfg.tasks]).mean()
        optimizer_step(self.generator_opt, gen_loss, self.generator.net.parameters(), cfg.grad_clip)

        # first-order MAML over the tasks: inner step on one half, meta-gradient on the other
        half = s.shape[0] // 2
        inner, outer = s[:half], s[half:]
        names = [n for n, _ in self.actor.named_parameters()]
        params = dict(self.actor.named_parameters())
        meta_grads = [torch.zeros_like(p) for p in params.values()]
        meta_loss = 0.0
        for eps in cfg.tasks:
            g_in = torch.autograd.grad(self._task_loss(params, inner, eps), list(params.values()))
            adapted = {
                n: (p - cfg.inner_lr * g).detach().requires_grad_(True)
                for (n, p), g in zip(params.items(), g_in, strict=True)
            }
            loss_out = self._task_loss(adapted, outer, eps)
            g_out = torch.autograd.grad(loss_out, [adapted[n] for n in names])
            for acc, g in zip(meta_grads, g_out, strict=True):
                acc.add_(g / len(cfg.tasks))
            meta_loss += loss_out.item() / len(cfg.tasks)
        self.actor_opt.zero_grad(set_to_none=True)
        for p, g in zip(params.values(), meta_grads, strict=True):
            p.grad = g
        torch.nn.utils.clip_grad_norm_(self.actor.body.parameters(), cfg.grad_clip)
        self.actor_opt.step()

        self.update_targets()
        return {"critic_loss": critic_loss.item(), "actor_loss": meta_loss, "generator_loss": gen_loss.item()}
