"""The observation attacks that run against the victim's own networks (ℓ∞ ball of radius ε·σ_victim
around the observation, agents.obs_attacks): random noise (the floor), MAD (PGD maximizing the
action change, Zhang et al. 2020) and critic PGD (minimizing the victim's own Q(s, π(s + δ)))."""

from __future__ import annotations

from typing import ClassVar

from certify.attacks.kind import ThreatKind, register


class VictimPerturbation(ThreatKind):
    """An observation threat: the env wrapped by agents.obs_attacks.ObservationAttack with the
    kind's perturbation, against the victim's networks (ThreatContext.victim)."""

    space = "observation"
    suite_default = True

    def wrapper(self, threat, seed, ctx):
        from agents.obs_attacks import ObservationAttack

        if ctx.victim is None:
            raise ValueError(f"the {threat.spec()} threat needs the victim's networks (ThreatContext.victim)")
        attack = self.perturbation(threat, ctx.learned)
        return lambda env: ObservationAttack(env, attack, ctx.victim, seed=seed)


class LearnedPerturbationKind(VictimPerturbation):
    """An observation threat whose perturbation runs a model learned for the victim (Robust Sarsa's
    Q^π, the learned adversary): one agent module holds its config, training, cache and attack."""

    learned = True
    agent_module: ClassVar[str]  # e.g. "agents.robust_sarsa": cached(), load(), train(), the config and the attack
    config_name: ClassVar[str]  # the module's training config class
    attack_name: ClassVar[str]  # the module's perturbation class, (budget, model)
    foreign_config: ClassVar[dict]  # a Gymnasium task's training: the UAV config scaled to its episode length

    def _agent(self):
        import importlib

        return importlib.import_module(self.agent_module)

    def perturbation(self, threat, learned=None):
        if learned is None:
            raise ValueError(f"the {threat.spec()} threat needs its learned model (certify attack trains and caches it)")
        return getattr(self._agent(), self.attack_name)(threat.budget, learned)

    def train_cached(self, policy_path, budget, folder, density, faithful, progress):
        m = self._agent()
        return m.cached(policy_path, budget, folder, getattr(m, self.config_name)(density=density, faithful=faithful),
                        progress)  # fmt: skip

    def load_learned(self, side, victim):
        from pathlib import Path

        return self._agent().load(Path(side), victim)

    def train_foreign(self, policy, make_env, budget, seed, progress):
        m = self._agent()
        return m.train(policy, make_env, budget, getattr(m, self.config_name)(**self.foreign_config, seed=seed), progress)


@register
class Random(VictimPerturbation):
    name = "random"
    doc = "uniform noise in the ball (the floor)"

    def perturbation(self, threat, learned=None):
        from agents.obs_attacks import RandomNoise

        return RandomNoise(threat.budget)


@register
class MaximalActionDifference(VictimPerturbation):
    name = "mad"
    doc = "PGD maximizing the action change (MAD)"

    def perturbation(self, threat, learned=None):
        from agents.obs_attacks import MaximalActionDifference

        return MaximalActionDifference(threat.budget)


@register
class Critic(VictimPerturbation):
    name = "critic"
    doc = "PGD minimizing the victim's own Q(s, π(s + δ))"
    needs_q = True

    def perturbation(self, threat, learned=None):
        from agents.obs_attacks import CriticPGD

        return CriticPGD(threat.budget)
