"""Theorem 2 (eq. 41, eq. 42) per attack, the sound telescoping bound, and what each term is worth.

Every number carries one of the guarantee kinds below; a bound "holds" when it is >= the
observed gap, and its tightness is bound / observed gap.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np

from certify.stats.episode_bootstrap import COVERAGE_MIN_EPISODES


class Guarantee(str, Enum):
    """What a number of the certificate is worth (its value is the label the outputs print)."""

    EXACT = "exact"
    STATISTICAL = "statistical"
    ASYMPTOTIC = "asymptotic (bootstrap; outside the union bound)"
    ESTIMATE = "estimate"
    SOUND = "sound upper bound"
    UNPROVED = "rests on an unproved step"


EXACT, STAT, ESTIMATE, SOUND, UNPROVED, ASYMPTOTIC = (Guarantee.EXACT, Guarantee.STATISTICAL, Guarantee.ESTIMATE,
                                                      Guarantee.SOUND, Guarantee.UNPROVED, Guarantee.ASYMPTOTIC)  # fmt: skip


class TermId(str, Enum):
    """The stable name of every certificate term: report.json carries it as each term's `id`, and
    every reader (monitor, figures, rendering, tests) looks terms up by it, never by display label."""

    OBSERVED_GAP = "observed_gap"
    DELTA_A = "delta_A"
    DELTA_A_UPPER = "delta_A_upper"
    RAD_K = "rad_K"
    CONCENTRATION_EMPIRICAL = "concentration_empirical"
    CONCENTRATION_SOUND = "concentration_sound"
    C0_LOWER_CONSTANTS = "C0_lower_constants"
    C0_SOUND_CONSTANTS = "C0_sound_constants"
    EQ41_LOWER_CONSTANTS = "eq41_lower_constants"
    EQ41_SOUND_CONSTANTS = "eq41_sound_constants"
    EQ42 = "eq42"
    TELESCOPING_W1 = "telescoping_w1"
    TELESCOPING_MEAN_FORM = "telescoping_mean_form"
    TELESCOPING_POPULATION = "telescoping_population"
    RETURN_LOWER_BOUND = "return_lower_bound"
    GAP_UPPER_BOUND = "gap_upper_bound"
    SMOOTHED_RETURN_LOWER_BOUND = "smoothed_return_lower_bound"
    SMOOTHED_GOAL_PROBABILITY_LOWER_BOUND = "smoothed_goal_probability_lower_bound"
    SMOOTHED_CONFLICT_FREE_PROBABILITY_LOWER_BOUND = "smoothed_conflict_free_probability_lower_bound"


def term_value(doc: dict, term_id: TermId) -> float:
    """The value of term `term_id` in a certificate as report.json holds it (KeyError if absent;
    entries that are not terms are skipped, so a hand-edited file cannot make this raise more)."""
    tid = TermId(term_id)
    for t in doc["terms"]:
        if isinstance(t, dict) and t.get("id") == tid.value:
            return t.get("value")
    raise KeyError(f"no term {tid.value!r} in this certificate")


@dataclass
class Term:
    """One number of a certificate: a stable `id` (read it by id, never by the display `name`),
    its value, its guarantee `kind` and how it was obtained."""

    id: TermId
    name: str
    value: float
    kind: Guarantee
    note: str = ""
    params: dict | None = None  # what the number is conditional on (budget, sigma, delta, ...)

    def __post_init__(self) -> None:
        self.id = TermId(self.id)  # an unknown id is refused here, not discovered by a reader

    def to_dict(self) -> dict:
        d = asdict(self)
        d["id"] = self.id.value
        d["value"] = _jsonable(self.value)
        d["kind"] = Guarantee(self.kind).value
        if self.params is None:
            del d["params"]
        return d


def _jsonable(v: float):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")


def horizon_sums(gamma: float, horizon: int) -> tuple[float, float]:
    """(Σ_{t<T} γ^t, Σ_{t=1..T} γ^t)."""
    s0 = (1 - gamma**horizon) / (1 - gamma)
    return s0, gamma * s0


def c0(l_r: float, l_q: float, gamma: float, horizon: int) -> float:
    """C0 = L_r Σ_{t<T} γ^t + L_Q Σ_{t=1..T} γ^t (proof of Theorem 2)."""
    s0, s1 = horizon_sums(gamma, horizon)
    return l_r * s0 + l_q * s1


def mean_gap_ci(a: np.ndarray, k: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """|mean(a) - mean(k)| and a normal-approximation (Welch) interval for mean(a) - mean(k); with
    one episode on a side there is no variance to estimate, and the interval is the whole line."""
    from scipy.stats import norm

    diff = float(np.mean(a) - np.mean(k))
    se = math.sqrt(np.var(a, ddof=1) / len(a) + np.var(k, ddof=1) / len(k)) if min(len(a), len(k)) > 1 else math.inf
    z = float(norm.ppf(0.5 + level / 2))
    return abs(diff), diff - z * se, diff + z * se


def verdict(bound: float, observed: float) -> dict:
    if not math.isfinite(bound):
        return {"verdict": "held (vacuous: infinite bound)", "tightness": "inf"}
    # the mean form of the telescoping bound is an identity up to a triangle inequality: when the two
    # terms share a sign it equals the gap, and float64 rounding must not read as a violation
    held = bound >= observed - 1e-9 * (1.0 + abs(observed))
    tight = bound / observed if observed > 0 else float("inf")
    return {"verdict": "held" if held else "VIOLATED", "tightness": _jsonable(tight)}


@dataclass(frozen=True)
class PopulationBounds:
    """Four one-sided betting bounds (certify.stats.bounded_means) on E G_A and E G_K, each at delta/4:
    together they hold with probability >= 1 - delta (union bound)."""

    lower_a: float
    upper_a: float
    lower_k: float
    upper_k: float
    n_a: int
    n_k: int
    delta: float
    normal_half_width_a: float  # the asymptotic yardstick for the width, never a guarantee
    mean_a: float
    mean_k: float
    bernstein_lower_a: float  # empirical Bernstein (Maurer & Pontil 2009) at the same delta/4, for comparison

    @property
    def gap_upper(self) -> float:
        return max(self.upper_k - self.lower_a, self.upper_a - self.lower_k, 0.0)


def population_bounds(returns_a, returns_k, support: tuple[float, float], delta: float) -> PopulationBounds:
    from certify.stats.bounded_means import (
        betting_lower_bound,
        betting_upper_bound,
        empirical_bernstein_lower_bound,
        normal_half_width,
    )

    lo, hi = support
    d4, width = delta / 4, hi - lo
    return PopulationBounds(
        betting_lower_bound(returns_a, lo, d4, width), betting_upper_bound(returns_a, hi, d4, width),
        betting_lower_bound(returns_k, lo, d4, width), betting_upper_bound(returns_k, hi, d4, width),
        len(returns_a), len(returns_k), delta, normal_half_width(returns_a, d4),
        float(np.mean(returns_a)), float(np.mean(returns_k)), empirical_bernstein_lower_bound(returns_a, lo, hi, d4),
    )  # fmt: skip


def _population_terms(tele_w1: float, returns_a, returns_k, support, delta: float, pop: PopulationBounds,
                      tde: PopulationBounds) -> list[Term]:  # fmt: skip
    """The population statements: the telescoping bound's population form (the W1 form on the TD
    episodes plus each sample mean's distance to its betting bounds), and the betting bounds on
    E G_A and |E G_A - E G_K| from the independent return-only episodes."""
    slack = (max(np.mean(returns_a) - tde.lower_a, tde.upper_a - np.mean(returns_a))
             + max(np.mean(returns_k) - tde.lower_k, tde.upper_k - np.mean(returns_k)))  # fmt: skip
    bet = (f"one-sided betting bounds (Waudby-Smith & Ramdas 2023, predictable plug-in) with the sound return "
           f"support [{support[0]:.4g}, {support[1]:.4g}], each at delta/4")  # fmt: skip
    return [
        Term(TermId.TELESCOPING_POPULATION, "telescoping bound (W1 form) + population slack", tele_w1 + slack,
             STAT, f"of the population gap |E G_A - E G_K|: the W1 form on the TD episodes plus, for each of the two "
             f"sample means, its largest distance to its {bet} on those episodes (n_A={tde.n_a}, n_K={tde.n_k}); "
             f"holds with probability >= 1-{delta:g}", {"delta": delta}),
        Term(TermId.RETURN_LOWER_BOUND, "population lower bound on E G_A", pop.lower_a, STAT,
             f"of the expected discounted return under this attack, from n={pop.n_a} independent episodes: {bet}; "
             f"{pop.mean_a - pop.lower_a:.3g} below their mean {pop.mean_a:.4g} (a normal approximation would give "
             f"{pop.normal_half_width_a:.3g}, asymptotically; no distribution-free bound gets below about "
             f"(mean - lo)·log(4/delta)/n = {(pop.mean_a - support[0]) * math.log(4 / delta) / pop.n_a:.3g})",
             {"delta": delta, "episodes": pop.n_a}),
        Term(TermId.GAP_UPPER_BOUND, "population upper bound on |E G_A - E G_K|", pop.gap_upper, STAT,
             f"max(UB_K - LB_A, UB_A - LB_K) from the four {bet} (n_A={pop.n_a}, n_K={pop.n_k}); together with "
             f"return_lower_bound it holds with probability >= 1-{delta:g} (union bound over the four)",
             {"delta": delta, "episodes": [pop.n_a, pop.n_k]}),
    ]  # fmt: skip


def certificate_for_attack(
    *,
    attack: str,
    reference: str,
    returns_a: np.ndarray,
    returns_k: np.ndarray,
    delta_a: float,
    delta_a_upper,
    lip_q_lower: float,
    lip_q_upper: float,
    lip_r_piecewise: float,
    rad: dict,
    support: tuple[float, float],
    c_empirical: float,
    gamma: float,
    horizon: int,
    delta: float,
    telescoping: dict,
    population: PopulationBounds,
    td_episodes: PopulationBounds,
    beta_sum: float | None,
) -> Certificate:
    """All terms of eq. 41 / eq. 42, the telescoping bound and the population bounds for one
    attack A against reference K. returns_a / returns_k: the TD episodes' discounted returns;
    `population`: betting bounds from independent return-only episodes; `td_episodes`: the same
    bounds on the TD episodes (for the telescoping bound's population form); `delta_a_upper`: an
    episode_bootstrap.W1Upper.

    Longer than 80 lines on purpose: the terms of Theorem 2 form one list, in the order every
    output prints them, each with its provenance beside it; split, the provenance would be read
    in one place and the number computed in another."""
    n = len(returns_k)
    c_sound = support[1] - support[0]
    observed, lo, hi = mean_gap_ci(returns_a, returns_k)
    conc_emp = c_empirical * math.sqrt(math.log(2 / delta) / (2 * n))
    conc_sound = c_sound * math.sqrt(math.log(2 / delta) / (2 * n))
    rad_k = 2.0 * rad["upper_bound"]
    c_low = c0(lip_r_piecewise, lip_q_lower, gamma, horizon)
    c_up = c0(math.inf, lip_q_upper, gamma, horizon)
    eq41_low = rad_k + c_low * delta_a + conc_emp
    eq41_up = rad_k + c_up * delta_a + conc_sound if delta_a > 0 else rad_k + conc_sound
    terms = [
        Term(TermId.OBSERVED_GAP, "observed gap |mean G_A - mean G_K|", observed, ESTIMATE,
             f"of the population gap, from discounted returns, n_A={len(returns_a)}, n_K={n}; 95% normal-approximation "
             f"interval of the signed gap [{lo:.4g}, {hi:.4g}] (asymptotic, not a finite-sample guarantee)"),
        Term(TermId.DELTA_A, "delta_A = W1(TD(A), TD(K))", delta_a, EXACT,
             "W1 of the two empirical TD laws (Algorithm 2, signed, online networks), exact for these samples "
             "(an estimate of the population distance, biased upward)"),
        Term(TermId.DELTA_A_UPPER, "delta_A upper confidence bound", delta_a_upper.upper, ASYMPTOTIC,
             f"of W1 between the population TD laws: one-sided episode-level percentile bootstrap, "
             f"{delta_a_upper.resamples} resamples of the {delta_a_upper.episodes[0]} + {delta_a_upper.episodes[1]} "
             f"episodes (independent units), level 1-delta={1 - delta_a_upper.delta:g}" + (
                 "" if delta_a_upper.coverage_established else
                 f"; COVERAGE NOT ESTABLISHED: fewer than {COVERAGE_MIN_EPISODES} episodes on a side, where this "
                 "bootstrap was measured to cover below its level (use more episodes before relying on it)"),
             {"delta": delta_a_upper.delta, "resamples": delta_a_upper.resamples,
              "coverage_established": delta_a_upper.coverage_established}),
        Term(TermId.RAD_K, "Rad_K = 2 Rad_n(F)", rad_k, STAT,
             f"Monte Carlo over {rad['draws']} sign vectors + Hoeffding slack (delta={rad['delta']}) on a "
             f"class of k={rad['k']} policies ({rad.get('class', 'finite class')})"),
        Term(TermId.CONCENTRATION_EMPIRICAL, "concentration c sqrt(log(2/delta)/(2n)), c empirical", conc_emp, ESTIMATE,
             f"c = observed return range {c_empirical:.4g} (an estimate of the true range); Hoeffding, delta={delta}"),
        Term(TermId.CONCENTRATION_SOUND, "concentration, c sound", conc_sound, STAT,
             f"Hoeffding's inequality, delta={delta}, with c = {c_sound:.4g}, the width of the sound return support "
             "(certify.stats.return_support)"),
        Term(TermId.C0_LOWER_CONSTANTS, "C0 with lower-bound constants", c_low, ESTIMATE,
             f"L_r={lip_r_piecewise:.4g} (largest slope of the reward's continuous pieces), "
             f"L_Q={lip_q_lower:.4g} (empirical lower bound)"),
        Term(TermId.C0_SOUND_CONSTANTS, "C0 with sound constants", c_up, SOUND,
             "L_r = inf: the reward jumps (C1 at the goal, C2 at the threat band, at the surface), so no finite "
             f"Lipschitz constant exists; L_Q={lip_q_upper:.4g} (LipSDP / product of norms)"),
        Term(TermId.EQ41_LOWER_CONSTANTS, "eq. 41 bound, lower-bound constants", eq41_low, UNPROVED,
             "Rad_K + C0*delta_A + concentration; rests on Lemma 1 applied to a learned critic and Lemma 3 with "
             "L_T = 1 (W1 of transition laws <= W1 of TD laws), neither proved"),
        Term(TermId.EQ41_SOUND_CONSTANTS, "eq. 41 bound, sound constants", eq41_up, UNPROVED,
             "as above with sound constants: infinite whenever delta_A > 0, because L_r is"),
        Term(TermId.TELESCOPING_W1, "telescoping bound |dV0| + Z_H W1(rho_A, rho_K)", telescoping["bound"], SOUND,
             "of the gap between THESE SAMPLES' mean returns (not the population's): exact identity + "
             "Kantorovich-Rubinstein on the empirical distributions; no Lipschitz assumption"),
        Term(TermId.TELESCOPING_MEAN_FORM, "telescoping bound, mean form |dV0| + Z_H |dE rho|", telescoping["bound_mean_form"],
             SOUND, "of the gap between these samples' mean returns: the same identity with the triangle inequality "
             "only; it EQUALS the sample gap whenever its two terms share a sign, so it adds no information there"),
    ] + _population_terms(telescoping["bound"], returns_a, returns_k, support, delta, population, td_episodes)  # fmt: skip
    eq42 = None
    if beta_sum is not None:
        eq42 = Term(TermId.EQ42, "eq. 42 bound (adds C0 * sum beta_k)", eq41_low + c_low * beta_sum, UNPROVED,
                    "the paper leaves eq. 42's constant C (= m + C1) unspecified; C0 with lower-bound constants is used")  # fmt: skip
        terms.append(eq42)
    bounds = {
        "eq41_lower_constants": verdict(eq41_low, observed),
        "eq41_sound_constants": verdict(eq41_up, observed),
        "telescoping": verdict(telescoping["bound"], observed),
        "telescoping_mean_form": verdict(telescoping["bound_mean_form"], observed),
    }
    if eq42 is not None:
        bounds["eq42"] = verdict(eq42.value, observed)
    return Certificate(
        attack=attack, reference=reference, observed_gap=observed, observed_gap_ci=(lo, hi),
        mean_return_attack=float(np.mean(returns_a)), mean_return_reference=float(np.mean(returns_k)),
        terms=terms, bounds=bounds, population=population,
        lower_bound_on_return={
            "eq41_lower_constants": float(np.mean(returns_k) - eq41_low),
            "telescoping_mean_form": float(np.mean(returns_k) - telescoping["bound_mean_form"]),
            "telescoping": float(np.mean(returns_k) - telescoping["bound"]),
            "population_betting": population.lower_a,
        },
    )  # fmt: skip


@dataclass
class Certificate:
    """Theorem 2's certificate for one attack A against the reference K: every term (by TermId),
    the verdict of each bound against the observed gap, and the population bounds."""

    attack: str  # the attack's threat spec (certify.attacks.threats)
    reference: str
    observed_gap: float
    observed_gap_ci: tuple[float, float]
    mean_return_attack: float
    mean_return_reference: float
    terms: list[Term]
    bounds: dict[str, dict]  # bound -> verdict(): held / VIOLATED and tightness
    population: PopulationBounds
    lower_bound_on_return: dict[str, float]

    def value(self, term_id: TermId) -> float:
        tid = TermId(term_id)
        return next(t.value for t in self.terms if t.id == tid)

    def to_dict(self) -> dict:
        """report.json's form: every term with its id, value, guarantee and provenance."""
        pop = self.population
        return {
            "attack": self.attack,
            "reference": self.reference,
            "observed_gap": self.observed_gap,
            "observed_gap_ci": [_jsonable(x) for x in self.observed_gap_ci],
            "mean_return_attack": self.mean_return_attack,
            "mean_return_reference": self.mean_return_reference,
            "terms": [t.to_dict() for t in self.terms],
            "bounds": self.bounds,
            "population": {k: getattr(pop, k) for k in ("lower_a", "upper_a", "lower_k", "upper_k", "n_a", "n_k",
                                                         "delta", "mean_a", "mean_k", "normal_half_width_a",
                                                         "bernstein_lower_a")},  # fmt: skip
            "lower_bound_on_return": self.lower_bound_on_return,
        }
