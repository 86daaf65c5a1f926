"""Rad_K over a finite policy class (the curriculum's stage policies, or parameter-noise neighbours),
the return range c, and the sum of the stage misalignments beta_k (eq. 42)."""

from __future__ import annotations

import numpy as np

from certify.report.section import Section, register
from certify.spread_text import fmt


@register
class Rademacher(Section):
    name = "rademacher"
    order = 22
    render_order = 60

    def statements(self, plan):
        return 1  # one class, one Monte Carlo: Rad_K once, whatever the number of certificates

    def statement_note(self, plan):
        return "Rad_K once"

    def tasks(self, plan):
        return plan.members

    def compute(self, run, got):
        from certify.report import stages
        from certify.stats.return_support import reward_range

        e = got["episodes"]
        rad = stages.rademacher(run, e["episodes"][run.reference.spec()])
        all_returns = np.concatenate([t.returns for t in e["tele"].values()])
        lo, hi = run.support
        r_lo, r_hi = reward_range(run.env_cfg)
        stage_log = run.bundle.meta.get("stage_log")
        return {"rademacher": rad,
                "return_range": {"sound": hi - lo, "support": [lo, hi],
                                 "empirical": float(all_returns.max() - all_returns.min()), "reward_per_step": [r_lo, r_hi]},
                "beta_sum": float(sum(s["beta"] for s in stage_log)) if stage_log else None,
                "stage_log": stage_log}  # fmt: skip

    def fields(self, value):
        return dict(value)

    def made(self, value):
        return 1 if value["rademacher"].get("upper_bound") is not None else 0

    def render(self, d, r):
        rad = r["rademacher"]
        d.heading(2, "Rademacher and concentration")
        d.bullet(f"empirical Rademacher complexity (k={rad['k']} policies: {rad['class']}, n={rad['n']}): "
                 f"{fmt(rad['estimate'])}, upper bound {fmt(rad['upper_bound'])} (statistical: Monte Carlo + Hoeffding, "
                 f"delta={rad['delta']}); Massart {fmt(rad['massart'])} (sound upper bound on the empirical Rademacher "
                 "complexity of the class: Massart's finite-class lemma)")  # fmt: skip
        rr = r["return_range"]
        d.bullet(f"return range c: sound {fmt(rr['sound'])} (per-step reward in "
                 f"{[round(x, 3) for x in rr['reward_per_step']]}), empirical {fmt(rr['empirical'])} (estimate)")  # fmt: skip
        d.bullet("sum of stage misalignments beta_k: " + (fmt(r["beta_sum"]) if r["beta_sum"] is not None else
                 "no curriculum stage log (eq. 42 not applicable)"))  # fmt: skip
