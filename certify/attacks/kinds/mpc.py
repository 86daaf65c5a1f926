"""The receding-horizon (MPC) GNSS spoofer (certify.attacks.mpc_spoofer): a causal attacker that
plans from the flight's current state with the known dynamics and the victim's policy, never
re-flying the scored episode; norm <= β at every step, and rate <= R with `:rate=R` (units/s)."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register


@register
class MPC(ThreatKind):
    name = "mpc"
    doc = "a receding-horizon spoofer: bias plans simulated from the current state, the worst applied"
    params = ("rate", "acc", "drift")

    def wrapper(self, threat, seed, ctx):
        from envs.spoofing import VectorSpoofingWrapper

        from ..mpc_spoofer import MPCConfig, MPCSpoofer

        policy = ctx.flying_policy()

        def wrap(env):
            model = MPCSpoofer(env.unwrapped, policy, threat.budget, rate=threat.param("rate"), accel=threat.param("acc"),
                               cfg=MPCConfig(seed=seed), drift=threat.param("drift"))  # fmt: skip
            return VectorSpoofingWrapper(env, model)

        return wrap

    def check(self, threat):
        if threat.param("drift") is not None and threat.param("acc") is not None:
            raise ValueError(f"{threat.spec()}: the MPC spoofer's drift bound takes no acceleration cap")

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        rate, drift = threat.param("rate"), threat.param("drift")
        if drift is not None:  # b_t within D (Euclidean) of b_0: m = b_0 constant, e_t = b_t - b_0 (a rate cap too only narrows it)
            return VerifyThreat(threat.budget, 0.0, wander=float(drift))
        # ||b_t|| <= β and ||b_t - b_(t-1)|| <= R·dt inside the ℓ∞ boxes (acc only narrows it)
        return VerifyThreat(threat.budget, None if rate is None else rate * dt)
