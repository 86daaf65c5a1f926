"""The paper's PGD-ε on observations through the nominal DDPG's actor and critic (a transfer
attack: the victim's own networks are not used). `pgd:ε` is its name in the paper and the
certificate's conditions; both spellings run the same attack."""

from __future__ import annotations

from certify.attacks.kind import ThreatKind, register


@register
class Transfer(ThreatKind):
    name = "transfer"
    aliases = ("pgd",)
    doc = "the paper's PGD through the nominal DDPG (pgd:ε)"
    space = "observation"
    needs_nominal = True
    suite_default = True

    def wrapper(self, threat, seed, ctx):
        from agents.pgd import PGDObservations

        nominal = ctx.nominal
        if nominal is None:
            raise ValueError(f"the {threat.spec()} threat needs the nominal model (ThreatContext.nominal)")
        sigma = nominal.normalizer.std.numpy()
        return lambda env: PGDObservations(env, nominal.actor, nominal.critic, threat.budget, sigma, seed=seed)
