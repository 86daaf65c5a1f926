"""eq. 17: |r^{ε_k} - r^{ε_{k+1}}| <= -L_r d(Φ_{ε_k}, Φ_{ε_{k+1}}) <= 0.

As written the right side is never positive, so it forces every two rewards to be equal: any
reward that changes at all violates it. It merges Assumption 1 (rewards do not increase with ε)
with a Lipschitz bound and keeps the sign of the former. Repaired: |r(x) - r(y)| <= L_r d(x, y)
for an L_r-Lipschitz reward (and, separately, r^{ε_{k+1}} - r^{ε_k} <= 0 under Assumption 1).
The toolkit's own reward is not Lipschitz at all (it jumps), which the certificate reports.
"""

from __future__ import annotations

from hypothesis import strategies as st

from .objects import LipFn
from .sides import Sides
from .strategies import coords, lip_fns

STATEMENT = "|r^{ε_k} - r^{ε_{k+1}}| <= -L_r d(Φ_{ε_k}, Φ_{ε_{k+1}})"
REPAIRED = "|r(x) - r(y)| <= L_r d(x, y) for an L_r-Lipschitz reward"


def as_written(x: float, y: float, r: LipFn) -> Sides:
    return Sides(abs(float(r(x) - r(y))), -r.lipschitz * abs(x - y))


def repaired(x: float, y: float, r: LipFn) -> Sides:
    return Sides(abs(float(r(x) - r(y))), r.lipschitz * abs(x - y))


def written_inputs():
    return st.fixed_dictionaries({"x": coords, "y": coords, "r": lip_fns()})


repaired_inputs = written_inputs


def describe(ex: dict) -> str:
    return f"Φ_εk = {ex['x']:g}, Φ_εk+1 = {ex['y']:g}, r(x) = {ex['r']}"
