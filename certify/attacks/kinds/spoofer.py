"""The learned GNSS spoofer (agents.learned_spoofer): a DDPG agent commanding the bias rate under
the dynamic attack's rate and acceleration caps, norm ≤ budget; its applied offset is the bias
alone (the receiver's noise excluded by construction); trained per (victim weights, budget)."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register

from .dynamic import RATE_CAP


@register
class Spoofer(ThreatKind):
    name = "spoofer"
    doc = "the learned GNSS spoofer (DDPG on the bias rate, the dynamic attack's caps, norm ≤ β)"
    learned = True
    cache_prefix = "spoofer-"
    description = "the learned GNSS spoofer"

    def trains_at(self, budget):
        return budget > 0  # norm cap 0: no spoofer

    def wrapper(self, threat, seed, ctx):
        from agents.learned_spoofer import spoofing_wrapper

        if ctx.learned is None and threat.budget > 0:
            raise ValueError("the spoofer threat needs its learned model (certify attack trains and caches it)")
        return spoofing_wrapper(ctx.learned, threat.budget)

    def train_cached(self, policy_path, budget, folder, density, faithful, progress):
        from agents import learned_spoofer as lsp

        return lsp.cached(policy_path, budget, folder, lsp.SpooferConfig(density=density, faithful=faithful), progress)

    def load_learned(self, side, victim):
        from pathlib import Path

        from agents.learned_spoofer import load

        return load(Path(side), victim)

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(threat.budget, RATE_CAP * dt)
