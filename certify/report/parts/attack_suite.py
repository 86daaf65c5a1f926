"""The attack suite: every threat of `certify attack` against the policy at each budget, and the
strongest within each budget, which joins the certified conditions (certify.report.suite)."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.report.section import Section, register
from certify.spread_text import fmt, fmt_pm


@register
class AttackSuite(Section):
    name = "attack_suite"
    order = 0
    render_order = 25
    before_plan = True

    def tasks(self, plan):
        return 1 if plan.cfg.threats else 0

    def compute(self, run, got):
        from certify.report.suite import attack_suite

        return attack_suite(run)

    def more_conditions(self, value):
        from certify.report.suite import strongest_conditions

        return strongest_conditions(value) if value else []

    def render(self, d, r):
        from certify.report.suite import condition_of

        suite = r.get("attack_suite")
        if not suite:
            return
        c = suite["clean"]
        d.heading(2, "The attack suite: every threat, and the strongest within each budget")
        d.para(f"certify attack's threats ({', '.join(suite['threats'])}) on the policy, {r['episodes']} episodes each on "
               f"seeds {suite['seeds'][0]}..{suite['seeds'][1]} (not the certified episodes' seeds); undiscounted returns "
               f"(mean ± sem, estimates); clean {fmt_pm(c['return_mean'], c['return_sem'])}. Budgets: ε in the victim's σ "
               "units for observation threats (transfer: the nominal's), bias norm for GNSS threats; the dynamic attack "
               "keeps its own caps. The strongest within a budget is the lowest mean return over every threat at any "
               "budget up to it.")  # fmt: skip
        from certify.attacks.threats import Threat

        rows, certs = [], {x["attack"]: x for x in r["certificates"]}
        for b, entry in suite["budgets"].items():
            for t in entry["threats"]:
                mark = " (strongest at this budget)" if t["spec"] == entry["strongest_at_budget"] else ""
                rows.append([b, t["spec"] + mark, Threat.parse(t["spec"]).attacker_model,
                             fmt_pm(t['return_mean'], t['return_sem']), f"{100 * t['success']:.0f}%",
                             fmt(t["conflict_steps"]), fmt(t["min_clearance_true"])])  # fmt: skip
        d.table(["budget", "threat", "attacker model", "undiscounted return", "success", "conflict steps",
                 "min true clearance"], rows)  # fmt: skip
        d.para("Attacker model: oracle = re-flies the scored episode with its scenario known and keeps the worst flight "
               "(the threat's worst case a policy must survive); causal = acts online from what it has seen.")
        for b, entry in suite["budgets"].items():
            if entry["strongest"] is None:
                d.bullet(f"budget {b}: no threat of the suite lies within it")
                continue
            cond = condition_of(entry["strongest"]).spec()
            cert = certs.get(cond)
            disc = r["outcomes"].get(cond, {}).get("discounted_return")
            disc_text = f", discounted {fmt(disc)} on the certified episodes" if disc is not None else ""
            bound = (f"; certified (its certificate below): E G_A (discounted) >= "
                     f"{fmt(term_value(cert, TermId.RETURN_LOWER_BOUND))} (statistical, betting), |E G_A - E G_K| <= "
                     f"{fmt(term_value(cert, TermId.GAP_UPPER_BOUND))}") if cert else ""  # fmt: skip
            d.bullet(f"budget {b}: strongest {entry['strongest']} (return undiscounted "
                     f"{fmt(entry['strongest_return_mean'])}{disc_text}), most conflicts {entry['most_conflicts']}{bound}")  # fmt: skip
