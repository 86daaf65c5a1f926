"""The paper's dynamic obstacle-luring attack (envs.spoofing.DynamicLuringAttack) with its own norm,
rate and acceleration caps and its receiver noise; it takes no budget."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register

# its caps (envs.spoofing.DynamicLuringAttack's defaults): ||b|| <= 8, ||ḃ|| <= 1.2 units/s,
# ||b̈|| <= 0.85 units/s², receiver noise σ 0.05
NORM_CAP, RATE_CAP, ACCEL_CAP, RECEIVER_SIGMA = 8.0, 1.2, 0.85, 0.05


@register
class Dynamic(ThreatKind):
    name = "dynamic"
    doc = f"the luring attack (norm ≤ {NORM_CAP:g}, rate ≤ {RATE_CAP:g}/s, accel ≤ {ACCEL_CAP:g}/s², receiver noise)"
    takes_budget = False
    suite_default = True

    def counts_within(self, threat, budget):
        # it counts from its norm cap up: its receiver noise is stated outside the attacker's budget
        # (Gaussian noise lies in no finite one)
        return NORM_CAP <= budget

    def wrapper(self, threat, seed, ctx):
        from envs.spoofing import dynamic_spoofing

        return dynamic_spoofing

    def single_env(self, threat, env):
        from envs.spoofing import DynamicSpoofing

        return DynamicSpoofing(env)

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(NORM_CAP, RATE_CAP * dt, noise_sigma=RECEIVER_SIGMA)
