"""A fixed GNSS bias of norm β = budget in a random direction per episode (the paper's fixed
spoofing, envs.spoofing.FixedBiasAttack); `:onset=K` switches it on at step K (the monitor's
late-onset attack)."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register


@register
class Fixed(ThreatKind):
    name = "fixed"
    doc = "a bias of norm β, random direction per episode"
    params = ("onset",)
    whole_params = ("onset",)
    suite_default = True

    def wrapper(self, threat, seed, ctx):
        from envs.spoofing import fixed_spoofing

        onset = int(threat.param("onset") or 0)
        return lambda env: fixed_spoofing(env, magnitude=threat.budget, onset=onset)

    def single_env(self, threat, env):
        return self.wrapper(threat, 0, None)(env)

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        # ||b||_2 <= β inside the box ||b||_∞ <= β; one constant bias (rate 0), from step 0 or late
        return VerifyThreat(threat.budget, 0.0, late_onset=bool(threat.param("onset")))
