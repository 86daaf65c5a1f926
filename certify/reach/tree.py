"""Splitting the reachable set where it is lost, not only the start box.

`verify_tree` propagates rows (affine states: certify.reach.affine, order-reduced after every
step) step by step. Where a row fails at step f (the clearance bound reaches 0, or a piece cannot
be bounded), it goes back to its own state at step max(0, f - lookback) and bisects it along the
symbol with the largest total |coefficient| over what drives the loop, the perceived position
and the previous displacement: the symbol's range [-1, 1] becomes [-1, 0] and [0, 1], i.e.
c ± g/2 with g/2, an exact split of the set. A symbol of a state after step 0 carries the start
box, the biases of the earlier steps and the folded errors, so this splits the bias set too.
Widest-first within `max_splits`.

With a rate cap (certify.reach.threat) the bias is a third part of the state, halved with the
others, and the root is the perceived start box with its compatible true starts (b = q - P, so
P + b = q exactly): under a constant bias a split of q's symbols narrows the perceived set, and
the symbols of P, which cancel in P + b, only move the clearance. The start boxes reported are
then perceived ones (P + b at step 0), as with start-set splitting.

Soundness is the verifier's: each row's boxes contain every state its symbol set can reach, the
rows' sets cover the start box times every bias sequence of the threat set, and a step's boxes
are the union over the rows alive there (ancestors' boxes included).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import encounter
from .actor_bounds import ActorBounds
from .affine import Aff, Symbols
from .interval import Interval
from .order_reduction import reduce_order
from .scenario import Scenario
from .step_interval import Unbounded
from .threat import initial_state, split_box
from .verifier import KEEP_SYMBOLS, PIECES, Run, Verification, advance, chunk_rows, clearance_lower


@dataclass
class _Row:
    k: int  # the step of its current state, history[-1]
    boxes: list  # (lo, hi, clearance) of the true position at steps 0..k
    history: list  # (pos, prev, bias) at steps 0..k: the position's (c (3,), G (3, n)), the previous
    #                displacement's (None at step 0) and the bias's (None without a rate cap) on
    #                the same symbols
    how: int = 0  # how its exposure ended at step k (certify.reach.encounter; 0: it did not)
    later: list | None = None  # then (lo, hi, clearance) at steps k+1..H (out of reach: widened)

    @property
    def pos(self) -> tuple[np.ndarray, np.ndarray]:
        return self.history[-1][0]

    @property
    def prev(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.history[-1][1]

    @property
    def bias(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.history[-1][2]


def _pack(rows: list[_Row]) -> tuple[Aff, Aff | None, Aff | None]:
    n = max(r.pos[1].shape[1] for r in rows)
    sym = Symbols()
    sym.n = n

    def stack(parts):
        c = np.stack([p[0] for p in parts])
        G = np.stack([np.pad(p[1], ((0, 0), (0, n - p[1].shape[1]))) for p in parts])
        return Aff(c, G, np.zeros(c.shape), sym)

    return tuple(None if v is None else stack([r.history[-1][j] for r in rows])
                 for j, v in enumerate(rows[0].history[-1]))  # fmt: skip


def _row_state(values: tuple, i: int, n: int) -> tuple:
    """Row i of each value as (c, G) on n symbols (None stays None); d is 0 after reduce_order."""
    return tuple(None if v is None else (v.c[i], v._pad(n)[i]) for v in values)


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
    """Two rows from `row`'s state at step `at`, halving the symbol that weighs most in the
    perceived position (P + b, or P without a bias state) and the previous displacement; every
    part of the state is halved on that symbol, each with its own rounding columns (zeros in the
    others)."""
    vals = row.history[at]
    pos, prev, bias = vals
    n = pos[1].shape[1]
    drive = pos[1] if bias is None else pos[1] + bias[1]
    score = np.abs(drive).sum(axis=0) + (np.abs(prev[1]).sum(axis=0) if prev is not None else 0.0)
    j = int(np.argmax(score))
    present = [i for i, v in enumerate(vals) if v is not None]
    out = []
    for side in (-1.0, 1.0):
        state = [None, None, None]
        for blk, i in enumerate(present):  # columns: [symbols | one rounding block per part]
            c, G = _half(vals[i], j, side)
            R = np.zeros((3, 3 * len(present)))
            R[:, 3 * blk:3 * blk + 3] = G[:, n:]
            state[i] = (c, np.concatenate([G[:, :n], R], axis=1))
        out.append(_Row(at, list(row.boxes[: at + 1]), list(row.history[:at]) + [tuple(state)]))
    return out


def verify_tree(sc: Scenario, bounds: ActorBounds, max_splits: int = 64, lookback: int | None = None,
                keep: int = KEEP_SYMBOLS, pieces: int = PIECES) -> Verification:  # fmt: skip
    """Certify the scenario by splitting rows where they fail (see the module docstring).
    lookback None: 2 steps against every sequence, and back to step 0 under a rate cap, where
    what narrows the loop is a split of the perceived start set before the wide set's step
    errors have been folded into the state (bench/verify_threats.py --split set --lookback)."""
    t0 = time.perf_counter()
    H = sc.horizon
    if lookback is None:
        lookback = H if sc.bias_memory else 2
    lo, hi = split_box(sc)  # the perceived start box under a rate cap, else the true one
    pos, bias = initial_state(sc, lo[None].astype(float), hi[None].astype(float), True, Symbols())
    if bias is not None:
        pos, bias = reduce_order([pos, bias], keep)  # b = q - P's rounding d onto symbols
    start = Interval(lo[None].astype(float), hi[None].astype(float)) if bias is None else pos.interval()
    clear0 = float(clearance_lower(sc, start, 0)[0])
    root = _Row(0, [(start.lo[0], start.hi[0], clear0)], [_row_state((pos, None, bias), 0, pos.sym.n)])
    live, leaves, splits = [root], [], 0  # leaves: (row, fail step or H + 1, reason)
    track = encounter.obstacle_track(sc)
    if clear0 > 0 and _ended(sc, track, root):
        live, leaves = [], [(root, H + 1, "")]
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
                elif r.k == H or _ended(sc, track, r):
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
    return _result(leaves, H, splits, time.perf_counter() - t0, sc.bias_memory)


def _ended(sc: Scenario, track, row: _Row) -> bool:
    """Whether the row's exposure ends at its current step (certify.reach.encounter); if so, its
    boxes for the steps after it are set."""
    lo, hi, _ = row.boxes[-1]
    how, wide, clear = encounter.ends(sc, track, Interval(lo[None], hi[None]), row.k)
    row.how = int(how[0])
    if row.how == encounter.GOAL:
        row.later = [(np.full(3, np.nan), np.full(3, np.nan), np.inf)] * (sc.horizon - row.k)
    elif row.how == encounter.OUT_OF_REACH:
        row.later = [(wide.lo[0, j], wide.hi[0, j], float(clear[0, j])) for j in range(sc.horizon - row.k)]
    return row.how != 0


def _advance(sc, bounds, batch: list[_Row], k: int, keep: int, pieces: int) -> list:
    """One step of every row in the batch (in place); per row None, or why it failed."""
    try:
        values = advance(sc, bounds, _pack(batch), k, pieces, keep)
    except Unbounded as e:  # then row by row: only the rows that cannot be bounded fail
        if len(batch) == 1:
            return [f"step {k + 1}: {e}"]
        return [x for r in batch for x in _advance(sc, bounds, [r], k, keep, pieces)]
    nxt = values[0]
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
        r.history.append(_row_state(values, i, n))
        out.append(None)
    return out


def _result(leaves, H: int, splits: int, seconds: float, perceived: bool) -> Verification:
    M = len(leaves)
    pos, clearance = [], []
    for k in range(H + 1):
        lo, hi, cl = np.full((M, 3), np.nan), np.full((M, 3), np.nan), np.full(M, -np.inf)
        for m, (r, _, _) in enumerate(leaves):
            if k < len(r.boxes):
                lo[m], hi[m], cl[m] = r.boxes[k]
            elif r.later is not None:
                lo[m], hi[m], cl[m] = r.later[k - len(r.boxes)]
        pos.append(Interval(lo, hi))
        clearance.append(cl)
    fail = np.array([f for _, f, _ in leaves])
    reasons = [w for _, _, w in leaves]
    ended = np.array([r.k if r.how else -1 for r, _, _ in leaves])
    run = Run(pos, clearance, fail, reasons, ended, np.array([r.how for r, _, _ in leaves]))
    starts = [_start_box(r, perceived) for r, _, _ in leaves]
    starts_lo, starts_hi = np.stack([s[0] for s in starts]), np.stack([s[1] for s in starts])
    cert = int(min(fail.min() - 1, H))
    return Verification(starts_lo, starts_hi, run, splits, seconds, cert, [w for w in reasons if w])


def _start_box(row: _Row, perceived: bool) -> tuple[np.ndarray, np.ndarray]:
    """A leaf's start box: its true position's at step 0, or its perceived one (P + b, rounded
    outward) under a rate cap, the space verify.json names."""
    if not perceived:
        return row.boxes[0][0], row.boxes[0][1]
    (c, G), _, (bc, bG) = row.history[0]
    sym = Symbols()
    sym.n = G.shape[1]
    box = (Aff(c[None], G[None], np.zeros((1, 3)), sym) + Aff(bc[None], bG[None], np.zeros((1, 3)), sym)).interval()
    return box.lo[0], box.hi[0]
