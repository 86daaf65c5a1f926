"""Critic PGD with momentum (MI-FGSM) and the best iterate kept, 48 restarts: the strongest
white-box attack on the victim's own Q-function here, at about three times the critic attack's cost."""

from __future__ import annotations

from certify.attacks.kind import register

from .observation import VictimPerturbation


@register
class Momentum(VictimPerturbation):
    name = "momentum"
    doc = "momentum PGD minimizing the victim's own Q(s, π(s + δ)), 48 restarts, the best iterate"
    needs_q = True
    suite_default = False  # about 3 CPU-s per 100-episode step batch: `certify attack` runs it, the report's suite does not

    def perturbation(self, threat, learned=None):
        from agents.obs_attacks import MomentumCriticPGD

        return MomentumCriticPGD(threat.budget)
