"""Receiver noise and a late onset in the threat of `certify verify`: the stated threat, the
offset set the verifier checks (a superset of it, so a certificate for the set holds for the
threat), and the probability that the receiver's Gaussian noise leaves its box.

The perceived position is P + b_t + n_t: b_t the attacker's bias (||b_t||∞ <= β, with a rate cap
||b_t - b_(t-1)||∞ <= ρ when given: ρ = 0 one constant bias; plus a wander ||e_t||∞ <= w free at
every step when given: certify.reach.threat), n_t the receiver's noise, i.i.d. N(0, σ²) per
coordinate and step. With ||n_t||∞ <= kσ at every step the total offset o_t = b_t + n_t is the
bias set with its wander raised to w + kσ: exactly the sum of the two sets (the noise is one more
free term at every step), where an earlier version checked the looser ||o_t||∞ <= β + kσ,
||o_t - o_(t-1)||∞ <= ρ + 2kσ, which under a constant bias let the offset walk 2kσ per step. By a
union bound over the 3(H + 1) coordinate draws of an episode, P(some |n_ti| > kσ) <= p for
k = Φ⁻¹(1 - p / (6(H + 1))): the certificate then reads "with probability >= 1 - p over the
receiver's noise, for every bias sequence in the set". A late onset (b = 0 until an unknown step,
then any sequence of the set) changes the bias's memory part by at most β per coordinate at its
onset, so it lies in the set with the rate cap raised to max(ρ, β) (a rate cap of 2β or more, or
none, is every sequence already).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .interval import round_up


def noise_multiple(p: float, horizon: int) -> float:
    """k with P(max over 3(H + 1) N(0, 1) draws of |z| > k) <= p by the union bound (exact
    Gaussian tail, scipy's inverse survival function, rounded up)."""
    from scipy.stats import norm

    if not (0 < p < 1) or horizon < 1:
        raise ValueError(f"the noise probability must lie in (0, 1) and the horizon be >= 1, got {p!r}, {horizon!r}")
    return float(round_up(norm.isf(p / (6 * (horizon + 1)))))


@dataclass(frozen=True)
class VerifyThreat:
    """The stated threat: the attacker's bias set, the receiver's noise level and the probability
    allowed for it to leave its box, and whether the bias may start late."""

    beta: float
    bias_rate: float | None = None
    noise_sigma: float = 0.0
    noise_p: float = 1e-3
    late_onset: bool = False
    wander: float = 0.0  # ||e_t||∞ <= wander, free at every step, on top of the (β, ρ) set

    def checked_set(self, horizon: int) -> tuple[float, float | None, float]:
        """(β', ρ', w') of the offset set the verifier checks: a superset of every perceived
        offset the threat allows (with probability >= 1 - p when there is noise)."""
        beta, rate, wander = self.beta, self.bias_rate, self.wander
        if self.late_onset and rate is not None and rate < beta:
            rate = beta
        if self.noise_sigma > 0:
            wander = float(round_up(wander + noise_multiple(self.noise_p, horizon) * self.noise_sigma))
        return beta, rate, wander

    def statement(self, horizon: int) -> dict:
        """What a certificate for the checked set says about this threat, for verify.json."""
        beta, rate, wander = self.checked_set(horizon)
        out = {"bias": self.beta, "bias_rate": self.bias_rate, "wander": self.wander, "late_onset": self.late_onset,
               "checked_set": {"beta": beta, "bias_rate": rate, "wander": wander}}  # fmt: skip
        if self.noise_sigma > 0:
            k = noise_multiple(self.noise_p, horizon)
            out["receiver_noise"] = {
                "sigma": self.noise_sigma, "k": k, "p": self.noise_p,
                "rule": f"k = Φ⁻¹(1 - p / (6(H + 1))) = {k:.4g}: a union bound over the 3(H + 1) = {3 * (horizon + 1)} "
                        "coordinate draws of an episode",
                "guarantee": f"with probability >= 1 - {self.noise_p:g} over the receiver's noise (statistical: the "
                             "union bound on exact Gaussian tails), for every bias sequence of the threat",
            }  # fmt: skip
        else:
            out["receiver_noise"] = None
        return out


def exceed_probability(k: float, horizon: int) -> float:
    """The union bound itself: 3(H + 1)·P(|z| > k) for z ~ N(0, 1) (what noise_multiple inverts)."""
    return 3 * (horizon + 1) * math.erfc(k / math.sqrt(2))
