"""PGD against a Robust-Sarsa Q^π learned from the victim's rollouts (agents.robust_sarsa): the
critic attack without access to the victim's critic; trained per (victim weights, budget)."""

from __future__ import annotations

from dataclasses import replace

from certify.attacks.kind import register

from .observation import VictimPerturbation

# a foreign (Gymnasium) task's training: the UAV config scaled to its episode length; seed 0 (the
# docs/FOREIGN.md figures were measured so: its rows 0..15 overlap the evaluation episodes' seeds)
FOREIGN_ENVS, FOREIGN_ROLLOUT_STEPS, FOREIGN_UPDATES = 16, 1000, 10000


@register
class Sarsa(VictimPerturbation):
    name = "sarsa"
    doc = "PGD on a Robust-Sarsa Q^π learned from the victim's rollouts"
    learned = True
    learns_q = True
    suite_default = False
    cache_prefix = "robust_sarsa-"
    description = "Robust Sarsa's Q^π"

    def perturbation(self, threat, learned=None):
        from agents.robust_sarsa import SarsaPGD

        if learned is None:
            raise ValueError(f"the {threat.spec()} threat needs its learned model (certify attack trains and caches it)")
        return SarsaPGD(threat.budget, learned)

    def train_cached(self, policy_path, budget, folder, density, faithful, progress):
        from agents import robust_sarsa as rs

        return rs.cached(policy_path, budget, folder, rs.RobustSarsaConfig(density=density, faithful=faithful), progress)

    def load_learned(self, side, victim):
        from pathlib import Path

        from agents.robust_sarsa import load

        return load(Path(side), victim)

    def train_foreign(self, policy, make_env, budget, seed, progress):
        from agents import robust_sarsa as rs

        cfg = rs.RobustSarsaConfig(envs=FOREIGN_ENVS, rollout_steps=FOREIGN_ROLLOUT_STEPS, updates=FOREIGN_UPDATES)
        return rs.train(policy, make_env, budget, replace(cfg, seed=seed), progress)
