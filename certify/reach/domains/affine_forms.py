"""Affine arithmetic as a verifier domain (certify.reach.affine): values that share noise symbols,
so the dependencies between the position, the bias and each step's terms are kept. Its strategy:
the start box on fresh symbols (under a rate cap q ∈ Q and P ∈ P0(Q), b = q - P, so P + b = q
exactly: certify.reach.threat), the actor by CROWN on sub-boxes (certify.reach.actor_bounds), the
step also bounded on pieces and joined (certify.reach.pieces), each step's own error put on fresh
symbols, and Girard's order reduction to `keep` symbols after every step
(certify.reach.order_reduction). For the set-splitting verifier a row's state is (c, G) per part,
split exactly on the symbol that weighs most in what drives the loop (certify.reach.tree)."""

from __future__ import annotations

import numpy as np

from ..affine import Aff, Symbols
from ..domain import Domain, register
from ..interval import Interval
from ..order_reduction import reduce_order
from ..pieces import narrower, pieced_step
from ..step_interval import put_rows
from ..threat import compatible_starts

KEEP_SYMBOLS = 48  # affine symbols kept after each step (Girard's order reduction)
SMALL_PERCEIVED = 0.05  # a perceived box narrower than this everywhere: one CROWN box (AffineDomain.actor)


class AffineDomain(Domain):
    name = "affine"
    summary = "affine arithmetic with order reduction (dependencies kept; the default)"

    def __init__(self, keep: int = KEEP_SYMBOLS) -> None:
        self.keep = keep

    def start(self, sc, lo, hi):
        box = Interval(np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64))
        sym = Symbols()
        if not sc.bias_memory:
            return Aff.from_interval(box, sym), None
        starts = compatible_starts(sc, box.lo, box.hi)
        q = Aff.from_interval(box, sym)
        pos = Aff.from_interval(starts, sym)
        return pos, q - pos

    def actor(self, bounds, perceived: Aff, centre, vel, splits: int) -> Aff:
        """The action over each row's perceived set (ActorBounds.affine), on splits³ CROWN
        sub-boxes, except on the rows whose perceived box is narrower than SMALL_PERCEIVED in every
        coordinate: there CROWN on the box itself (on the DDPG's 0.025-wide constant-bias boxes it
        was faster and certified no fewer steps: issue 13's notes). Decided row by row, so a row's
        bound does not depend on its batch; a mixed batch bounds its wide rows twice (the one-box
        bound, 1/splits³ of the work, then replaced)."""
        small = (perceived.hi - perceived.lo).max(axis=1) < SMALL_PERCEIVED
        if splits <= 1 or np.all(small):
            return bounds.affine(perceived, centre, vel, splits=1)
        if not np.any(small):
            return bounds.affine(perceived, centre, vel, splits=splits)
        wide = np.flatnonzero(~small)
        return put_rows(bounds.affine(perceived, centre, vel, splits=1), wide,
                        bounds.affine(perceived[wide], centre, vel, splits=splits))  # fmt: skip

    def joined(self, on_pieces, perceived: Aff, prev: Aff | None, pieces: int, prev_pieces: int) -> Aff | None:
        return pieced_step(on_pieces, perceived, prev, pieces, prev_pieces) if pieces > 1 else None

    def tighter(self, a: Aff, b: Aff) -> Aff:
        return narrower(a, b)

    def remainder(self, step: Aff) -> Aff:
        """The step's own error on fresh symbols, so that the next position and the step share it."""
        return Aff(step.c, step.G, np.zeros_like(step.d), step.sym, step.cols)._with_fresh(step.d)

    def reduce(self, values: list) -> list:
        return reduce_order(values, self.keep)

    def gathered(self, parts: list, B: int, nv: int) -> list[Aff]:
        return Aff.gathered(parts, B, nv)

    # -- a row's state for the set-splitting verifier: (c (3,), G (3, n)) per part -----------------
    def row_state(self, values: tuple, i: int) -> tuple:
        """Row i of each value as (c, G) on its Symbols' n columns (d is 0 after reduce_order)."""
        n = values[0].sym.n
        return tuple(None if v is None else (v.c[i], v._pad(n)[i]) for v in values)

    def pack(self, states: list[tuple]) -> tuple:
        n = max(s[0][1].shape[1] for s in states)
        sym = Symbols()
        sym.n = n

        def stack(parts):
            c = np.stack([p[0] for p in parts])
            G = np.stack([np.pad(p[1], ((0, 0), (0, n - p[1].shape[1]))) for p in parts])
            return Aff(c, G, np.zeros(c.shape), sym)

        return tuple(None if states[0][j] is None else stack([s[j] for s in states]) for j in range(len(states[0])))

    def split(self, state: tuple) -> tuple[tuple, tuple]:
        """Two states halving the symbol that weighs most in the perceived position (P + b, or P
        without a bias state) and the previous displacement: its range [-1, 1] becomes [-1, 0] and
        [0, 1] (c ± g/2 with g/2, an exact split); every part is halved on that symbol, each with
        its own rounding columns (zeros in the others)."""
        pos, prev, bias = state
        n = pos[1].shape[1]
        drive = pos[1] if bias is None else pos[1] + bias[1]
        score = np.abs(drive).sum(axis=0) + (np.abs(prev[1]).sum(axis=0) if prev is not None else 0.0)
        j = int(np.argmax(score))
        present = [i for i, v in enumerate(state) if v is not None]
        out = []
        for side in (-1.0, 1.0):
            half = [None, None, None]
            for blk, i in enumerate(present):  # columns: [symbols | one rounding block per part]
                c, G = _half(state[i], j, side)
                R = np.zeros((3, 3 * len(present)))
                R[:, 3 * blk : 3 * blk + 3] = G[:, n:]
                half[i] = (c, np.concatenate([G[:, :n], R], axis=1))
            out.append(tuple(half))
        return out[0], out[1]

    def start_box(self, sc, state: tuple) -> tuple[np.ndarray, np.ndarray]:
        """A leaf's start box: its true position's at step 0, or its perceived one (P + b, rounded
        outward) under a rate cap, the space verify.json names."""
        (c, G), _, bias = state
        sym = Symbols()
        sym.n = G.shape[1]
        pos = Aff(c[None], G[None], np.zeros((1, 3)), sym)
        if bias is None:
            box = pos.interval()
        else:
            bc, bG = bias
            box = (pos + Aff(bc[None], bG[None], np.zeros((1, 3)), sym)).interval()
        return box.lo[0], box.hi[0]


def _half(v: tuple[np.ndarray, np.ndarray], j: int, side: float) -> tuple[np.ndarray, np.ndarray]:
    """(c + side·g/2, G with g/2 in column j), g = G[:, j], and one more column per coordinate
    holding the rounding error of the new centre (g/2 is exact: a power-of-two scaling)."""
    c, G = v
    g = G[:, j] * 0.5
    c2 = c + side * g
    G2 = G.copy()
    G2[:, j] = g
    err = np.abs(c2) * 2.0**-52 + 1e-300  # |fl(c + s·g) - (c + s·g)| <= 2^-53 |result|, and underflow
    return c2, np.concatenate([G2, np.diag(err)], axis=1)


AFFINE = register(AffineDomain())
