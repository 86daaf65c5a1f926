"""Sections of report.json built from the population and smoothing stages: their summaries, the
smoothing rows as typed terms, and the union-bound statement over all statistical statements."""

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
    from .certificate import STAT, Term, TermId

    params = {"threat": row["threat"], "budget": row["budget"], "sigma": row["sigma"], "delta": row["delta"],
              "episodes": row["episodes"]}  # fmt: skip
    how = (f"Kumar, Levine & Feizi (2022) Gaussian shift Φ(Φ⁻¹(p) - {row['ratio']:g}) of one-sided lower bounds on "
           f"the clean smoothed law from {row['episodes']} episodes; each of the three at delta/3, together "
           f"with probability >= 1-{row['delta']:g}")  # fmt: skip
    terms = [
        Term(TermId.SMOOTHED_RETURN_LOWER_BOUND, "smoothed policy: lower bound on E G under any attacker in the budget",
             row["smoothed_return_lower_bound"], STAT, how + f" (Clopper-Pearson on P(G > x) at {row['thresholds']} "
             "thresholds fixed on the pilot, union bound; sound return support)", params),
        Term(TermId.SMOOTHED_GOAL_PROBABILITY_LOWER_BOUND, "smoothed policy: lower bound on P(reach the goal)",
             row["smoothed_goal_probability_lower_bound"], STAT, how + " (Clopper-Pearson)", params),
        Term(TermId.SMOOTHED_CONFLICT_FREE_PROBABILITY_LOWER_BOUND, "smoothed policy: lower bound on P(no conflict step)",
             row["smoothed_conflict_free_probability_lower_bound"], STAT, how + " (Clopper-Pearson)", params),
    ]  # fmt: skip
    return {**row, "terms": [t.to_dict() for t in terms]}


def union_statement(delta: float, n_certs: int, n_smooth: int) -> str:
    d, m = delta, 2 * n_certs + n_smooth
    together = (f"all {m} hold simultaneously with probability >= 1-{m * d:.3g} (union bound)" if m * d < 1 else
                f"there is no simultaneous statement at this delta ({m} x {d:g} >= 1): pass --delta {0.05 / m:.2g} "
                "for one at 95%")  # fmt: skip
    return (f"Each attack's population terms (return_lower_bound, gap_upper_bound: four one-sided betting bounds at "
            f"delta/4) hold together with probability >= 1-{d:g}; so do telescoping_population's four, and each "
            f"smoothing row's three (at delta/3). Of these {m} statements ({n_certs} certificates x 2, {n_smooth} "
            f"smoothing rows), {together}. delta_A_upper is a bootstrap bound (asymptotic), outside this count.")  # fmt: skip
