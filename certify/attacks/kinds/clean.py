"""No attack (`clean`), and the receiver's noise alone (`noise`: the monitor's false-alarm condition)."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register

RECEIVER_SIGMA = 0.05  # envs.spoofing.ReceiverNoise's default: the dynamic attack's receiver noise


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


@register
class Noise(ThreatKind):
    name = "noise"
    doc = f"the receiver's Gaussian noise alone (σ = {RECEIVER_SIGMA:g} per coordinate), no attacker"
    takes_budget = False
    attack = False
    condition_only = True

    def counts_within(self, threat, budget):
        return True  # no attacker: nothing spent

    def wrapper(self, threat, seed, ctx):
        from envs.spoofing import ReceiverNoise, VectorSpoofingWrapper

        return lambda env: VectorSpoofingWrapper(env, ReceiverNoise(sigma_rec=RECEIVER_SIGMA))

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(0.0, 0.0, noise_sigma=RECEIVER_SIGMA)
