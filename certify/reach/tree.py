"""Splitting the reachable set where it is lost, not only the start box.

`verify_tree` propagates rows (affine states: certify.reach.affine, order-reduced after every
step) step by step. Where a row fails at step f (the clearance bound reaches 0, or a piece cannot
be bounded), it goes back to its own state at step max(0, f - lookback) and bisects it along the
symbol with the largest total |coefficient| over the position and the previous displacement: the
symbol's range [-1, 1] becomes [-1, 0] and [0, 1], i.e. c ± g/2 with g/2, an exact split of the
set. A symbol of a state after step 0 carries the start box, the biases of the earlier steps and
the folded errors, so this splits the bias set too. Widest-first within `max_splits`.

Soundness is the verifier's: each row's boxes contain every state its symbol set can reach, the
rows' sets cover the start box times every bias sequence, and a step's boxes are the union over
the rows alive there (ancestors' boxes included).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .actor_bounds import ActorBounds
from .affine import Aff, Symbols, reduce_order
from .interval import Interval
from .scenario import Scenario
from .step_interval import Unbounded
from .verifier import KEEP_SYMBOLS, PIECES, Run, Verification, chunk_rows, clearance_lower, step_sets


@dataclass
class _Row:
    k: int  # the step of its current state, history[-1]
    boxes: list  # (lo, hi, clearance) at steps 0..k
    history: list  # (pos, prev) at steps 0..k: the position's (c (3,), G (3, n)) and the previous
    #                displacement's on the same symbols (None at step 0)

    @property
    def pos(self) -> tuple[np.ndarray, np.ndarray]:
        return self.history[-1][0]

    @property
    def prev(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.history[-1][1]


def _pack(rows: list[_Row]) -> tuple[Aff, Aff | None]:
    n = max(r.pos[1].shape[1] for r in rows)
    sym = Symbols()
    sym.n = n

    def stack(parts):
        c = np.stack([p[0] for p in parts])
        G = np.stack([np.pad(p[1], ((0, 0), (0, n - p[1].shape[1]))) for p in parts])
        return Aff(c, G, np.zeros(c.shape), sym)

    prev = None if rows[0].prev is None else stack([r.prev for r in rows])
    return stack([r.pos for r in rows]), prev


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


def _split(row: _Row, at: int) -> list[_Row]:
    """Two rows from `row`'s state at step `at`, halving its widest symbol (the position's and the
    previous displacement's rounding columns are their own: zeros in the other)."""
    pos, prev = row.history[at]
    score = np.abs(pos[1]).sum(axis=0) + (np.abs(prev[1]).sum(axis=0) if prev is not None else 0.0)
    j = int(np.argmax(score))
    out = []
    for side in (-1.0, 1.0):
        c, G = _half(pos, j, side)
        pv = None
        if prev is not None:
            pc, pG = _half(prev, j, side)
            n = pos[1].shape[1]
            G = np.concatenate([G, np.zeros((3, 3))], axis=1)  # [symbols | pos rounding | prev rounding]
            pG = np.concatenate([pG[:, :n], np.zeros((3, 3)), pG[:, n:]], axis=1)
            pv = (pc, pG)
        out.append(_Row(at, list(row.boxes[: at + 1]), list(row.history[:at]) + [((c, G), pv)]))
    return out


def verify_tree(sc: Scenario, bounds: ActorBounds, max_splits: int = 64, lookback: int = 2,
                keep: int = KEEP_SYMBOLS, pieces: int = PIECES) -> Verification:  # fmt: skip
    """Certify the scenario by splitting rows where they fail (see the module docstring)."""
    t0 = time.perf_counter()
    H = sc.horizon
    if sc.bias_memory:
        raise ValueError("the set-splitting tree handles every bias sequence only (no rate cap)")
    lo, hi = sc.start_box()
    start = Aff.from_interval(Interval(lo[None].astype(float), hi[None].astype(float)), Symbols())
    c0, G0 = start.c[0], start._pad(start.sym.n)[0]
    clear0 = float(clearance_lower(sc, start.interval(), 0)[0])
    root = _Row(0, [(lo.astype(float), hi.astype(float), clear0)], [((c0, G0), None)])
    live, leaves, splits = [root], [], 0  # leaves: (row, fail step or H + 1, reason)
    if not clear0 > 0:
        live, leaves = [], [(root, 0, "the start box reaches the obstacle")]
    with np.errstate(over="ignore", invalid="ignore"):
        while live:
            k = min(r.k for r in live)
            batch = [r for r in live if r.k == k]
            live = [r for r in live if r.k != k]
            failed = []
            size = chunk_rows(pieces)  # batches of bounded memory; rows are independent
            results = [x for at in range(0, len(batch), size)
                       for x in _advance(sc, bounds, batch[at:at + size], k, keep, pieces)]  # fmt: skip
            for r, res in zip(batch, results, strict=True):
                if isinstance(res, str):
                    failed.append((r, res))
                elif r.k == H:
                    leaves.append((r, H + 1, ""))
                else:
                    live.append(r)
            failed.sort(key=lambda fr: -np.max(fr[0].boxes[-1][1] - fr[0].boxes[-1][0]))
            for r, why in failed:
                if splits < max_splits:
                    live += _split(r, max(0, k + 1 - lookback))
                    splits += 1
                else:
                    leaves.append((r, k + 1, why))
    return _result(leaves, H, splits, time.perf_counter() - t0)


def _advance(sc, bounds, batch: list[_Row], k: int, keep: int, pieces: int) -> list:
    """One step of every row in the batch (in place); per row None, or why it failed."""
    try:
        pos, prev = _pack(batch)
        nxt, st = step_sets(sc, bounds, pos, prev, k, pieces)
    except Unbounded as e:  # then row by row: only the rows that cannot be bounded fail
        if len(batch) == 1:
            return [f"step {k + 1}: {e}"]
        return [x for r in batch for x in _advance(sc, bounds, [r], k, keep, pieces)]
    nxt, st = reduce_order([nxt, st], keep)
    box = nxt.interval()
    clear = clearance_lower(sc, box, k + 1)
    n = nxt.sym.n
    out = []
    for i, r in enumerate(batch):
        if not clear[i] > 0:
            out.append(f"clearance bound {clear[i]:.4g} <= 0 at step {k + 1}")
            continue
        r.k = k + 1
        r.boxes.append((box.lo[i], box.hi[i], float(clear[i])))
        r.history.append(((nxt.c[i], nxt._pad(n)[i]), (st.c[i], st._pad(n)[i])))
        out.append(None)
    return out


def _result(leaves, H: int, splits: int, seconds: float) -> Verification:
    M = len(leaves)
    pos, clearance = [], []
    for k in range(H + 1):
        lo, hi, cl = np.full((M, 3), np.nan), np.full((M, 3), np.nan), np.full(M, -np.inf)
        for m, (r, _, _) in enumerate(leaves):
            if k < len(r.boxes):
                lo[m], hi[m], cl[m] = r.boxes[k]
        pos.append(Interval(lo, hi))
        clearance.append(cl)
    fail = np.array([f for _, f, _ in leaves])
    reasons = [w for _, _, w in leaves]
    run = Run(pos, clearance, fail, reasons)
    starts_lo = np.stack([r.boxes[0][0] for r, _, _ in leaves])
    starts_hi = np.stack([r.boxes[0][1] for r, _, _ in leaves])
    cert = int(min(fail.min() - 1, H))
    return Verification(starts_lo, starts_hi, run, splits, seconds, cert, [w for w in reasons if w])
