"""The learned optimal observation adversary (agents.learned_adversary: a DDPG agent whose action
is the perturbation, on the adversary's MDP with reward -r); trained per (victim weights, budget)."""

from __future__ import annotations

from dataclasses import replace

from certify.attacks.kind import register

from .observation import VictimPerturbation

# a foreign (Gymnasium) task's training: the UAV config scaled to its episode length
FOREIGN_ENVS, FOREIGN_STEPS, FOREIGN_WARMUP, FOREIGN_BUFFER = 16, 10000, 200, 200_000


@register
class Adversary(VictimPerturbation):
    name = "adversary"
    doc = "the learned optimal adversary (DDPG on the adversary's MDP)"
    learned = True
    suite_default = False
    cache_prefix = "adversary-"
    description = "the learned adversary"

    def perturbation(self, threat, learned=None):
        from agents.learned_adversary import LearnedPerturbation

        if learned is None:
            raise ValueError(f"the {threat.spec()} threat needs its learned model (certify attack trains and caches it)")
        return LearnedPerturbation(threat.budget, learned)

    def train_cached(self, policy_path, budget, folder, density, faithful, progress):
        from agents import learned_adversary as la

        return la.cached(policy_path, budget, folder, la.AdversaryConfig(density=density, faithful=faithful), progress)

    def load_learned(self, side, victim):
        from pathlib import Path

        from agents.learned_adversary import load

        return load(Path(side), victim)

    def train_foreign(self, policy, make_env, budget, seed, progress):
        from agents import learned_adversary as la

        cfg = la.AdversaryConfig(envs=FOREIGN_ENVS, steps=FOREIGN_STEPS, warmup=FOREIGN_WARMUP, buffer=FOREIGN_BUFFER)
        return la.train(policy, make_env, budget, replace(cfg, seed=seed), progress)
