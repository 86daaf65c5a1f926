"""Verifiable DDPG: DDPG whose actor loss also pays for the width of the bound `certify verify`
needs on it, the actor's action over a box of perceived positions.

    L_μ = -mean Q(s, μ(s)) + κ · mean_s Σ_j (u_j(s) - l_j(s))²
where [l, u] are CROWN-IBP bounds (auto_LiRPA, through `common.lirpa_compat`) on μ over every
observation the state's perceived position P̃ can give when it moves within the ℓ∞ box of radius
r (raw position units): obs(P̃ + d) = obs - (d, d, 0) for obs = (goal - P̃, c - P̃, v), ||d||∞ <= r.
The map d -> obs - S·d is the bounded network's first layer, so the correlation the verifier keeps
(certify/reach/actor_bounds.py: goal - P̃ and c - P̃ move together) is kept here too; a box on the
observation's nine entries would pay for widths the verifier never sees.

Why the width and not SA-DDPG's deviation max(u - μ, μ - l): the verifier's tube grows by the
action's whole range over the box, whichever side of μ(s) it lies. The radius is the tube's, not
the threat's: the start box and β make the first box (0.05 + 0.05 at the paper's threat), and the
tube widens through the encounter, so the default r covers a few times that. The bound is computed
on a sub-batch every `reg_every` updates, κ ramped in after a DDPG warm-up (as SAConfig does).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .ddpg import DDPG, DDPGConfig, optimizer_step, ramped

# obs = (goal - P̃, c - P̃, v): a move d of the perceived position moves the first six entries by -d
POSITION_MAP = torch.cat([-torch.eye(3), -torch.eye(3), torch.zeros(3, 3)], dim=0)  # (9, 3)


@dataclass
class VerifiableConfig(DDPGConfig):
    tube_radius: float = 0.3  # r: ℓ∞ radius of the perceived-position box, raw position units
    kappa: float = 1.0
    reg_every: int = 2
    reg_batch: int = 64
    kappa_start: int = 2_000  # plain DDPG updates before the penalty
    kappa_ramp: int = 8_000  # κ_n = kappa·min(1, (n - kappa_start + 1) / kappa_ramp)
    radius_ramp: int = 8_000  # r_n ramps in over the same updates' first radius_ramp
    bound_method: str = "CROWN-IBP"

    def kappa_at(self, n: int) -> float:
        return ramped(self.kappa, n, self.kappa_start, self.kappa_ramp)

    def radius_at(self, n: int) -> float:
        return ramped(self.tube_radius, max(n, self.kappa_start), self.kappa_start, self.radius_ramp)


class _PositionPerturbed(torch.nn.Module):
    """(obs (9), d (3)) -> μ(obs - S·d): the actor on the observation of the moved position.

    The first layer is the map and the actor's normaliser folded together, refreshed from the
    running statistics before each bound (`refresh`; auto_LiRPA bounds a buffer node only as a
    perturbed input, so the normaliser cannot stay a module of its own); the body is the actor's
    own (shared, not copied), so the bounds' gradients reach its parameters."""

    def __init__(self, normalizer: torch.nn.Module, body: torch.nn.Module) -> None:
        super().__init__()
        self.normalizer, self.body = normalizer, body
        self.fold = torch.nn.Linear(12, 9)
        self.refresh()

    def refresh(self) -> None:
        std, mean = self.normalizer.std.detach(), self.normalizer.mean.detach()
        with torch.no_grad():  # in place: the bounded module holds these very tensors
            self.fold.weight.copy_(torch.cat([torch.eye(9), POSITION_MAP], dim=1) / std[:, None])
            self.fold.bias.copy_(-mean / std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(self.fold(x))


class VerifiableDDPG(DDPG):
    algorithm = "verifiable"

    def __init__(self, obs_dim: int, act_dim: int, cfg: VerifiableConfig, generator: torch.Generator) -> None:
        super().__init__(obs_dim, act_dim, cfg, generator)
        if obs_dim != 9:
            raise ValueError(f"verifiable training expects the one-obstacle observation (9 entries), got {obs_dim}")
        from common.lirpa_compat import lirpa  # the one way in to auto_LiRPA

        self._al = lirpa()
        self._net = _PositionPerturbed(self.actor.normalizer, self.actor.body)
        self._last_reg = 0.0
        with torch.random.fork_rng():
            self._bounded = self._al.BoundedModule(self._net, torch.zeros(1, 12), verbose=False)

    def action_bounds(self, obs: torch.Tensor, radius: float) -> tuple[torch.Tensor, torch.Tensor]:
        """CROWN-IBP bounds (B, 3) of μ over the perceived positions P̃ ± radius of each row of obs (B, 9)."""
        self._net.refresh()
        B = obs.shape[0]
        zero = torch.zeros(B, 3, dtype=obs.dtype)
        x = torch.cat([obs, zero], dim=1)
        r = torch.full((B, 3), float(radius), dtype=obs.dtype)
        lo, hi = torch.cat([obs, -r], dim=1), torch.cat([obs, r], dim=1)
        ptb = self._al.PerturbationLpNorm(norm=float("inf"), x_L=lo, x_U=hi)
        lb, ub = self._bounded.compute_bounds(x=(self._al.BoundedTensor(x, ptb),), method=self.cfg.bound_method)
        return lb, ub

    def width_penalty(self, obs: torch.Tensor, radius: float) -> torch.Tensor:
        """Σ_j (u_j - l_j)² per row: the squared ℓ2 width of the action's bound (differentiable)."""
        lb, ub = self.action_bounds(obs, radius)
        return ((ub - lb) ** 2).sum(dim=1)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        critic_loss = self.critic_step(batch)
        s = batch["obs"]
        actor_loss = -self.critic(s, self.actor(s)).mean()
        kappa = cfg.kappa_at(self.n_updates)
        if self.n_updates % cfg.reg_every == 0 and kappa > 0:
            reg = self.width_penalty(s[: cfg.reg_batch], cfg.radius_at(self.n_updates)).mean()
            actor_loss = actor_loss + kappa * reg
            self._last_reg = reg.item()
        optimizer_step(self.actor_opt, actor_loss, self.actor.body.parameters(), cfg.grad_clip)
        self._net.fold.zero_grad(set_to_none=True)  # the fold is refreshed, never trained
        self.n_updates += 1

        self.update_targets()
        # the latest penalty computed (every reg_every updates), so that a log of any update shows it
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "width_reg": self._last_reg}
