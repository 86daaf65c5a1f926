"""Helpers of the report's sections (certify.report.parts): the population summary, the smoothing
rows as typed terms, the PGD conditions' total ℓ2, and the δ-share label on statistical terms."""

from __future__ import annotations

import math


def population_summary(population: dict, seed: int) -> dict:
    out = {}
    for name, p in population.items():
        g = p["returns"]
        out[name] = {"episodes": int(g.size), "seed": seed, "mean_return": float(g.mean()),
                     "sem": float(g.std(ddof=1) / math.sqrt(g.size)), "success": float(p["success"].mean()),
                     "conflict_free": float(p["conflict_free"].mean())}  # fmt: skip
    return out


def smoothing_terms(row: dict) -> dict:
    """A smoothing row with its certified numbers as typed terms (ids read by the renderers)."""
    from certify.bounds.certificate import STAT, Term, TermId

    params = {"threat": row["threat"], "budget": row["budget"], "sigma": row["sigma"], "delta": row["delta"],
              "episodes": row["episodes"]}  # fmt: skip
    how = (f"Kumar, Levine & Feizi (2022) Gaussian shift Φ(Φ⁻¹(p) - {row['ratio']:g}) of one-sided lower bounds on "
           f"the clean smoothed law from {row['episodes']} episodes; each of the three at delta/3, together "
           f"with probability >= 1-{row['delta']:g}")  # fmt: skip
    terms = [
        Term(TermId.SMOOTHED_RETURN_LOWER_BOUND, "smoothed policy: lower bound on E G (discounted) under "
             + row["covers"], row["smoothed_return_lower_bound"], STAT, how + f" (Clopper-Pearson on P(G > x) at "
             f"{row['thresholds']} thresholds fixed on the pilot, union bound; sound return support)", params),
        Term(TermId.SMOOTHED_GOAL_PROBABILITY_LOWER_BOUND, "smoothed policy: lower bound on P(reach the goal)",
             row["smoothed_goal_probability_lower_bound"], STAT, how + " (Clopper-Pearson)", params),
        Term(TermId.SMOOTHED_CONFLICT_FREE_PROBABILITY_LOWER_BOUND, "smoothed policy: lower bound on P(no conflict step)",
             row["smoothed_conflict_free_probability_lower_bound"], STAT, how + " (Clopper-Pearson)", params),
    ]  # fmt: skip
    return {**row, "terms": [t.to_dict() for t in terms]}


def pgd_total_l2(eps: float, attacker_sigma, policy_sigma, steps: float, horizon: int) -> dict:
    """The total ℓ2 norm (over the episode, in the policy's normalised units x/σ_policy) that a PGD
    of ℓ∞ radius ε·σ_attacker per step may spend: ε·sqrt(T·Σ_i (σ_att,i/σ_pol,i)²) for T steps.
    Exact as a maximum (PGD's corner steps reach it); at the mean episode length and at H."""
    import numpy as np

    per_step = float(eps * np.sqrt(np.sum((np.asarray(attacker_sigma) / np.asarray(policy_sigma)) ** 2)))
    return {"per_step": per_step, "mean_steps": float(steps), "at_mean_steps": per_step * math.sqrt(steps),
            "at_horizon": per_step * math.sqrt(horizon)}  # fmt: skip


def label_delta_share(terms, delta: float, m: int) -> None:
    """Write the report-wide split on each statistical term (Term objects or their dicts): its
    params name its share δ/m and the report's δ."""
    for t in terms:
        kind = t["kind"] if isinstance(t, dict) else getattr(t.kind, "value", t.kind)
        if kind != "statistical":
            continue
        params = (t.get("params") if isinstance(t, dict) else t.params) or {}
        params = {**params, "delta": delta / m, "delta_report": delta, "statements": m}
        note = f" [its share of the report-wide δ = {delta:g}: δ/{m} = {delta / m:.3g}]"
        if isinstance(t, dict):
            t["params"], t["note"] = params, t.get("note", "") + note
        else:
            t.params, t.note = params, t.note + note
