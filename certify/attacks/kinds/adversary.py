"""The learned optimal observation adversary (agents.learned_adversary: a DDPG agent whose action
is the perturbation, on the adversary's MDP with reward -r); trained per (victim weights, budget)."""

from __future__ import annotations

from certify.attacks.kind import register

from .observation import LearnedPerturbationKind


@register
class Adversary(LearnedPerturbationKind):
    name = "adversary"
    doc = "the learned optimal adversary (DDPG on the adversary's MDP)"
    suite_default = False
    cache_prefix = "adversary-"
    description = "the learned adversary"
    agent_module, config_name, attack_name = "agents.learned_adversary", "AdversaryConfig", "LearnedPerturbation"
    foreign_config = {"envs": 16, "steps": 10000, "warmup": 200, "buffer": 200_000}
