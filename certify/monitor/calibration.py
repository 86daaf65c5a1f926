"""Thresholds for a detector from the per-episode maxima of its statistic on n clean calibration
episodes (an alarm is raised when the statistic EXCEEDS the threshold). Two rules, each the k-th
smallest maximum for its own k, each named by the guarantee it gives:

- `conformal_threshold` (marginal): k = ceil((n + 1)(1 - α)). For a new clean episode
  exchangeable with the calibration ones, P(false alarm) <= α, where P is over the calibration
  draw AND the new episode: right on average over calibrations, while a given calibration's own
  false-alarm rate exceeds α about half the time (measured: bench/monitor_calibration.py).
- `pac_threshold` (training-conditional, Vovk 2012): the least k with
  P(Binomial(n, 1 - α) <= k - 1) >= 1 - δ. Then with probability >= 1 - δ over the calibration
  draw, the threshold's false-alarm rate per new clean episode is <= α. Why: for i.i.d. maxima with
  law F, P(F̄(m_(k)) > α) = P(fewer than k of n maxima fall below the (1 - α)-quantile) for a
  continuous F, and ties only lower the rate of strict exceedance.

Both are O(n log n) (a sort) plus, for the PAC rule, O(n) binomial terms.
"""

from __future__ import annotations

import math

import numpy as np

RULES = ("pac", "conformal")


def _sorted(maxima, false_alarm: float) -> np.ndarray:
    if not 0 < false_alarm < 1:
        raise ValueError(f"the false-alarm rate must be in (0, 1), got {false_alarm!r}")
    return np.sort(np.asarray(maxima, dtype=np.float64).reshape(-1))


def conformal_threshold(clean_maxima, false_alarm: float) -> dict:
    """The split-conformal order statistic (marginal guarantee). Needs n >= 1/α - 1 episodes."""
    m = _sorted(clean_maxima, false_alarm)
    n = m.size
    k = math.ceil((n + 1) * (1 - false_alarm))
    if k > n:
        raise ValueError(f"{n} clean episodes cannot certify a false-alarm rate of {false_alarm:g}: "
                         f"need at least {episodes_needed('conformal', false_alarm)}")  # fmt: skip
    return {"threshold": float(m[k - 1]), "k": k, "n": n, "false_alarm": false_alarm, "rule": "conformal",
            "guarantee": f"statistical, marginal (conformal order statistic, k={k} of n={n}): P(false alarm per "
                         f"clean episode) <= {false_alarm:g} on average over calibration draws"}  # fmt: skip


def pac_k(n: int, false_alarm: float, delta: float) -> int | None:
    """The least k in 1..n with P(Binomial(n, 1 - α) <= k - 1) >= 1 - δ (None: no k <= n)."""
    from scipy.stats import binom

    if not 0 < delta < 1:
        raise ValueError(f"the confidence δ must be in (0, 1), got {delta!r}")
    cdf = binom.cdf(np.arange(n), n, 1.0 - false_alarm)  # cdf[j] = P(B <= j), j = k - 1
    ok = np.flatnonzero(cdf >= 1.0 - delta)
    return int(ok[0]) + 1 if ok.size else None


def pac_threshold(clean_maxima, false_alarm: float, delta: float = 0.05) -> dict:
    """The training-conditional order statistic: false alarms <= α with probability >= 1 - δ over
    the calibration draw. Needs n >= log δ / log(1 - α) episodes."""
    m = _sorted(clean_maxima, false_alarm)
    n = m.size
    k = pac_k(n, false_alarm, delta)
    if k is None:
        raise ValueError(f"{n} clean episodes cannot certify a false-alarm rate of {false_alarm:g} with confidence "
                         f"{1 - delta:g}: need at least {episodes_needed('pac', false_alarm, delta)}")  # fmt: skip
    return {"threshold": float(m[k - 1]), "k": k, "n": n, "false_alarm": false_alarm, "delta": delta, "rule": "pac",
            "guarantee": f"statistical, training-conditional (binomial order statistic, k={k} of n={n}): with "
                         f"probability >= {1 - delta:g} over the calibration episodes, P(false alarm per clean "
                         f"episode) <= {false_alarm:g}"}  # fmt: skip


def episodes_needed(rule: str, false_alarm: float, delta: float = 0.05) -> int:
    """The fewest calibration episodes the rule can certify α with (and δ, for the PAC rule)."""
    if rule == "conformal":
        return math.ceil(1 / false_alarm - 1)
    return math.ceil(math.log(delta) / math.log1p(-false_alarm))


def threshold(rule: str, clean_maxima, false_alarm: float, delta: float = 0.05) -> dict:
    if rule == "pac":
        return pac_threshold(clean_maxima, false_alarm, delta)
    if rule == "conformal":
        return conformal_threshold(clean_maxima, false_alarm)
    raise ValueError(f"unknown threshold rule {rule!r} (known: {', '.join(RULES)})")
