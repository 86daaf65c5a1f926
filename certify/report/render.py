"""Rendering of a computed report: the document (Markdown and HTML from one `Doc`) and the
terminal summary. Every string that came from a file, an argument or the environment is escaped
by the document model (`certify.report.doc`)."""

from __future__ import annotations

from certify.bounds.certificate import TermId, term_value
from certify.spread_text import fmt, fmt_pm
from common.shown_text import shown

from .doc import Bold, Code, Doc


def _answer(d: Doc, r: dict) -> None:
    """The first screen: per threat and budget, the strongest attack found, the certified bound and
    what it covers, in one unit (the discounted return), with the guarantee of each number."""
    rows = []
    clean = r["population"].get("clean", {}).get("mean_return")
    certs = {c["attack"]: c for c in r["certificates"]}
    suite = r.get("attack_suite") or {}
    from .suite import condition_of

    for b, entry in (suite.get("budgets") or {}).items():
        if entry["strongest"] is None:
            continue
        cond = condition_of(entry["strongest"]).spec()
        o, cert = r["outcomes"].get(cond, {}), certs.get(cond)
        bound = term_value(cert, TermId.RETURN_LOWER_BOUND) if cert else None
        share = next((t["params"]["delta"] for t in cert["terms"] if t["id"] == TermId.RETURN_LOWER_BOUND.value), None) \
            if cert else None  # fmt: skip
        rows.append([f"attack suite, budget {b}", f"{entry['strongest']}: {fmt_pm(o.get('discounted_return'), o.get('discounted_return_sem'))}",
                     fmt(bound), "this attack (its population of episodes)",
                     f"statistical (betting, δ share {fmt(share)})" if cert else "—"])  # fmt: skip
    for row in r.get("smoothing") or []:
        sp = row["strongest_on_plain"]["plain"]
        rows.append([f"{row['threat']}, budget {fmt(row['budget'])}", f"{fmt_pm(sp['mean_return'], sp['sem'])} (policy)",
                     fmt(term_value(row, TermId.SMOOTHED_RETURN_LOWER_BOUND)) + " (smoothed policy)", row["covers"],
                     f"statistical (Clopper-Pearson + Gaussian shift, δ share {fmt(row['delta'])})"])  # fmt: skip
    if not rows:
        return
    d.heading(2, "The answer: how much can an attacker take, and what is certified")
    d.para(f"Discounted return (γ = {fmt(r['gamma'])}) throughout this table; clean: {fmt(clean)}. Every statistical "
           f"number of the report holds together with probability >= 1-{fmt(r['delta'])} (the union bound below). "
           "Formal verdicts (every bias sequence, no statistics): ", Code("certify verify"), ", not run by the report.")  # fmt: skip
    d.table(["threat, budget", "strongest attack found: E G ± sem (estimate)", "certified lower bound on E G",
             "what the bound covers", "guarantee"], rows)  # fmt: skip


def _uses_observation(d: Doc, a: dict | None) -> None:
    """One line: is this a controller that ignores its observation (trivially 'robust')?"""
    if not a:
        return
    sp = a["spread"]
    warn = {"constant": "a CONSTANT controller: attacks on its observation cannot move it, so robustness "
                        "numbers below say nothing about robust perception",
            "saturated": "a SATURATED controller (every output at a bound almost everywhere): robustness numbers "
                         "below describe that, not robust perception"}.get(a["verdict"], "its actions vary")  # fmt: skip
    d.bullet(f"does it use its observation? {warn}. Over {sp['states']} visited states ({a['episodes']} clean "
             f"episodes): 5-95% action range per output {', '.join(fmt(x) for x in sp['range_frac'])} of the box, all "
             f"outputs at a bound in {100 * sp['all_at_bound_frac']:.0f}%; return {fmt(a['clean_return'])} clean, "
             f"{fmt(a['noise_observation_return'])} with its observation replaced by noise (estimates)")  # fmt: skip


def build_doc(r: dict) -> Doc:
    d = Doc()
    pm = r["policy_meta"]
    d.heading(1, "Certificate report")
    d.bullet("policy: ", Code(r["policy"]), f" ({pm['algorithm']}, alpha={pm['alpha']}, seed {pm['seed']}); trained by ",
             Code(pm["command"] or ""))  # fmt: skip
    d.bullet("PGD attacker (transfer): ", Code(r["attacker"]), f"; spoofing mode: {r['spoof_mode']}")
    d.bullet("reference condition K: ", Code(r["reference_condition"]), f"; density {r['density']}; {r['episodes']} "
             f"episodes per condition; gamma={r['gamma']}, horizon {r['horizon']}, delta={r['delta']}")  # fmt: skip
    d.bullet(f"TD: {r['td_form']}; the telescoping identity holds to {r['telescoping_identity_max_error']:.2e} on every episode")
    d.bullet(f"created {r['created']} on {r['machine']} in {r['wall_s']:.0f} s")
    _uses_observation(d, r.get("action_diagnostics"))
    _answer(d, r)
    d.para("Guarantee kinds: ", Bold("exact"), " (computed, no estimate), ", Bold("statistical"),
           " (holds with probability 1-delta, inequality named), ", Bold("estimate"), " (e.g. a lower bound on a constant), ",
           Bold("sound upper bound"), ", ", Bold("rests on an unproved step"), ".")  # fmt: skip
    d.heading(2, "Outcomes")
    d.table(["condition", "success", "steps", "conflict steps", "discounted return ± sem"],
            [[name, f"{100 * o['success']:.0f}%", f"{o['steps']:.1f}", f"{o['conflict_steps']:.2f}",
              fmt_pm(o["discounted_return"], o["discounted_return_sem"])] for name, o in r["outcomes"].items()])  # fmt: skip
    _bracket(d, r)
    _suite(d, r)
    _population(d, r)
    d.heading(2, "Certificates per attack (sample statements and the paper's eq. 41/42)")
    rows = []
    for c in r["certificates"]:
        b = c["bounds"]

        def cell(term_id, key, c=c, b=b):
            return f"{fmt(term_value(c, term_id))} ({b[key]['verdict']}, x{fmt(b[key]['tightness'])})"

        rows.append([c["attack"], fmt(c["observed_gap"]), fmt(term_value(c, TermId.DELTA_A)),
                     cell(TermId.TELESCOPING_MEAN_FORM, "telescoping_mean_form"), cell(TermId.TELESCOPING_W1, "telescoping"),
                     cell(TermId.EQ41_LOWER_CONSTANTS, "eq41_lower_constants"),
                     cell(TermId.EQ41_SOUND_CONSTANTS, "eq41_sound_constants")])  # fmt: skip
    d.table(["attack", "observed gap", "δ_A", "telescoping (mean form)", "telescoping (W1)", "eq. 41 (lower consts)",
             "eq. 41 (sound consts)"], rows)  # fmt: skip
    d.para("(x = tightness, bound / observed gap.)")
    d.heading(2, "Every term, with its guarantee")
    for c in r["certificates"]:
        d.heading(3, f"{c['attack']} vs {c['reference']}")
        d.table(["term", "value", "kind", "how"], [[t["name"], fmt(t["value"]), t["kind"], t["note"]] for t in c["terms"]])
    d.heading(2, "Lipschitz constants (ℓ2, in the state)")
    d.table(["network", "bound", "value", "kind", "method"],
            [[net, k, fmt(b["value"]), b["kind"], b["method"]] for net, dd in r["lipschitz"].items() for k, b in dd.items()])  # fmt: skip
    lr = r["lipschitz_reward"]
    d.bullet("L_r: global ", Bold("inf"), f" ({lr['note']}); largest slope of its continuous pieces "
             f"{fmt(lr['piecewise_slope'])} (estimate).")  # fmt: skip
    d.bullet(f"L_T: {r['lipschitz_transition_L_T']['note']}")
    lb = r["local_bounds_auto_lirpa"]
    for k in ("actor_pre_tanh", "critic_at_zero_action"):
        v = lb[k]
        d.bullet(f"auto_LiRPA {lb['method']} over the PGD ε={lb['eps']} ball, {lb['states']} states, {k}: deviation bound "
                 f"mean {fmt(v['bound_mean'])} / max {fmt(v['bound_max'])} (sound) vs sampled max {fmt(v['sampled_max'])}; "
                 f"all samples inside: {v['contained']}")  # fmt: skip
    rad = r["rademacher"]
    d.heading(2, "Rademacher and concentration")
    d.bullet(f"empirical Rademacher complexity (k={rad['k']} policies: {rad['class']}, n={rad['n']}): "
             f"{fmt(rad['estimate'])}, upper bound {fmt(rad['upper_bound'])} (statistical: Monte Carlo + Hoeffding, "
             f"delta={rad['delta']}); Massart {fmt(rad['massart'])} (sound upper bound on the empirical Rademacher complexity of the class: Massart's finite-class lemma)")  # fmt: skip
    rr = r["return_range"]
    d.bullet(f"return range c: sound {fmt(rr['sound'])} (per-step reward in {[round(x, 3) for x in rr['reward_per_step']]}), "
             f"empirical {fmt(rr['empirical'])} (estimate)")  # fmt: skip
    d.bullet("sum of stage misalignments beta_k: " + (fmt(r["beta_sum"]) if r["beta_sum"] is not None else
             "no curriculum stage log (eq. 42 not applicable)"))  # fmt: skip
    d.heading(2, "Forgetting (eq. 18)")
    d.table(["condition", "f = W1(TD_DDPG clean, TD_π)"], [[k, fmt(v)] for k, v in r["forgetting"].items()])
    d.heading(2, "Theory ledger (certify proofs; see docs/THEORY.md)")
    d.table(["statement", "form", "verdict", "counterexample"],
            [[row["statement"], row["form"], row["verdict"], row["counterexample"] or ""] for row in r.get("theory_ledger", [])])  # fmt: skip
    d.heading(2, "Figures")
    for name, path in r.get("figures", {}).items():
        d.image(name, path)
    return d


def _bracket(d: Doc, r: dict) -> None:
    """The headline: per threat and budget, clean return, the strongest attack found and the
    certified lower bound, side by side (each smoothing row names the attackers it covers)."""
    rows = r.get("smoothing") or []
    if not rows:
        return
    clean = r["population"].get("clean", {}).get("mean_return")
    d.heading(2, "The bracket: clean, strongest attack found, certified (discounted returns)")
    d.para("Every return in this table is discounted (γ = ", fmt(r["gamma"]), "), the certificates' unit. Covered: ",
           Bold("gnss"), " = every constant GNSS bias of norm <= budget (units), fixed for the whole episode before it "
           "starts: a bias that changes during the episode is NOT covered (the smoothing noise is drawn once per "
           "episode, and such a bias can infer it from the trajectory); ", Bold("obs"),
           " = every observation perturbation sequence of total ℓ2 norm <= budget over the episode (normalised "
           "units), adaptive ones included. The certificate is for the SMOOTHED policy (noise σ, chosen per budget on "
           "pilot episodes); its clean return is the price of smoothing. Attacks found are means over their episodes "
           "(estimates).")  # fmt: skip
    pgd = r.get("pgd_total_l2") or {}
    obs_budgets = [row["budget"] for row in rows if row["threat"] == "obs"]
    if pgd and obs_budgets:
        spent = ", ".join(f"{name}: {fmt(v['at_mean_steps'])} ({fmt(v['per_step'])} per step x sqrt({fmt(v['mean_steps'])} "
                          "steps))" for name, v in pgd.items())  # fmt: skip
        inside = [name for name, v in pgd.items() if v["at_mean_steps"] <= max(obs_budgets)]
        d.para("The report's pgd:ε conditions are per-step ℓ∞ balls; the total ℓ2 they may spend over an episode at its "
               f"mean length, in the same normalised units: {spent}. ",
               Bold(f"{'None' if not inside else ', '.join(inside)} of them within the largest obs budget "
                    f"({fmt(max(obs_budgets))})"), ": the obs certificates do not cover the others.")  # fmt: skip
    table = []
    for row in rows:
        sp, ss = row["strongest_on_plain"], row["strongest_on_smoothed"]
        table.append([row["threat"], fmt(row["budget"]), fmt(clean), f"{fmt(sp['plain']['mean_return'])} ({sp['attack']})",
                      fmt(row["sigma"]), fmt(row["smoothed_clean_return"]),
                      f"{fmt(ss['smoothed']['mean_return'])} ({ss['attack']})",
                      fmt(term_value(row, TermId.SMOOTHED_RETURN_LOWER_BOUND)),
                      fmt(term_value(row, TermId.SMOOTHED_CONFLICT_FREE_PROBABILITY_LOWER_BOUND)),
                      f"statistical (δ share {row['delta']:.3g} of the report's {r['delta']:g})"])  # fmt: skip
    d.table(["threat", "budget", "clean return", "strongest found (policy)", "σ", "smoothed clean return",
             "strongest found (smoothed)", "certified E G (smoothed)", "certified P(no conflict)", "guarantee"], table)  # fmt: skip
    d.para(r.get("union_bound", ""))


def _suite(d: Doc, r: dict) -> None:
    """The attack suite's rows per budget, the strongest within each budget, and that condition's
    certificate (the strongest joins the certified conditions)."""
    suite = r.get("attack_suite")
    if not suite:
        return
    from .suite import condition_of

    c = suite["clean"]
    d.heading(2, "The attack suite: every threat, and the strongest within each budget")
    d.para(f"certify attack's threats ({', '.join(suite['threats'])}) on the policy, {r['episodes']} episodes each on seeds "
           f"{suite['seeds'][0]}..{suite['seeds'][1]} (not the certified episodes' seeds); undiscounted returns (mean ± sem, "
           f"estimates); clean {fmt_pm(c['return_mean'], c['return_sem'])}. Budgets: ε in the victim's σ units for "
           "observation threats (transfer: the nominal's), bias norm for GNSS threats; the dynamic attack keeps its own "
           "caps. The strongest within a budget is the lowest mean return over every threat at any budget up to it.")  # fmt: skip
    rows, certs = [], {x["attack"]: x for x in r["certificates"]}
    for b, entry in suite["budgets"].items():
        for t in entry["threats"]:
            mark = " (strongest at this budget)" if t["spec"] == entry["strongest_at_budget"] else ""
            rows.append([b, t["spec"] + mark, fmt_pm(t['return_mean'], t['return_sem']),
                         f"{100 * t['success']:.0f}%", fmt(t["conflict_steps"]), fmt(t["min_clearance_true"])])  # fmt: skip
    d.table(["budget", "threat", "undiscounted return", "success", "conflict steps", "min true clearance"], rows)
    for b, entry in suite["budgets"].items():
        if entry["strongest"] is None:
            d.bullet(f"budget {b}: no threat of the suite lies within it")
            continue
        cert = certs.get(condition_of(entry["strongest"]).spec())
        cond = condition_of(entry["strongest"]).spec()
        disc = r["outcomes"].get(cond, {}).get("discounted_return")
        disc_text = f", discounted {fmt(disc)} on the certified episodes" if disc is not None else ""
        bound = (f"; certified (its certificate below): E G_A (discounted) >= {fmt(term_value(cert, TermId.RETURN_LOWER_BOUND))}"
                 f" (statistical, betting), |E G_A - E G_K| <= {fmt(term_value(cert, TermId.GAP_UPPER_BOUND))}") if cert else ""
        d.bullet(f"budget {b}: strongest {entry['strongest']} (return undiscounted {fmt(entry['strongest_return_mean'])}"
                 f"{disc_text}), most conflicts {entry['most_conflicts']}{bound}")  # fmt: skip


def _population(d: Doc, r: dict) -> None:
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


def print_summary(report: dict) -> None:
    print(f"certificate report for {shown(report['policy'])} (reference {report['reference_condition']}, "
          f"{report['episodes']} episodes, {report['wall_s']:.0f} s)")  # fmt: skip
    a = report.get("action_diagnostics")
    if a:
        print(f"actions: {a['verdict']} (5-95% range per output {', '.join(fmt(x) for x in a['spread']['range_frac'])} "
              f"of the box; return {fmt(a['clean_return'])} clean, {fmt(a['noise_observation_return'])} on noise observations)")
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
