"""Lemma 1 (eq. 29): |E_{P_{k+1}} Q_{k+1} - E_{P_k} Q_k| <= L_Q W1(P_{k+1}, P_k).

As written the two expectations are of DIFFERENT functions Q_{k+1}, Q_k: with P_{k+1} = P_k the
right side is 0 while Q_{k+1} - Q_k can be any constant. The proof (Kantorovich-Rubinstein)
needs one function. Repaired: |E_P Q - E_{P'} Q| <= L_Q W1(P, P') for one L_Q-Lipschitz Q, or,
for two functions, |E_P Q1 - E_{P'} Q2| <= L W1(P, P') + sup |Q1 - Q2| (on the supports).
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from certify.stats.wasserstein import w1

from .objects import LipFn, fmt_samples
from .sides import Sides
from .strategies import lip_fns, samples

STATEMENT = "|E_{P_{k+1}} Q_{k+1} - E_{P_k} Q_k| <= L_Q W1(P_{k+1}, P_k)"
REPAIRED = "|E_P Q - E_{P'} Q| <= L_Q W1(P, P') for one L_Q-Lipschitz Q (Kantorovich-Rubinstein)"


def as_written(p: np.ndarray, q: np.ndarray, f_next: LipFn, f_prev: LipFn) -> Sides:
    lq = max(f_next.lipschitz, f_prev.lipschitz)
    return Sides(abs(float(f_next(p).mean() - f_prev(q).mean())), lq * w1(p, q))


def repaired(p: np.ndarray, q: np.ndarray, f: LipFn) -> Sides:
    return Sides(abs(float(f(p).mean() - f(q).mean())), f.lipschitz * w1(p, q))


def written_inputs():
    return st.fixed_dictionaries({"p": samples(), "q": samples(), "f_next": lip_fns(), "f_prev": lip_fns()})


def repaired_inputs():
    return st.fixed_dictionaries({"p": samples(), "q": samples(), "f": lip_fns()})


def describe(ex: dict) -> str:
    return (f"P_{{k+1}} = {fmt_samples(ex['p'])}, P_k = {fmt_samples(ex['q'])}, Q_{{k+1}}(x) = {ex['f_next']}, "
            f"Q_k(x) = {ex['f_prev']}")  # fmt: skip
