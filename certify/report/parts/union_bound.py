"""The union bound over every statistical statement of the report: the sentence that says how the
report-wide δ is split, built from the sections' own counts (certify.report.section)."""

from __future__ import annotations

from certify.report.section import Section, register, statement_total


def union_statement(delta: float, m: int, notes: list[str]) -> str:
    return (f"Report-wide level δ = {delta:g}, split over the report's {m} statistical statements ({'; '.join(notes)}), "
            f"each at δ/{m} = {delta / m:.3g} and the bounds inside one statement at a further /4 or /3: by the union "
            f"bound every term whose guarantee reads exactly 'statistical' holds together with probability >= "
            f"1-{delta:g}. Outside this count: delta_A_upper (labelled asymptotic: a bootstrap bound, no finite-sample "
            "guarantee) and concentration_empirical (an estimate).")  # fmt: skip


@register
class UnionBound(Section):
    name = "union_bound"
    order = 90

    def compute(self, run, got):
        plan, secs = run.plan, run.sections
        notes = [n for s in secs if (n := s.statement_note(plan))]
        return union_statement(run.cfg.delta, statement_total(secs, plan), notes)
