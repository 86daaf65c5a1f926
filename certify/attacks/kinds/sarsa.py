"""PGD against a Robust-Sarsa Q^π learned from the victim's rollouts (agents.robust_sarsa): the
critic attack without access to the victim's critic; trained per (victim weights, budget)."""

from __future__ import annotations

from certify.attacks.kind import register

from .observation import LearnedPerturbationKind


@register
class Sarsa(LearnedPerturbationKind):
    name = "sarsa"
    doc = "PGD on a Robust-Sarsa Q^π learned from the victim's rollouts"
    learns_q = True
    suite_default = False
    cache_prefix = "robust_sarsa-"
    description = "Robust Sarsa's Q^π"
    agent_module, config_name, attack_name = "agents.robust_sarsa", "RobustSarsaConfig", "SarsaPGD"
    # seed 0 by default: the docs/FOREIGN.md figures were measured so (its rows 0..15 overlap the
    # evaluation episodes' seeds)
    foreign_config = {"envs": 16, "rollout_steps": 1000, "updates": 10000}
