"""Rendering of a computed report: the document (Markdown and HTML from one `Doc`) and the
terminal summary. Every string that came from a file, an argument or the environment is escaped
by the document model (`certify.report.doc`)."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.spread_text import fmt
from common.shown_text import shown

from .doc import Doc


def build_doc(r: dict) -> Doc:
    """The document of a written report: each section renders its part, in render order."""
    from .section import sections

    d = Doc()
    for s in sorted((s for s in sections() if s.render_order is not None), key=lambda s: (s.render_order, s.name)):
        s.render(d, r)
    return d


def print_summary(report: dict) -> None:
    print(f"certificate report for {shown(report['policy'])} (reference {report['reference_condition']}, "
          f"{report['episodes']} episodes, {report['wall_s']:.0f} s)")  # fmt: skip
    a = report.get("action_diagnostics")
    if a:
        print(f"actions: {a['verdict']} (5-95% range per output {', '.join(fmt(x) for x in a['spread']['range_frac'])} "
              f"of the box; return {fmt(a['clean_return'])} clean, {fmt(a['noise_observation_return'])} on noise observations)")
        if a.get("use"):
            from agents.observation_use import describe

            print(f"observation: it {describe(a['use'])}")
    head = (f"{'attack':12} {'success':>7} {'gap':>9} {'delta_A':>9} {'telesc.(mean)':>14} {'telesc.(W1)':>12} "
            f"{'eq41(low)':>10} {'eq41(sound)':>11}")  # fmt: skip
    print(head)
    print("-" * len(head))
    for c in report["certificates"]:
        o = report["outcomes"][c["attack"]]
        print(
            f"{c['attack']:12} {100 * o['success']:6.0f}% {fmt(c['observed_gap']):>9} {fmt(term_value(c, TermId.DELTA_A)):>9} "
            f"{fmt(term_value(c, TermId.TELESCOPING_MEAN_FORM)):>9} {c['bounds']['telescoping_mean_form']['verdict'][:4]:>4} "
            f"{fmt(term_value(c, TermId.TELESCOPING_W1)):>12} {fmt(term_value(c, TermId.EQ41_LOWER_CONSTANTS)):>10} "
            f"{fmt(term_value(c, TermId.EQ41_SOUND_CONSTANTS)):>11}"
        )
    for row in report.get("smoothing") or []:
        print(f"smoothing {row['threat']}:{row['budget']:g} (sigma {row['sigma']:g}): certified E G >= "
              f"{fmt(term_value(row, TermId.SMOOTHED_RETURN_LOWER_BOUND))} (discounted) for {shown(row['covers'])}; smoothed clean "
              f"{fmt(row['smoothed_clean_return'])}, strongest found {fmt(row['strongest_on_smoothed']['smoothed']['mean_return'])}")  # fmt: skip
    from .suite import condition_of

    for b, entry in ((report.get("attack_suite") or {}).get("budgets") or {}).items():
        if entry["strongest"] is None:
            continue
        disc = report["outcomes"].get(condition_of(entry["strongest"]).spec(), {}).get("discounted_return")
        also = f", discounted {fmt(disc)}" if disc is not None else ""
        print(f"attack suite, budget {b}: strongest {entry['strongest']} (return undiscounted "
              f"{fmt(entry['strongest_return_mean'])}{also}), most conflicts {entry['most_conflicts']}")  # fmt: skip
    crit = report["lipschitz"]["critic"]
    print(f"Lipschitz critic: lower {fmt(crit['lower']['value'])}, upper "
          f"{fmt(min(v['value'] for k, v in crit.items() if k != 'lower'))}; L_r = inf (discontinuous reward)")  # fmt: skip
