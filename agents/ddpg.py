"""DDPG (Lillicrap et al. 2016; paper eq. 49-50) on the UAV deconfliction task.

Update on a batch (s, a, r, s', d), target networks Q', μ':
    y       = r + γ (1 - d) Q'(s', μ'(s'))
    L_Q     = mean (Q(s, a) - y)²
    L_μ     = -mean Q(s, μ(s))
    θ'      ← τ θ + (1 - τ) θ'      (both targets)
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .networks import Actor, Critic, Normalizer


@dataclass
class DDPGConfig:
    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    hidden: tuple[int, ...] = (128, 128)
    batch_size: int = 256
    exploration_noise: float = 0.2  # Gaussian σ on [-1, 1] actions while collecting
    grad_clip: float = 10.0


def soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters(), strict=True):
            t.lerp_(s, tau)
        for t, s in zip(target.buffers(), source.buffers(), strict=True):
            t.copy_(s)  # the normalizer statistics are not learned: keep them in step


def ramped(weight: float, n: int, start: int, ramp: int) -> float:
    """A regulariser's weight at update n: 0 before `start`, then ramped linearly to `weight` over
    `ramp` updates (ramp <= 0: `weight` from `start` on)."""
    if n < start:
        return 0.0
    if ramp <= 0:
        return weight
    return weight * min(1.0, (n - start + 1) / ramp)


def optimizer_step(opt: torch.optim.Optimizer, loss: torch.Tensor, params, clip: float) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip > 0:
        torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()


class DDPG:
    """DDPG learner. `act` maps raw observations (B, obs_dim) to actions (B, 3)."""

    algorithm = "ddpg"

    def __init__(self, obs_dim: int, act_dim: int, cfg: DDPGConfig, generator: torch.Generator) -> None:
        self.cfg = cfg
        self.gen = generator
        self.normalizer = Normalizer(obs_dim)
        self.actor = Actor(obs_dim, act_dim, cfg.hidden, self.normalizer)
        self.critic = Critic(obs_dim, act_dim, cfg.hidden, self.normalizer)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.body.parameters(), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.body.parameters(), lr=cfg.critic_lr)
        # updates done so far: learners whose loss follows a schedule (SA-DDPG's κ, the
        # meta-adversarial tasks' ε) read it, and the trainer restores it on --resume
        self.n_updates = 0

    # modules saved in the policy checkpoint, and everything else --resume needs
    def policy_modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor, "critic": self.critic}

    def state_modules(self) -> dict[str, torch.nn.Module]:
        return {**self.policy_modules(), "actor_target": self.actor_target, "critic_target": self.critic_target}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt}

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        a = self.actor(torch.as_tensor(obs, dtype=torch.float32))
        if explore and self.cfg.exploration_noise > 0:
            a = a + self.cfg.exploration_noise * torch.randn(a.shape, generator=self.gen)
        return a.clamp(-1.0, 1.0).numpy().astype(np.float64)

    def critic_step(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """One step on L_Q; returns the loss (the baselines built on DDPG share it)."""
        s, a, r, s2, d = batch["obs"], batch["act"], batch["rew"], batch["next_obs"], batch["done"]
        with torch.no_grad():
            y = r + self.cfg.gamma * (1.0 - d) * self.critic_target(s2, self.actor_target(s2))
        critic_loss = F.mse_loss(self.critic(s, a), y)
        optimizer_step(self.critic_opt, critic_loss, self.critic.body.parameters(), self.cfg.grad_clip)
        return critic_loss

    def update_targets(self) -> None:
        soft_update(self.actor_target, self.actor, self.cfg.tau)
        soft_update(self.critic_target, self.critic, self.cfg.tau)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        critic_loss = self.critic_step(batch)
        s = batch["obs"]
        actor_loss = -self.critic(s, self.actor(s)).mean()
        optimizer_step(self.actor_opt, actor_loss, self.actor.body.parameters(), self.cfg.grad_clip)
        self.update_targets()
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item()}
