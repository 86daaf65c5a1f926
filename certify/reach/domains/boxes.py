"""Plain interval arithmetic as a verifier domain: every value a box (certify.reach.interval), no
dependency kept between them. The trivial version of each strategy method: no pieced join (a box
is its own pieces' hull), nothing to move or reduce; under a rate cap the bias is not part of the
state (a box cannot carry the cancellation P + (q - P) = q), so the position starts in the
compatible true starts P0(Q) and each step's bias is a fresh box, a superset of the threat."""

from __future__ import annotations

import numpy as np

from ..domain import Domain, register
from ..interval import Interval, round_down, round_up
from ..threat import compatible_starts


class IntervalDomain(Domain):
    name = "interval"
    summary = "plain interval arithmetic (no dependencies kept; cheapest, widest)"

    def start(self, sc, lo, hi):
        box = Interval(np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64))
        if not sc.bias_memory:
            return box, None
        return compatible_starts(sc, box.lo, box.hi), None

    def actor(self, bounds, perceived: Interval, centre, vel, splits: int) -> Interval:
        return bounds.bounds(perceived, centre, vel).clip(-1.0, 1.0)

    def tighter(self, a: Interval, b: Interval) -> Interval:
        return Interval(np.maximum(a.lo, b.lo), np.minimum(a.hi, b.hi))

    def gathered(self, parts: list, B: int, nv: int) -> list[Interval]:
        return Interval.gathered(parts, B, nv)

    # -- a row's state for the set-splitting verifier: (lo, hi) per part ---------------------------
    def row_state(self, values: tuple, i: int) -> tuple:
        return tuple(None if v is None else (v.lo[i].copy(), v.hi[i].copy()) for v in values)

    def pack(self, states: list[tuple]) -> tuple:
        return tuple(None if states[0][j] is None else
                     Interval(np.stack([s[j][0] for s in states]), np.stack([s[j][1] for s in states]))
                     for j in range(len(states[0])))  # fmt: skip

    def split(self, state: tuple) -> tuple[tuple, tuple]:
        """The position's box bisected along its widest coordinate (both halves share the float
        midpoint, so they cover it exactly); the other parts stay whole (a product of boxes)."""
        (lo, hi), *rest = state
        d = int(np.argmax(hi - lo))
        m = 0.5 * (lo[d] + hi[d])
        b1, a2 = hi.copy(), lo.copy()
        b1[d], a2[d] = m, m
        return ((lo.copy(), b1), *rest), ((a2, hi.copy()), *rest)

    def start_box(self, sc, state: tuple) -> tuple[np.ndarray, np.ndarray]:
        """The leaf's start box in split_box's space: its true starts, or under a rate cap the
        perceived starts they allow (P ⊕ [-β, β] within the perceived start box: a cover)."""
        lo, hi = state[0]
        if not sc.bias_memory:
            return lo, hi
        p_lo, p_hi = sc.start_box()
        return np.maximum(round_down(lo - sc.beta), round_down(p_lo - sc.beta)), np.minimum(
            round_up(hi + sc.beta), round_up(p_hi + sc.beta)
        )


INTERVAL = register(IntervalDomain())
