"""The paper's dynamic obstacle-luring attack (envs.spoofing.DynamicLuringAttack) with its own norm,
rate and acceleration caps; it takes no budget. The receiver's noise is the environment's, as under
every other condition (EnvConfig.receiver_sigma)."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register

# its caps (envs.spoofing.DynamicLuringAttack's defaults): ||b|| <= 8, ||ḃ|| <= 1.2 units/s,
# ||b̈|| <= 0.85 units/s²
NORM_CAP, RATE_CAP, ACCEL_CAP = 8.0, 1.2, 0.85


@register
class Dynamic(ThreatKind):
    name = "dynamic"
    doc = f"the luring attack (norm ≤ {NORM_CAP:g}, rate ≤ {RATE_CAP:g}/s, accel ≤ {ACCEL_CAP:g}/s²)"
    takes_budget = False
    suite_default = True

    def counts_within(self, threat, budget):
        # it counts from its norm cap up
        return NORM_CAP <= budget

    def wrapper(self, threat, seed, ctx):
        from envs.spoofing import dynamic_spoofing

        return dynamic_spoofing

    def single_env(self, threat, env):
        from envs.spoofing import DynamicSpoofing

        return DynamicSpoofing(env)

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(NORM_CAP, RATE_CAP * dt)
