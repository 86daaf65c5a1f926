"""Population bounds per sampled attack: return-only episodes on seeds of their own, and the
betting bounds of each certificate on them."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.report.section import Section, register
from certify.spread_text import fmt


@register
class Population(Section):
    name = "population"
    order = 12
    render_order = 30

    def compute(self, run, got):
        from certify.report.config import POP_SEED_OFFSET
        from certify.report.sections import population_summary

        return population_summary(got["episodes"]["population"], run.cfg.seed + POP_SEED_OFFSET)

    def render(self, d, r):
        if not r.get("population"):
            return
        lo, hi = r["return_range"]["support"]
        d.heading(2, "Population bounds per sampled attack")
        d.para(f"From independent return-only episodes; sound return support [{fmt(lo)}, {fmt(hi)}]. Betting bounds "
               "(Waudby-Smith & Ramdas 2023), finite-sample and distribution-free; each attack's four at delta/4.")  # fmt: skip
        rows = []
        for c in r["certificates"]:
            p = c["population"]
            rows.append([c["attack"], str(p["n_a"]), fmt(p["mean_a"]), fmt(term_value(c, TermId.RETURN_LOWER_BOUND)),
                         fmt(p["mean_a"] - p["lower_a"]), fmt(p["mean_a"] - p["bernstein_lower_a"]),
                         fmt(p["normal_half_width_a"]),
                         fmt(term_value(c, TermId.GAP_UPPER_BOUND)), fmt(term_value(c, TermId.TELESCOPING_POPULATION)),
                         fmt(term_value(c, TermId.DELTA_A_UPPER))])  # fmt: skip
        d.table(["attack", "episodes", "mean return", "lower bound on E G_A", "width", "empirical Bernstein width",
                 "normal half-width (asympt.)",
                 "|E G_A - E G_K| <=", "telescoping + slack", "δ_A upper (bootstrap)"], rows)  # fmt: skip
