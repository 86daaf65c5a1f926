"""The first screen: per threat and budget, the strongest attack found, the certified bound and
what it covers, in one unit (the discounted return), with the guarantee of each number."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.report.doc import Bold, Code
from certify.report.section import Section, register
from certify.spread_text import fmt, fmt_pm


@register
class Answer(Section):
    name = "answer"
    order = 95
    render_order = 5

    def fields(self, value):
        return {}

    def render(self, d, r):
        from certify.report.suite import condition_of

        rows = []
        clean = r["population"].get("clean", {}).get("mean_return")
        certs = {c["attack"]: c for c in r["certificates"]}
        suite = r.get("attack_suite") or {}
        for b, entry in (suite.get("budgets") or {}).items():
            if entry["strongest"] is None:
                continue
            cond = condition_of(entry["strongest"]).spec()
            o, cert = r["outcomes"].get(cond, {}), certs.get(cond)
            bound = term_value(cert, TermId.RETURN_LOWER_BOUND) if cert else None
            share = next((t["params"]["delta"] for t in cert["terms"] if t["id"] == TermId.RETURN_LOWER_BOUND.value),
                         None) if cert else None  # fmt: skip
            rows.append([f"attack suite, budget {b}",
                         f"{entry['strongest']}: {fmt_pm(o.get('discounted_return'), o.get('discounted_return_sem'))}",
                         fmt(bound), "this attack (its population of episodes)",
                         f"statistical (betting, δ share {fmt(share)})" if cert else "—"])  # fmt: skip
        for row in r.get("smoothing") or []:
            sp = row["strongest_on_plain"]["plain"]
            rows.append([f"{row['threat']}, budget {fmt(row['budget'])}", f"{fmt_pm(sp['mean_return'], sp['sem'])} (policy)",
                         fmt(term_value(row, TermId.SMOOTHED_RETURN_LOWER_BOUND)) + " (smoothed policy)", row["covers"],
                         f"statistical (Clopper-Pearson + Gaussian shift, δ share {fmt(row['delta'])})"])  # fmt: skip
        if rows:
            d.heading(2, "The answer: how much can an attacker take, and what is certified")
            d.para(f"Discounted return (γ = {fmt(r['gamma'])}) throughout this table; clean: {fmt(clean)}. Every "
                   f"statistical number of the report holds together with probability >= 1-{fmt(r['delta'])} (the union "
                   "bound below). Formal verdicts (every bias sequence, no statistics): ", Code("certify verify"),
                   ", not run by the report.")  # fmt: skip
            d.table(["threat, budget", "strongest attack found: E G ± sem (estimate)", "certified lower bound on E G",
                     "what the bound covers", "guarantee"], rows)  # fmt: skip
        d.para("Guarantee kinds: ", Bold("exact"), " (computed, no estimate), ", Bold("statistical"),
               " (holds with probability 1-delta, inequality named), ", Bold("estimate"), " (e.g. a lower bound on a "
               "constant), ", Bold("sound upper bound"), ", ", Bold("rests on an unproved step"), ".")  # fmt: skip
