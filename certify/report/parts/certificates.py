"""A certificate per attacked condition against the reference K (Theorem 2's terms, the sound
telescoping bound and the population bounds), its table and every term with its guarantee."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.report.section import Section, register
from certify.spread_text import fmt

# which statistical statement each statistical term of a certificate belongs to: the four betting
# bounds behind return_lower_bound and gap_upper_bound are one (each at δ/4 of its share), and
# Rad_K is the Rademacher section's, made once for the report; a statistical term named nowhere
# here is a statement of its own, so that forgetting to count it stops the report (`made`)
STATEMENT_OF = {TermId.RETURN_LOWER_BOUND.value: "betting", TermId.GAP_UPPER_BOUND.value: "betting",
                TermId.TELESCOPING_POPULATION.value: "telescoping_population",
                TermId.CONCENTRATION_SOUND.value: "concentration_sound", TermId.RAD_K.value: None}  # fmt: skip
PER_CERTIFICATE = 3


def _id(t) -> str:
    return t["id"] if isinstance(t, dict) else getattr(t.id, "value", t.id)


def _statistical(t) -> bool:
    kind = t["kind"] if isinstance(t, dict) else getattr(t.kind, "value", t.kind)
    return kind == "statistical"


@register
class Certificates(Section):
    name = "certificates"
    order = 30
    render_order = 40

    def statements(self, plan):
        return PER_CERTIFICATE * plan.certificates

    def statement_note(self, plan):
        return (f"three for each of the {plan.certificates} certificates: the four betting bounds behind "
                "return_lower_bound and gap_upper_bound, telescoping_population's four, and concentration_sound")

    def tasks(self, plan):
        return plan.certificates

    def compute(self, run, got):
        from certify.report import stages

        e = got["episodes"]
        return stages.certificates(run, list(run.plan.conditions), e["paper"], e["tele"], e["population"],
                                   got["lipschitz"]["lipschitz"], got["rademacher"]["rademacher"], run.support)  # fmt: skip

    def statistical_terms(self, value):
        return [t for c in value for t in c.terms if _statistical(t)]  # rad_K too: each copy names its share

    def made(self, value):
        return sum(len({STATEMENT_OF.get(_id(t), _id(t)) for t in c.terms if _statistical(t)} - {None}) for c in value)

    def render(self, d, r):
        d.heading(2, "Certificates per attack (sample statements and the paper's eq. 41/42)")
        rows = []
        for c in r["certificates"]:
            b = c["bounds"]

            def cell(term_id, key, c=c, b=b):
                return f"{fmt(term_value(c, term_id))} ({b[key]['verdict']}, x{fmt(b[key]['tightness'])})"

            rows.append([c["attack"], fmt(c["observed_gap"]), fmt(term_value(c, TermId.DELTA_A)),
                         cell(TermId.TELESCOPING_MEAN_FORM, "telescoping_mean_form"),
                         cell(TermId.TELESCOPING_W1, "telescoping"), cell(TermId.EQ41_LOWER_CONSTANTS, "eq41_lower_constants"),
                         cell(TermId.EQ41_SOUND_CONSTANTS, "eq41_sound_constants")])  # fmt: skip
        d.table(["attack", "observed gap", "δ_A", "telescoping (mean form)", "telescoping (W1)", "eq. 41 (lower consts)",
                 "eq. 41 (sound consts)"], rows)  # fmt: skip
        d.para("(x = tightness, bound / observed gap.)")
        d.heading(2, "Every term, with its guarantee")
        for c in r["certificates"]:
            d.heading(3, f"{c['attack']} vs {c['reference']}")
            d.table(["term", "value", "kind", "how"], [[t["name"], fmt(t["value"]), t["kind"], t["note"]] for t in c["terms"]])
