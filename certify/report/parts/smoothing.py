"""Policy-smoothing certificates (certify.smoothing): per threat and budget, a lower bound on the
smoothed policy's return against every attacker of the budget, and the bracket beside them: clean,
the strongest attack found, certified."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.report.doc import Bold
from certify.report.section import Section, register
from certify.spread_text import fmt


@register
class Smoothing(Section):
    name = "smoothing"
    order = 40
    render_order = 20

    def statements(self, plan):
        return plan.smoothing_rows  # one per row, of three Clopper-Pearson bounds

    def statement_note(self, plan):
        return f"one for each of the {plan.smoothing_rows} smoothing rows, of three bounds"

    def tasks(self, plan):
        return plan.smoothing_rows

    def compute(self, run, got):
        from certify.report.sections import smoothing_terms
        from certify.smoothing.certificate import SmoothingSetup, smoothing_certificates

        cfg, bundle = run.cfg, run.bundle
        setup = SmoothingSetup(bundle.actor, bundle.normalizer.std.numpy(), run.env_cfg, run.gamma, run.support,
                               run.attacker, episodes=cfg.smoothing_episodes,
                               pilot_episodes=min(500, max(50, cfg.smoothing_episodes // 8)),
                               attack_episodes=min(300, max(30, cfg.smoothing_episodes // 13)),
                               delta=run.delta_each, seed=cfg.seed, critic=bundle.critic)  # fmt: skip
        return [smoothing_terms(row) for row in smoothing_certificates(setup, run.plan.smoothing, run.bar)]

    def statistical_terms(self, value):
        return [t for row in value for t in row["terms"] if t["kind"] == "statistical"]

    def made(self, value):
        return len(value)

    def render(self, d, r):
        """The headline: per threat and budget, clean return, the strongest attack found and the
        certified lower bound, side by side (each smoothing row names the attackers it covers)."""
        rows = r.get("smoothing") or []
        if not rows:
            return
        clean = r["population"].get("clean", {}).get("mean_return")
        d.heading(2, "The bracket: clean, strongest attack found, certified (discounted returns)")
        d.para("Every return in this table is discounted (γ = ", fmt(r["gamma"]), "), the certificates' unit. Covered: ",
               Bold("gnss"), " = every constant GNSS bias of norm <= budget (units), fixed for the whole episode before "
               "it starts: a bias that changes during the episode is NOT covered (the smoothing noise is drawn once per "
               "episode, and such a bias can infer it from the trajectory); ", Bold("gnss-seq"),
               " = every GNSS bias sequence of norm <= budget at every step, adaptive ones included (noise drawn afresh "
               "for every observation; certified through the total ℓ2 <= budget·sqrt(T) of its first T observations, "
               "T chosen on pilots up to the step limit, the return after step T bounded by its sound floor); ", Bold("obs"),
               " = every observation perturbation sequence of total ℓ2 norm <= budget over the episode (normalised "
               "units), adaptive ones included. The certificate is for the SMOOTHED policy (noise σ, chosen per budget "
               "on pilot episodes); its clean return is the price of smoothing. Attacks found are means over their "
               "episodes (estimates).")  # fmt: skip
        pgd = r.get("pgd_total_l2") or {}
        obs_budgets = [row["budget"] for row in rows if row["threat"] == "obs"]
        if pgd and obs_budgets:
            spent = ", ".join(f"{name}: {fmt(v['at_mean_steps'])} ({fmt(v['per_step'])} per step x "
                              f"sqrt({fmt(v['mean_steps'])} steps))" for name, v in pgd.items())  # fmt: skip
            inside = [name for name, v in pgd.items() if v["at_mean_steps"] <= max(obs_budgets)]
            d.para("The report's pgd:ε conditions are per-step ℓ∞ balls; the total ℓ2 they may spend over an episode at "
                   f"its mean length, in the same normalised units: {spent}. ",
                   Bold(f"{'None' if not inside else ', '.join(inside)} of them within the largest obs budget "
                        f"({fmt(max(obs_budgets))})"), ": the obs certificates do not cover the others.")  # fmt: skip
        table = []
        for row in rows:
            sp, ss = row["strongest_on_plain"], row["strongest_on_smoothed"]
            horizon = f" (first {row['horizon']} steps)" if row.get("horizon") else ""  # gnss-seq: its T
            table.append([row["threat"] + horizon, fmt(row["budget"]), fmt(clean),
                          f"{fmt(sp['plain']['mean_return'])} ({sp['attack']})", fmt(row["sigma"]),
                          fmt(row["smoothed_clean_return"]), f"{fmt(ss['smoothed']['mean_return'])} ({ss['attack']})",
                          fmt(term_value(row, TermId.SMOOTHED_RETURN_LOWER_BOUND)),
                          fmt(term_value(row, TermId.SMOOTHED_CONFLICT_FREE_PROBABILITY_LOWER_BOUND)),
                          f"statistical (δ share {row['delta']:.3g} of the report's {r['delta']:g})"])  # fmt: skip
        d.table(["threat", "budget", "clean return", "strongest found (policy)", "σ", "smoothed clean return",
                 "strongest found (smoothed)", "certified E G (smoothed)", "certified P(no conflict)", "guarantee"],
                table)  # fmt: skip
        for row in rows:  # a certificate weaker than no defence's measured worst case is out of reach: say so
            cert, sp = term_value(row, TermId.SMOOTHED_RETURN_LOWER_BOUND), row["strongest_on_plain"]
            worst = sp["plain"]
            if cert < worst["mean_return"]:
                d.para(Bold(f"{row['threat']}:{fmt(row['budget'])} is out of reach"), ": its certified bound (",
                       fmt(cert), ") lies below the plain policy's mean return under the strongest attack found (",
                       fmt(worst["mean_return"]), f", {sp['attack']}): smoothing at σ = {fmt(row['sigma'])} buys a "
                       "guarantee worse than no defence's measured worst case; a useful bound needs a smaller ratio "
                       f"budget/σ than {fmt(row['ratio'])} at a σ the pipeline still flies with (docs/REPORT.md).")  # fmt: skip
        d.para(r.get("union_bound", ""))
