"""Temporal-difference errors (paper Algorithm 2) of a policy's critic on a batch of transitions.

    δ = r + γ (1 - d) Q_next(Φ', μ_next(Φ')) - Q(Φ, a)
Signed by default; `squared=True` gives the paper's σ²-normalized form (δ²/σ², σ² the variance
of the signed errors unless given). Q_next, μ_next are the target networks when the caller has
them (training), else the online ones (a checkpoint keeps only those): reports say which.
For action-robust policies μ_next is the mixture (1-α) μ + α μ̄ (Algorithm 2).
"""

from __future__ import annotations

import copy

import torch


def mixture_actor(actor: torch.nn.Module, adversary: torch.nn.Module | None, alpha: float | None):
    """Φ ↦ (1-α) μ(Φ) + α μ̄(Φ), or μ alone without an adversary."""
    if adversary is None or not alpha:
        return actor

    def act(obs: torch.Tensor) -> torch.Tensor:
        return (1.0 - alpha) * actor(obs) + alpha * adversary(obs)

    return act


def td_errors(
    critic: torch.nn.Module,
    next_critic: torch.nn.Module,
    next_actor,
    batch: dict[str, torch.Tensor],
    gamma: float,
    squared: bool = False,
    sigma2: float | None = None,
) -> torch.Tensor:
    """TD errors (N,) of transitions batch = {obs, act, rew, next_obs, done} (tensors, leading N)."""
    with torch.no_grad():
        s2 = batch["next_obs"]
        y = batch["rew"] + gamma * (1.0 - batch["done"]) * next_critic(s2, next_actor(s2))
    delta = y - critic(batch["obs"], batch["act"])
    if not squared:
        return delta
    var = delta.detach().var() if sigma2 is None else torch.as_tensor(sigma2)
    return delta**2 / var.clamp_min(1e-12)


class Expert:
    """The stage's expert: frozen copies of the networks that define its TD errors (Algorithm 3's
    "sample the TD error from the expert"): the stage-start critic, its target and the target
    mixture policy (1-α)μ + αμ̄."""

    NAMES = ("critic", "critic_target", "actor_target", "adversary_target")

    def __init__(self, learner, alpha: float, gamma: float) -> None:
        self.nets = {k: copy.deepcopy(getattr(learner, k)) for k in self.NAMES}
        self.alpha, self.gamma = alpha, gamma

    def td(self, batch: dict[str, torch.Tensor], squared: bool = False) -> torch.Tensor:
        """The expert's TD errors on `batch` (no gradient; squared: Algorithm 2's δ²/σ²)."""
        n = self.nets
        with torch.no_grad():
            return td_errors(n["critic"], n["critic_target"], mixture_actor(n["actor_target"], n["adversary_target"],
                                                                             self.alpha), batch, self.gamma, squared)  # fmt: skip
