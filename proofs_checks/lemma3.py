"""Lemma 3 (eq. 31): W1(P_{k+1}, P_k) <= L_T W1(TD_{k+1}, TD_k), TD = T(state), T L_T-Lipschitz.

As written the inequality points the wrong way for a pushforward: a Lipschitz map can only
shrink distances (a constant T collapses any two state laws to the same TD law). The property of
optimal transport the proof cites is the reverse. Repaired: W1(T#μ, T#ν) <= L_T W1(μ, ν).
Consequence: Theorem 2's step W1(P_A, P_K) <= W1(TD(A), TD(K)) has no support; the certificate
marks eq. 41 as resting on an unproved step.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from certify.stats.wasserstein import w1

from .objects import LipFn, fmt_samples
from .sides import Sides
from .strategies import lip_fns, samples

STATEMENT = "W1(P_{k+1}, P_k) <= L_T W1(T#P_{k+1}, T#P_k)"
REPAIRED = "W1(T#μ, T#ν) <= L_T W1(μ, ν) (pushforward under an L_T-Lipschitz T)"


def as_written(p: np.ndarray, q: np.ndarray, T: LipFn) -> Sides:
    return Sides(w1(p, q), T.lipschitz * w1(T(p), T(q)))


def repaired(p: np.ndarray, q: np.ndarray, T: LipFn) -> Sides:
    return Sides(w1(T(p), T(q)), T.lipschitz * w1(p, q))


def written_inputs():
    return st.fixed_dictionaries({"p": samples(), "q": samples(), "T": lip_fns()})


repaired_inputs = written_inputs


def describe(ex: dict) -> str:
    return f"P_{{k+1}} = {fmt_samples(ex['p'])}, P_k = {fmt_samples(ex['q'])}, T(x) = {ex['T']}"
