"""One DDPG update (Lillicrap et al. 2016) on a sampled batch: the critic towards the target
networks' Bellman target, the actor up the critic, Polyak averaging of both targets. Shared by
the learned attacks (agents/learned_adversary.py, agents/learned_spoofer.py), whose agents are
plain DDPG; the victims' own trainers (agents/ddpg.py, agents/action_robust.py) carry their
clipping and robust losses."""

from __future__ import annotations

import torch


def ddpg_update(actor, critic, actor_t, critic_t, opt_a, opt_c, batch: tuple, gamma: float, tau: float) -> None:
    """batch = (s, a, r, s2, done) tensors; networks with `.body` (their normalizers are fixed)."""
    s, a, r, s2, done = batch
    with torch.no_grad():
        y = r + gamma * (1.0 - done) * critic_t(s2, actor_t(s2))
    loss_c = torch.mean((critic(s, a) - y) ** 2)
    opt_c.zero_grad()
    loss_c.backward()
    opt_c.step()
    loss_a = -critic(s, actor(s)).mean()
    opt_a.zero_grad()
    loss_a.backward()
    opt_a.step()
    with torch.no_grad():
        for net, tgt in ((actor, actor_t), (critic, critic_t)):
            for p, tp in zip(net.body.parameters(), tgt.body.parameters(), strict=True):
                tp.mul_(1 - tau).add_(tau * p)
