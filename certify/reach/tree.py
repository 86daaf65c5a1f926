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
from .domain import Domain, as_domain
from .interval import Interval
from .scenario import Scenario
from .step_interval import Unbounded
from .threat import split_box
from .verifier import PIECES, STEPPED, Run, Verification, advance, chunk_rows, clearance_lower


@dataclass
class _Row:
    k: int  # the step of its current state, history[-1]
    boxes: list  # (lo, hi, clearance) of the true position at steps 0..k
    history: list  # (pos, prev, bias) at steps 0..k, each a row state of the domain (affine:
    #                (c (3,), G (3, n)) on the same symbols), prev None at step 0, bias None
    #                without a rate cap
    how: int = 0  # how its exposure ended at step k (certify.reach.encounter; 0: it did not)
    later: list | None = None  # then (lo, hi, clearance) at steps k+1..H (out of reach: widened)

    @property
    def pos(self) -> tuple:
        return self.history[-1][0]

    @property
    def prev(self) -> tuple | None:
        return self.history[-1][1]

    @property
    def bias(self) -> tuple | None:
        return self.history[-1][2]


def _split(row: _Row, at: int, domain: Domain) -> list[_Row]:
    """Two rows from `row`'s state at step `at`, split by the domain (affine: the symbol that
    weighs most in what drives the loop, halved exactly)."""
    return [_Row(at, list(row.boxes[: at + 1]), list(row.history[:at]) + [half])
            for half in domain.split(row.history[at])]  # fmt: skip


def verify_tree(sc: Scenario, bounds: ActorBounds, max_splits: int = 64, lookback: int | None = None,
                domain: Domain | str | None = None, pieces: int = PIECES) -> Verification:  # fmt: skip
    """Certify the scenario by splitting rows where they fail (see the module docstring); `domain`:
    the set representation (certify.reach.domain; None: affine, whose symbol split this describes).
    lookback None: 2 steps against every sequence, and back to step 0 under a rate cap, where
    what narrows the loop is a split of the perceived start set before the wide set's step
    errors have been folded into the state (bench/verify_threats.py --split set --lookback)."""
    t0 = time.perf_counter()
    H = sc.horizon
    if lookback is None:
        lookback = H if sc.bias_memory else 2
    lo, hi = split_box(sc)  # the perceived start box under a rate cap, else the true one
    domain = as_domain(domain)
    pos, bias = domain.start(sc, lo[None].astype(float), hi[None].astype(float))
    if bias is not None:
        pos, bias = domain.reduce([pos, bias])  # affine: b = q - P's rounding d onto symbols
    start = Interval(lo[None].astype(float), hi[None].astype(float)) if not sc.bias_memory else pos.interval()
    clear0 = float(clearance_lower(sc, start, 0)[0])
    root = _Row(0, [(start.lo[0], start.hi[0], clear0)], [domain.row_state((pos, None, bias), 0)])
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
            STEPPED[0] += len(batch)
            results = [x for at in range(0, len(batch), size)
                       for x in _advance(sc, bounds, batch[at:at + size], k, domain, pieces)]  # fmt: skip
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
                    live += _split(r, max(0, k + 1 - lookback), domain)
                    splits += 1
                else:
                    leaves.append((r, k + 1, why))
    return _result(leaves, H, splits, time.perf_counter() - t0, sc, domain)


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


def _advance(sc, bounds, batch: list[_Row], k: int, domain: Domain, pieces: int) -> list:
    """One step of every row in the batch (in place); per row None, or why it failed."""
    try:
        values = advance(sc, bounds, domain.pack([r.history[-1] for r in batch]), k, pieces, domain)
    except Unbounded as e:  # then row by row: only the rows that cannot be bounded fail
        if len(batch) == 1:
            return [f"step {k + 1}: {e}"]
        return [x for r in batch for x in _advance(sc, bounds, [r], k, domain, pieces)]
    box = values[0].interval()
    clear = clearance_lower(sc, box, k + 1)
    out = []
    for i, r in enumerate(batch):
        if not clear[i] > 0:
            out.append(f"clearance bound {clear[i]:.4g} <= 0 at step {k + 1}")
            continue
        r.k = k + 1
        r.boxes.append((box.lo[i], box.hi[i], float(clear[i])))
        r.history.append(domain.row_state(values, i))
        out.append(None)
    return out


def _result(leaves, H: int, splits: int, seconds: float, sc: Scenario, domain: Domain) -> Verification:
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
    starts = [_start_box(r, sc, domain) for r, _, _ in leaves]
    starts_lo, starts_hi = np.stack([s[0] for s in starts]), np.stack([s[1] for s in starts])
    cert = int(min(fail.min() - 1, H))
    return Verification(starts_lo, starts_hi, run, splits, seconds, cert, [w for w in reasons if w])


def _start_box(row: _Row, sc: Scenario, domain: Domain) -> tuple[np.ndarray, np.ndarray]:
    """A leaf's start box: its true position's at step 0, or under a rate cap its perceived one
    (the domain's: P + b rounded outward, for affine), the space verify.json names."""
    if not sc.bias_memory:
        return row.boxes[0][0], row.boxes[0][1]
    return domain.start_box(sc, row.history[0])
