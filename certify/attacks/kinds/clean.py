"""No attack (`clean`): the environment as configured, its receiver's noise included (EnvConfig.receiver_sigma)."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register


@register
class Clean(ThreatKind):
    name = "clean"
    doc = "no attack"
    space = "none"
    takes_budget = False
    attack = False
    clean = True

    def single_env(self, threat, env):
        return env

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(0.0, 0.0)
