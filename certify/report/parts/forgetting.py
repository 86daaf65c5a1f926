"""Forgetting (eq. 18): f^ε = W1(TD of the nominal DDPG on clean data, TD of π under PGD-ε), and
the theory ledger (`certify proofs`: each lemma as written and as repaired)."""

from __future__ import annotations

from certify.report.section import Section, register
from certify.spread_text import fmt


@register
class Forgetting(Section):
    name = "forgetting"
    order = 23
    render_order = 70

    def tasks(self, plan):
        return 1

    def compute(self, run, got):
        from certify.report import stages

        return stages.forgetting(run, got["episodes"]["paper"])

    def render(self, d, r):
        d.heading(2, "Forgetting (eq. 18)")
        d.table(["condition", "f = W1(TD_DDPG clean, TD_π)"], [[k, fmt(v)] for k, v in r["forgetting"].items()])


@register
class TheoryLedger(Section):
    name = "theory_ledger"
    order = 47
    render_order = 80

    def compute(self, run, got):
        from proofs_checks.ledger import run_ledger

        return run_ledger(run.cfg.ledger_examples)

    def render(self, d, r):
        d.heading(2, "Theory ledger (certify proofs; see docs/THEORY.md)")
        d.table(["statement", "form", "verdict", "counterexample"],
                [[row["statement"], row["form"], row["verdict"], row["counterexample"] or ""]
                 for row in r.get("theory_ledger") or []])  # fmt: skip


@register
class FigureList(Section):
    name = "figures"
    order = 99
    render_order = 100

    def fields(self, value):
        return {}  # written with the figures (certify.report.assemble.write_outputs)

    def render(self, d, r):
        d.heading(2, "Figures")
        for name, path in r.get("figures", {}).items():
            d.image(name, path)
