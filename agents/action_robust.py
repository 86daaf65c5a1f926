"""Action-robust RL (Tessler et al. 2019; paper Section III and Appendix B).

Agent μ and adversary μ̄ share one critic Q. With mixing α:

NR-MDP (noisy robust): executed a = (1-α) μ(s) + α μ̄(s)
    y   = r + γ(1-d) Q'(s', (1-α) μ'(s') + α μ̄'(s'))
    L_μ = -mean Q(s, (1-α) μ(s) + α sg[μ̄(s)]),   L_μ̄ = +mean Q(s, (1-α) sg[μ(s)] + α μ̄(s))
PR-MDP (probabilistic robust): executed a = μ̄(s) with probability α, else μ(s)
    y   = r + γ(1-d) [(1-α) Q'(s', μ'(s')) + α Q'(s', μ̄'(s'))]
    L_μ = -(1-α) mean Q(s, μ(s)),                L_μ̄ = +α mean Q(s, μ̄(s))
MNE (mixed Nash, paper eq. B.4-B.12): the NR-MDP losses, every network stepped by
    preconditioned SGLD, and the agent/adversary parameters averaged twice with β:
    θ̄ ← (1-β) θ̄ + β θ^{k+1},   θ ← (1-β) θ + β θ̄    (eq. B.11-B.12).

Q is always evaluated at the policies' actions at the SAME state, Q(s, μ(s)), as the equations
say (a public implementation evaluates Q(s, ·) at the actions taken at s').
With α = 0 the NR form is DDPG update for update (tested).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .ddpg import DDPGConfig, optimizer_step, soft_update
from .networks import Actor, Critic, Normalizer
from .sgld import PreconditionedSGLD

VARIANTS = ("nr", "pr", "mne")


@dataclass
class ARConfig(DDPGConfig):
    alpha: float = 0.1
    variant: str = "nr"
    sgld_psi: float = 1e-2  # ψ of eq. B.4 (mne only)
    sgld_rho: float = 0.99
    average_beta: float = 0.5  # β of eq. B.11-B.12 (mne only)

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1], got {self.alpha}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")


class ActionRobust:
    """Action-robust learner; `act` returns the EXECUTED action (the mixture) while training."""

    algorithm = "ar"

    def __init__(self, obs_dim: int, act_dim: int, cfg: ARConfig, generator: torch.Generator) -> None:
        self.cfg = cfg
        self.gen = generator
        self.normalizer = Normalizer(obs_dim)
        # created in DDPG's order (actor, critic) so that α = 0 starts from DDPG's weights
        self.actor = Actor(obs_dim, act_dim, cfg.hidden, self.normalizer)
        self.critic = Critic(obs_dim, act_dim, cfg.hidden, self.normalizer)
        self.adversary = Actor(obs_dim, act_dim, cfg.hidden, self.normalizer)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        self.adversary_target = copy.deepcopy(self.adversary)
        if cfg.variant == "mne":

            def make(params, lr):
                return PreconditionedSGLD(params, base=torch.optim.Adam, psi=cfg.sgld_psi, rho=cfg.sgld_rho,
                                          generator=generator, lr=lr)  # fmt: skip

            self.actor_avg = copy.deepcopy(self.actor.body)
            self.adversary_avg = copy.deepcopy(self.adversary.body)
        else:

            def make(params, lr):
                return torch.optim.Adam(params, lr=lr)

        self.actor_opt = make(self.actor.body.parameters(), cfg.actor_lr)
        self.critic_opt = make(self.critic.body.parameters(), cfg.critic_lr)
        self.adversary_opt = make(self.adversary.body.parameters(), cfg.actor_lr)

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor, "critic": self.critic, "adversary": self.adversary}

    def state_modules(self) -> dict[str, torch.nn.Module]:
        mods = {
            **self.policy_modules(),
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
            "adversary_target": self.adversary_target,
        }
        if self.cfg.variant == "mne":
            mods.update(actor_avg=self.actor_avg, adversary_avg=self.adversary_avg)
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt, "adversary": self.adversary_opt}

    def mixture(self, agent: torch.Tensor, adv: torch.Tensor) -> torch.Tensor:
        return (1.0 - self.cfg.alpha) * agent + self.cfg.alpha * adv

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        s = torch.as_tensor(obs, dtype=torch.float32)
        a, b = self.actor(s), self.adversary(s)
        if explore and self.cfg.exploration_noise > 0:
            a = (a + self.cfg.exploration_noise * torch.randn(a.shape, generator=self.gen)).clamp(-1, 1)
            b = (b + self.cfg.exploration_noise * torch.randn(b.shape, generator=self.gen)).clamp(-1, 1)
        if self.cfg.variant == "pr":
            pick = torch.rand(a.shape[0], 1, generator=self.gen) < self.cfg.alpha
            out = torch.where(pick, b, a)
        else:
            out = self.mixture(a, b)
        return out.clamp(-1.0, 1.0).numpy().astype(np.float64)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        s, a, r, s2, d = batch["obs"], batch["act"], batch["rew"], batch["next_obs"], batch["done"]
        cfg, alpha = self.cfg, self.cfg.alpha
        with torch.no_grad():
            if cfg.variant == "pr":
                q_next = (1 - alpha) * self.critic_target(s2, self.actor_target(s2)) + alpha * self.critic_target(
                    s2, self.adversary_target(s2)
                )
            else:
                q_next = self.critic_target(s2, self.mixture(self.actor_target(s2), self.adversary_target(s2)))
            y = r + cfg.gamma * (1.0 - d) * q_next
        critic_loss = F.mse_loss(self.critic(s, a), y)
        self.critic_step(critic_loss, cfg.grad_clip)
        actor_loss, adv_loss = self.player_steps(s, cfg.grad_clip)
        self.target_step()
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "adversary_loss": adv_loss.item()}

    # the three parts of an update, shared with CurAd (which brings its own critic loss)
    def critic_step(self, loss: torch.Tensor, clip: float) -> None:
        """One optimizer step of the critic on `loss` (gradient norm clipped at `clip`; 0: none)."""
        optimizer_step(self.critic_opt, loss, self.critic.body.parameters(), clip)

    def player_steps(self, s: torch.Tensor, clip: float, rounds: bool = False, critic: torch.nn.Module | None = None,
                     at: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        """The agent's step, then the adversary's, on the critic at observations s (B, obs_dim), by
        the variant's losses (nr/mne: the mixture, eq. B.8-B.10; pr: each player alone), then the
        MNE averaging: per step both B.11 and θ ← (1-β)θ^{k+1} + βθ̄ (the action-robust trainer),
        or with rounds=True B.11 only, B.12 left to `round_end` (Algorithm 3's update rounds).
        `critic`: the Q the players ascend/descend (default: the learner's own). `at` (B, 3): eq.
        B.8 as written, ∇_a Q(Φ, a) at these (the minibatch's) actions instead of at the players'
        current ones: the losses ∓ π(Φ)·∇_a Q(Φ, a)|_{a=at}, whose gradients are B.8's exactly.
        Returns (agent loss, adversary loss)."""
        cfg, alpha = self.cfg, self.cfg.alpha
        Q = self.critic if critic is None else critic
        if at is not None:
            a = at.detach().clone().requires_grad_(True)
            g = torch.autograd.grad(Q(s, a).sum(), a)[0].detach()
            actor_loss = -(1 - alpha) * (self.actor(s) * g).sum(-1).mean()
            optimizer_step(self.actor_opt, actor_loss, self.actor.body.parameters(), clip)
            adv_loss = alpha * (self.adversary(s) * g).sum(-1).mean()
            optimizer_step(self.adversary_opt, adv_loss, self.adversary.body.parameters(), clip)
            self._average_players(rounds)
            return actor_loss, adv_loss
        if cfg.variant == "pr":
            actor_loss = -(1 - alpha) * Q(s, self.actor(s)).mean()
        else:
            actor_loss = -Q(s, self.mixture(self.actor(s), self.adversary(s).detach())).mean()
        optimizer_step(self.actor_opt, actor_loss, self.actor.body.parameters(), clip)

        if cfg.variant == "pr":
            adv_loss = alpha * Q(s, self.adversary(s)).mean()
        else:
            adv_loss = Q(s, self.mixture(self.actor(s).detach(), self.adversary(s))).mean()
        optimizer_step(self.adversary_opt, adv_loss, self.adversary.body.parameters(), clip)

        self._average_players(rounds)
        return actor_loss, adv_loss

    def _average_players(self, rounds: bool) -> None:
        """MNE only: B.11 per step with B.12 left to `round_end` (rounds), or both per step."""
        if self.cfg.variant != "mne":
            return
        for live, avg in ((self.actor.body, self.actor_avg), (self.adversary.body, self.adversary_avg)):
            if rounds:
                self._inner_average(live, avg)
            else:
                self._average(live, avg)

    def round_start(self) -> None:
        """Algorithm 3, an update round's start: keep θ_t and ω_t (B.12 steps from them)."""
        self._round = {k: [p.detach().clone() for p in getattr(self, k).body.parameters()] for k in ("actor", "adversary")}

    @torch.no_grad()
    def round_end(self) -> None:
        """eq. B.12 at an update round's end: θ_{t+1} = (1-β) θ_t + β θ̄_t (and ω alike). MNE only;
        other variants keep the round's last iterate."""
        if self.cfg.variant != "mne":
            return
        beta = self.cfg.average_beta
        for k, avg in (("actor", self.actor_avg), ("adversary", self.adversary_avg)):
            for p, p0, q in zip(getattr(self, k).body.parameters(), self._round[k], avg.parameters(), strict=True):
                p.copy_(p0.lerp(q, beta))

    @torch.no_grad()
    def _inner_average(self, live: torch.nn.Module, avg: torch.nn.Module) -> None:
        """eq. B.11: θ̄ ← (1-β) θ̄ + β θ^{k+1}."""
        for p, q in zip(live.parameters(), avg.parameters(), strict=True):
            q.lerp_(p, self.cfg.average_beta)

    def target_step(self) -> None:
        """Polyak averaging of the three target networks."""
        soft_update(self.actor_target, self.actor, self.cfg.tau)
        soft_update(self.critic_target, self.critic, self.cfg.tau)
        soft_update(self.adversary_target, self.adversary, self.cfg.tau)

    @torch.no_grad()
    def _average(self, live: torch.nn.Module, avg: torch.nn.Module) -> None:
        """eq. B.11-B.12: θ̄ ← (1-β)θ̄ + βθ^{k+1}; θ ← (1-β)θ + βθ̄."""
        beta = self.cfg.average_beta
        for p, q in zip(live.parameters(), avg.parameters(), strict=True):
            q.lerp_(p, beta)
            p.lerp_(q, beta)
