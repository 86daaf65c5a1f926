"""Adversarial meta-RL baseline: first-order MAML over perturbation tasks ε_k with a learned,
task-conditioned perturbation generator (paper appendix "Meta-Adversarial RL").

The critic learns Q on clean replay as in DDPG. The generator G_ψ(Φ, ε) ∈ ε·σ_Φ·[-1, 1]^d
(tanh head, ε in standardized units) is trained to minimize Q(Φ, μ(Φ + G(Φ, ε))). The actor is
meta-trained: for each task ε_k, an inner step θ'_k = θ - β ∇_θ L_k(θ) on one batch with
L_k(θ) = -mean Q(Φ, μ_θ(Φ + G(Φ, ε_k))), then the first-order meta-gradient Σ_k ∇_{θ'} L_k(θ'_k)
on a fresh batch updates θ. Generator and agent alternate, one step each per update.

The task levels are ramped in after a DDPG warm-up, as SA-DDPG's regulariser is (Zhang et al.
2020): ε_k(n) = ε_k·min(1, (n - task_start + 1) / task_ramp), plain DDPG actor steps before
task_start. Tasks ε = 1..4 from the first update trained a constant controller (actions within
4% of the box on every output over the states it visited): a perturbation of 4σ on every
coordinate leaves the actor nothing to read, and its worst case is a constant action.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.func import functional_call

from .ddpg import DDPG, DDPGConfig, optimizer_step
from .networks import mlp


@dataclass
class MetaConfig(DDPGConfig):
    # task levels in standardized units, up to the attack suite's budget 1 (1, 2, 3, 4 trained a
    # constant controller; module docstring)
    tasks: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    task_start: int = 2_000  # plain DDPG updates before the tasks start
    task_ramp: int = 8_000  # updates over which the task levels grow to their full value
    inner_lr: float = 1e-3
    generator_lr: float = 1e-3
    generator_hidden: tuple[int, ...] = (64, 64)

    def task_scale(self, n: int) -> float:
        """The fraction of each task level in force at update n (0 during the warm-up)."""
        if n < self.task_start:
            return 0.0
        if self.task_ramp <= 0:
            return 1.0
        return min(1.0, (n - self.task_start + 1) / self.task_ramp)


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
        scale = cfg.task_scale(self.n_updates)
        self.n_updates += 1
        if scale == 0.0:  # the warm-up: a DDPG actor step
            actor_loss = -self.critic(s, self.actor(s)).mean()
            optimizer_step(self.actor_opt, actor_loss, self.actor.body.parameters(), cfg.grad_clip)
            self.update_targets()
            return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "generator_loss": 0.0,
                    "task_scale": 0.0}  # fmt: skip
        tasks = [scale * e for e in cfg.tasks]

        # generator: make the attacked action bad according to the critic
        gen_loss = torch.stack([self.critic(s, self.actor(s + self.generator(s, e))).mean() for e in tasks]).mean()
        optimizer_step(self.generator_opt, gen_loss, self.generator.net.parameters(), cfg.grad_clip)

        # first-order MAML over the tasks: inner step on one half, meta-gradient on the other
        half = s.shape[0] // 2
        inner, outer = s[:half], s[half:]
        names = [n for n, _ in self.actor.named_parameters()]
        params = dict(self.actor.named_parameters())
        meta_grads = [torch.zeros_like(p) for p in params.values()]
        meta_loss = 0.0
        for eps in tasks:
            g_in = torch.autograd.grad(self._task_loss(params, inner, eps), list(params.values()))
            adapted = {
                n: (p - cfg.inner_lr * g).detach().requires_grad_(True)
                for (n, p), g in zip(params.items(), g_in, strict=True)
            }
            loss_out = self._task_loss(adapted, outer, eps)
            g_out = torch.autograd.grad(loss_out, [adapted[n] for n in names])
            for acc, g in zip(meta_grads, g_out, strict=True):
                acc.add_(g / len(tasks))
            meta_loss += loss_out.item() / len(tasks)
        self.actor_opt.zero_grad(set_to_none=True)
        for p, g in zip(params.values(), meta_grads, strict=True):
            p.grad = g
        torch.nn.utils.clip_grad_norm_(self.actor.body.parameters(), cfg.grad_clip)
        self.actor_opt.step()

        self.update_targets()
        return {"critic_loss": critic_loss.item(), "actor_loss": meta_loss, "generator_loss": gen_loss.item(),
                "task_scale": scale}  # fmt: skip
