"""The observation attacks that run against the victim's own networks (ℓ∞ ball of radius ε·σ_victim
around the observation, agents.obs_attacks): random noise (the floor), MAD (PGD maximizing the
action change, Zhang et al. 2020) and critic PGD (minimizing the victim's own Q(s, π(s + δ)))."""

from __future__ import annotations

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
