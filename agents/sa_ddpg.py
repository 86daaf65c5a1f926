"""SA-DDPG (Zhang et al. 2020), the SA-MDP baseline: DDPG plus a smoothness regularizer on the
policy's worst-case deviation over the ε-ball of observations, bounded by convex relaxation.

    L_μ = -mean Q(s, μ(s)) + κ · mean_s Σ_j max(u_j - μ_j(s), μ_j(s) - l_j)²
where [l, u] are CROWN-IBP bounds (auto_LiRPA, through `common.lirpa_compat`) on μ over the ℓ∞
ball of radius ε in standardized units (ε·σ_Φ in raw units) around s: an upper bound on
max_{s' ∈ B(s, ε)} ||μ(s') - μ(s)||². The bound is computed on a sub-batch every `reg_every`
updates (its cost dominates), with ε ramped linearly over the first `eps_ramp` updates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .ddpg import DDPG, DDPGConfig, optimizer_step, ramped


@dataclass
class SAConfig(DDPGConfig):
    sa_eps: float = 2.0  # ball radius in standardized observation units
    # κ = 1 from the first update trained a constant controller (actions within 2% of the box over
    # the states it visits); the default ramps a smaller κ in after a DDPG warm-up
    kappa: float = 0.1
    reg_every: int = 4
    reg_batch: int = 64
    eps_ramp: int = 8_000
    # κ's schedule (Zhang et al. 2020 ramp the regulariser in): κ_n = kappa·min(1, n / kappa_ramp)
    # after kappa_start updates of plain DDPG (0, 0: a constant κ from the first update)
    kappa_start: int = 2_000
    kappa_ramp: int = 8_000
    bound_method: str = "CROWN-IBP"

    def kappa_at(self, n: int) -> float:
        return ramped(self.kappa, n, self.kappa_start, self.kappa_ramp)


class SADDPG(DDPG):
    algorithm = "sa"

    def __init__(self, obs_dim: int, act_dim: int, cfg: SAConfig, generator: torch.Generator) -> None:
        super().__init__(obs_dim, act_dim, cfg, generator)
        from common.lirpa_compat import lirpa  # the one way in to auto_LiRPA

        self._al = lirpa()
        # the bounded copy shares the actor's parameters: gradients of the bounds reach them
        self._bounded = self._al.BoundedModule(self.actor.body, torch.zeros(1, obs_dim), verbose=False)

    def deviation_bound(self, s: torch.Tensor, eps: float) -> torch.Tensor:
        """Upper bound on max over the ε-ball of ||μ(s') - μ(s)||², per state (differentiable)."""
        z = self.actor.normalizer(s)
        ptb = self._al.PerturbationLpNorm(norm=np.inf, eps=eps)
        lb, ub = self._bounded.compute_bounds(x=(self._al.BoundedTensor(z, ptb),), method=self.cfg.bound_method)
        mu = self.actor.body(z)
        return (torch.maximum(ub - mu, mu - lb) ** 2).sum(dim=1)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        critic_loss = self.critic_step(batch)
        s = batch["obs"]
        actor_loss = -self.critic(s, self.actor(s)).mean()
        reg = torch.zeros(())
        kappa = cfg.kappa_at(self.n_updates)
        if self.n_updates % cfg.reg_every == 0 and kappa > 0:
            n_eps = self.n_updates - cfg.kappa_start
            eps = cfg.sa_eps * min(1.0, (n_eps + 1) / max(cfg.eps_ramp, 1))
            reg = self.deviation_bound(s[: cfg.reg_batch], eps).mean()
            actor_loss = actor_loss + kappa * reg
        optimizer_step(self.actor_opt, actor_loss, self.actor.body.parameters(), cfg.grad_clip)
        self.n_updates += 1

        self.update_targets()
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "sa_reg": reg.item()}
