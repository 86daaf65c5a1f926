"""Lemma 2 (eq. 30): |Q_{k+1}(Φ_{k+1}) - Q_k(Φ_k)| <= L_Q d(Φ_{k+1}, Φ_k).

As written it compares two different functions at two points: with Φ_{k+1} = Φ_k the right side
is 0 whatever Q_{k+1} - Q_k is. Repaired: |Q(x) - Q(y)| <= L_Q d(x, y) for one L_Q-Lipschitz Q
(which is Assumption 2 itself), or with two functions, + sup |Q_{k+1} - Q_k|.
"""

from __future__ import annotations

from hypothesis import strategies as st

from .objects import LipFn
from .sides import Sides
from .strategies import coords, lip_fns

STATEMENT = "|Q_{k+1}(Φ_{k+1}) - Q_k(Φ_k)| <= L_Q d(Φ_{k+1}, Φ_k)"
REPAIRED = "|Q(x) - Q(y)| <= L_Q d(x, y) for one L_Q-Lipschitz Q (+ sup|Q_{k+1} - Q_k| for two)"


def as_written(x: float, y: float, f_next: LipFn, f_prev: LipFn) -> Sides:
    lq = max(f_next.lipschitz, f_prev.lipschitz)
    return Sides(abs(float(f_next(x) - f_prev(y))), lq * abs(x - y))


def repaired(x: float, y: float, f: LipFn) -> Sides:
    return Sides(abs(float(f(x) - f(y))), f.lipschitz * abs(x - y))


def written_inputs():
    return st.fixed_dictionaries({"x": coords, "y": coords, "f_next": lip_fns(), "f_prev": lip_fns()})


def repaired_inputs():
    return st.fixed_dictionaries({"x": coords, "y": coords, "f": lip_fns()})


def describe(ex: dict) -> str:
    return f"Φ_{{k+1}} = {ex['x']:g}, Φ_k = {ex['y']:g}, Q_{{k+1}}(x) = {ex['f_next']}, Q_k(x) = {ex['f_prev']}"
