"""Lipschitz brackets of critic and actor on the box of every observation seen (an empirical lower
bound, LipSDP and the product of norms), the reward's and the transition's constants, and
auto_LiRPA's local output bounds over the PGD-1 ball around reference states."""

from __future__ import annotations

from certify.report.section import Section, register
from certify.spread_text import fmt


@register
class Lipschitz(Section):
    name = "lipschitz"
    order = 20
    render_order = 50

    def tasks(self, plan):
        return 2  # critic, actor

    def compute(self, run, got):
        from certify.report import stages
        from certify.stats.return_support import reward_piecewise_slope

        lips = stages.lipschitz(run, got["episodes"]["episodes"])
        return {
            "lipschitz": lips,
            "lipschitz_reward": {"piecewise_slope": reward_piecewise_slope(run.env_cfg), "global": "inf",
                                 "note": "the reward is discontinuous (goal bonus, threat band, obstacle surface)"},
            "lipschitz_transition_L_T": {"value": None, "note": "Lemma 3's L_T compares a multivariate W1 of transition "
                                         "laws with a 1-D W1 of TD laws; not estimable as defined. The proof of Theorem 2 "
                                         "uses L_T = 1."},
        }  # fmt: skip

    def fields(self, value):
        lips = {n: {k: {"value": b.value, "kind": b.kind, "method": b.method, "detail": b.detail} for k, b in d.items()}
                for n, d in value["lipschitz"].items()}  # fmt: skip
        return {**value, "lipschitz": lips}

    def render(self, d, r):
        d.heading(2, "Lipschitz constants (ℓ2, in the state)")
        d.table(["network", "bound", "value", "kind", "method"],
                [[net, k, fmt(b["value"]), b["kind"], b["method"]] for net, dd in r["lipschitz"].items()
                 for k, b in dd.items()])  # fmt: skip
        lr = r["lipschitz_reward"]
        from certify.report.doc import Bold

        d.bullet("L_r: global ", Bold("inf"), f" ({lr['note']}); largest slope of its continuous pieces "
                 f"{fmt(lr['piecewise_slope'])} (estimate).")  # fmt: skip
        d.bullet(f"L_T: {r['lipschitz_transition_L_T']['note']}")


@register
class LocalBounds(Section):
    name = "local_bounds_auto_lirpa"
    order = 21
    render_order = 51

    def tasks(self, plan):
        return 1

    def compute(self, run, got):
        from certify.report import stages

        run.bar.set_postfix_str("auto_LiRPA")  # local output bounds over the PGD-1 ball around reference states
        out = stages.local_bounds(run.bundle, got["episodes"]["episodes"][run.reference.spec()], run.sigma, eps=1.0,
                                  seed=run.cfg.seed)  # fmt: skip
        run.bar.update()
        return out

    def render(self, d, r):
        lb = r["local_bounds_auto_lirpa"]
        for k in ("actor_pre_tanh", "critic_at_zero_action"):
            v = lb[k]
            d.bullet(f"auto_LiRPA {lb['method']} over the PGD ε={lb['eps']} ball, {lb['states']} states, {k}: deviation "
                     f"bound mean {fmt(v['bound_mean'])} / max {fmt(v['bound_max'])} (sound) vs sampled max "
                     f"{fmt(v['sampled_max'])}; all samples inside: {v['contained']}")  # fmt: skip
