"""Lemma 4 (eq. 32): d(Φ_k, Φ_{k+1}) <= W1(P_k, P_{k+1}), P_k the next-state law from Φ_k.

As written it fails whenever two different states lead to the same next-state law (the proof
replaces E d(Φ', Φ_k) by 0 and E d(Φ', Φ_{k+1}) by d(Φ_{k+1}, Φ_k), "≈"). Repaired, by the
triangle inequality through any coupling: d(x, y) <= W1(P_x, P_y) + E_{P_x} d(X', x) + E_{P_y} d(Y', y),
with equality-free slack from how far the next state moves.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from certify.stats.wasserstein import w1

from .objects import fmt_samples
from .sides import Sides
from .strategies import coords, samples

STATEMENT = "d(Φ_k, Φ_{k+1}) <= W1(P_k, P_{k+1})"
REPAIRED = "d(x, y) <= W1(P_x, P_y) + E_{P_x} d(X', x) + E_{P_y} d(Y', y)"


def as_written(x: float, y: float, px: np.ndarray, py: np.ndarray) -> Sides:
    return Sides(abs(x - y), w1(px, py))


def repaired(x: float, y: float, px: np.ndarray, py: np.ndarray) -> Sides:
    return Sides(abs(x - y), w1(px, py) + float(np.mean(np.abs(px - x))) + float(np.mean(np.abs(py - y))))


def written_inputs():
    return st.fixed_dictionaries({"x": coords, "y": coords, "px": samples(), "py": samples()})


repaired_inputs = written_inputs


def describe(ex: dict) -> str:
    return f"Φ_k = {ex['x']:g}, Φ_{{k+1}} = {ex['y']:g}, P_k = {fmt_samples(ex['px'])}, P_{{k+1}} = {fmt_samples(ex['py'])}"
