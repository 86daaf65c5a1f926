"""How far an adapted critic has moved from its source's where the actor reads it (CurAd's stage
log: the evidence for the curriculum's collapse, docs/TRAINING.md)."""

from __future__ import annotations

import torch


def critic_drift(actor: torch.nn.Module, critic: torch.nn.Module, source_critic: torch.nn.Module,
                 obs: torch.Tensor) -> dict:  # fmt: skip
    """At states `obs` (N, d) and the actor's actions: the mean cosine between the two critics'
    action gradients ∇_a Q(s, μ(s)) (the direction the actor is pushed), the fraction of states
    where it is negative, and the mean value shift Q_adapted - Q_source. Cost: two backward passes."""
    with torch.no_grad():
        a = actor(obs)
    a = a.clone().requires_grad_(True)
    (g_ad,) = torch.autograd.grad(critic(obs, a).sum(), a)
    a2 = a.detach().clone().requires_grad_(True)
    (g_src,) = torch.autograd.grad(source_critic(obs, a2).sum(), a2)
    cos = torch.nn.functional.cosine_similarity(g_ad, g_src, dim=1, eps=1e-12)
    with torch.no_grad():
        shift = critic(obs, a.detach()) - source_critic(obs, a.detach())
    return {"action_grad_cos_mean": float(cos.mean()), "action_grad_opposed_frac": float((cos < 0).float().mean()),
            "q_shift_mean": float(shift.mean())}  # fmt: skip
