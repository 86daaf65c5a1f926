"""Reachable sets of the spoofed closed loop, step by step, and the certified clearance bound.

From a box of start positions and ANY bias sequence with ||b_t||∞ <= β, every state the env can
reach at step k lies in one of the boxes this computes (over-approximation by interval and affine
arithmetic, certify.reach.step_interval, CROWN bounds of the actor, certify.reach.actor_bounds,
and, per step, the step bounded on pieces of the perceived box and joined, certify.reach.pieces),
and the true clearance to the obstacle is at least the bound it reports.

Start-set splitting: a box whose bounds fail (the clearance bound reaches 0, or a piece cannot be
bounded) is bisected along its widest coordinate and both halves are run again from the start,
widest failing box first, until every box is certified for H steps or the split budget is spent.
Against every bias sequence the bias set is not split across steps (its box enters the perceived
position exactly, P̃ = P ⊕ [-β, β]³; the pieced step cuts P̃'s box within one step only); under a
rate cap the bias is part of the state and the split box is the perceived start box
(certify.reach.threat), so a split narrows the perceived set itself.

Float rounding: interval operations round outward; the env's own float64 evaluation of a step
differs from the real-arithmetic step by rounding, covered by FLOAT64_MARGIN per step (measured:
< 1e-14 over 60 steps; an assumption, not a proof); the actor's float32 evaluation is bounded
(certify.reach.actor_bounds).

Cost: per step, two CROWN calls for all live boxes (the unsplit one on 27 sub-boxes each, the
pieced one on pieces³) and O(boxes · pieces³) affine numpy work.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import encounter
from .actor_bounds import ActorBounds
from .domain import Domain, as_domain
from .flow_sets import flow_velocity
from .interval import Interval, norm3
from .observed import observed_action
from .scenario import Scenario
from .step_interval import Unbounded, limit_step
from .threat import fresh_offset, next_bias, split_box

FLOAT64_MARGIN = 1e-9  # absolute, per step, on every position bound
PIECES = 4  # the perceived box's pieces per coordinate for the joined step (certify.reach.pieces); 0: off
PREV_PIECES = 1  # the previous displacement's box's pieces per coordinate
PIECE_ACTOR_SPLITS = 1  # the actor's CROWN sub-boxes per coordinate inside a piece
ACTOR_SPLITS = 3  # ... on the unsplit step (the domain's actor: certify.reach.domain)
ROW_BUDGET = 8192  # rows of the pieced step per batch: each carries affine forms over hundreds of symbols
STEPPED = [0]  # box-steps propagated in this process (a box advanced one step; bench/verify_time.py)


@dataclass
class Run:
    """The reachable boxes of a batch of start boxes: pos[k] (B, 3) bounds at step k (k = 0..H),
    clearance[k] (B,) lower bounds, fail[b] the first step at which box b is not certified
    (H + 1: certified for every step), reason[b] why; ended[b] the step at which box b's
    exposure to the obstacle ended (certify.reach.encounter; -1: it did not), ended_how[b] how
    (encounter.GOAL: its trajectories have all ended at the goal, its boxes after it NaN and its
    clearance +inf; encounter.OUT_OF_REACH: its boxes after it the speed-limit widened ones)."""

    pos: list[Interval]
    clearance: list[np.ndarray]
    fail: np.ndarray
    reason: list[str]
    ended: np.ndarray | None = None
    ended_how: np.ndarray | None = None

    def __post_init__(self) -> None:
        B = self.fail.shape[0]
        if self.ended is None:
            self.ended = np.full(B, -1)
        if self.ended_how is None:
            self.ended_how = np.zeros(B, dtype=int)


def displacement(sc: Scenario, bounds: ActorBounds, perceived, prev, k: int, actor_splits: int = ACTOR_SPLITS,
                 limit=limit_step, domain: Domain | str | None = None):  # fmt: skip
    """The limited displacement of step k over a batch of perceived-position sets and previous
    displacements (values of `domain`, certify.reach.domain, that share their symbols; None: the
    default); `limit`: the bound of the kinematic limits (another form: bench/verify_regimes.py)."""
    cfg = sc.env
    centres, vels = sc.obstacles(k)
    a = observed_action(bounds, perceived, centres, vels, actor_splits, as_domain(domain))
    span = cfg.action_high - cfg.action_low  # the float the env multiplies by
    params = (a + 1.0) * 0.5 * span + cfg.action_low
    radius = None if sc.pattern is None else sc.field_radius
    v = flow_velocity(perceived, np.asarray(cfg.goal, dtype=np.float64), centres, vels, params[:, 0], params[:, 1],
                      params[:, 2], radius, cfg, goal_floor=encounter.goal_floor(sc, k))  # fmt: skip
    return limit(v * cfg.dt, prev, cfg)


def step_sets(sc: Scenario, bounds: ActorBounds, pos, prev, k: int, pieces: int = PIECES, bias=None,
              limit=limit_step, domain: Domain | str | None = None):  # fmt: skip
    """(next position, this step's displacement) over a batch of state sets: values of `domain`
    (certify.reach.domain; None: the default) that share their symbols. `bias`: this step's bias
    (its memory part) as part of the state (on the same symbols, certify.reach.threat), or None:
    a fresh box [-(β + w), β + w]³; a wander w adds its fresh box to a carried one. Where the
    domain has a pieced join (affine: certify.reach.pieces) and pieces > 1, the displacement is
    also bounded on pieces³ pieces of the perceived box and joined, and each element keeps the
    tighter of the two enclosures. `limit`: as displacement's."""
    domain = as_domain(domain)
    if bias is None:  # no memory, or a domain that cannot carry it: the whole offset fresh
        perceived = pos + pos.lift(fresh_offset(sc, pos, carried=False))
    elif sc.wander > 0:
        perceived = pos + bias + pos.lift(fresh_offset(sc, pos, carried=True))
    else:
        perceived = pos + bias
    # Where one of the two enclosures cannot be bounded, a row keeps the other; the raise is
    # for the whole batch, so a batch of several rows is given back to the caller to run row by
    # row (verifier._batch), and a row's bound never depends on the rows beside it.
    several = pos.lo.shape[0] > 1
    step, failed = None, None
    try:
        step = displacement(sc, bounds, perceived, prev, k, limit=limit, domain=domain)
    except Unbounded as e:
        if several:
            raise
        failed = e
    try:
        def on_pieces(p, q):
            return displacement(sc, bounds, p, q, k, actor_splits=PIECE_ACTOR_SPLITS, limit=limit, domain=domain)

        joined = domain.joined(on_pieces, perceived, prev, pieces, PREV_PIECES)
        if joined is not None:
            step = joined if step is None else domain.tighter(step, joined)
    except Unbounded:
        if several:
            raise
    if step is None:
        raise failed
    step = domain.remainder(step)
    nxt = pos + step
    return nxt.widened(FLOAT64_MARGIN * (1.0 + np.maximum(np.abs(nxt.lo), np.abs(nxt.hi)))), step


def clearance_lower(sc: Scenario, pos: Interval, k: int) -> np.ndarray:
    """A lower bound (B,) on the true clearance at step k over each box: to the nearest obstacle,
    the least over them (sphere: distance - R)."""
    if sc.pattern is None:
        return np.full(pos.lo.shape[0], np.inf)
    centres, _ = sc.obstacles(k)
    return np.min([(norm3(pos - c) - sc.radius).lo for c in centres], axis=0)


def reach(sc: Scenario, bounds: ActorBounds, lo: np.ndarray, hi: np.ndarray, domain: Domain | str | None = None,
          pieces: int = PIECES) -> Run:  # fmt: skip
    """Propagate start boxes (B, 3) for sc.horizon steps; a box stops where it fails. `domain`:
    the set representation (certify.reach.domain: a Domain or its name; None: "affine", the
    dependencies kept with order reduction; "interval": plain interval arithmetic)."""
    domain = as_domain(domain)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflowed bound fails the clearance test
        return _reach(sc, bounds, lo, hi, domain, pieces)


def _reach(sc: Scenario, bounds: ActorBounds, lo: np.ndarray, hi: np.ndarray, domain: Domain, pieces: int) -> Run:
    B, H = lo.shape[0], sc.horizon
    pos, bias = domain.start(sc, lo, hi)
    box = pos.interval()
    out_pos, out_clear = [box], [clearance_lower(sc, box, 0)]
    fail = np.where(out_clear[0] > 0, H + 1, 0)
    reason = ["" if f else "the start box reaches the obstacle" for f in fail]
    ends = encounter.Ends(sc, B)
    ends.check(box, fail > 0, 0)
    prev = None
    for k in range(H):
        live = np.flatnonzero((fail > k) & (ends.ended < 0))
        if live.size == 0:  # every box has failed or ended its encounter
            break
        parts = _batches(sc, bounds, (pos, prev, bias), k, live, fail, reason, pieces, domain)
        if not parts:  # every box has failed
            break
        pos, prev, bias = _assemble(parts, B, domain)
        ok = (fail > k) & (ends.ended < 0)
        shown = pos.interval()
        shown = Interval(np.where(ok[:, None], shown.lo, np.nan), np.where(ok[:, None], shown.hi, np.nan))
        clear = np.full(B, -np.inf)
        clear[ok] = clearance_lower(sc, shown[ok], k + 1)
        newly = ok & ~(clear > 0)
        for b in np.flatnonzero(newly):
            reason[b] = f"clearance bound {clear[b]:.4g} <= 0 at step {k + 1}"
        fail[newly] = k + 1
        out_pos.append(shown)
        out_clear.append(clear)
        ends.check(shown, ok & ~newly, k + 1)
    while len(out_pos) < H + 1:
        out_pos.append(Interval(np.full((B, 3), np.nan), np.full((B, 3), np.nan)))
        out_clear.append(np.full(B, -np.inf))
    ends.fill(out_pos, out_clear)
    return Run(out_pos, out_clear, fail, reason, ends.ended, ends.how)


def _assemble(parts: list, B: int, domain: Domain):
    """The (next position, step, next bias or None) of every row from the batches' results;
    rows that failed are zero-width at 0 (never read: they are not live). Parts come reduced,
    each on its own symbols (the domain's `gathered` puts them on one)."""
    nv = 3 if parts and parts[0][3] is not None else 2
    out = domain.gathered([(rows, vals[:nv]) for rows, *vals in parts], B, nv)
    return out[0], out[1], (out[2] if nv > 2 else None)


def chunk_rows(pieces: int) -> int:
    """Boxes per batch: ROW_BUDGET rows of the pieced step (pieces³ · PREV_PIECES³ per box)."""
    per_box = pieces**3 * PREV_PIECES**3 if pieces > 1 else 1
    return max(1, ROW_BUDGET // per_box)


def _batches(sc, bounds, state, k, live, fail, reason, pieces, domain):
    """(rows, next position, step, next bias or None) for the live rows of state = (position,
    previous step, bias or None), in batches of at most chunk_rows(pieces) boxes, each reduced
    by the domain (affine: order reduction); within a batch, all rows at once,
    or one by one where a row cannot be bounded (that row fails at step k)."""
    out = []
    size = chunk_rows(pieces)
    STEPPED[0] += int(live.size)
    for at in range(0, live.size, size):
        out += _batch(sc, bounds, state, k, live[at:at + size], fail, reason, pieces, domain)
    return out


def advance(sc: Scenario, bounds: ActorBounds, state: tuple, k: int, pieces: int, domain: Domain) -> tuple:
    """Step k of a batch of states (position, previous step, bias or None: step_sets): the next
    (position, this step, bias or None), reduced together by the domain (affine: order reduction
    to its `keep` symbols; intervals: as they are)."""
    pos, prev, bias = state
    nxt, step = step_sets(sc, bounds, pos, prev, k, pieces, bias=bias, domain=domain)
    vals = domain.reduce([nxt, step] if bias is None else [nxt, step, next_bias(sc, bias)])
    return vals[0], vals[1], (vals[2] if bias is not None else None)


def _batch(sc, bounds, state, k, live, fail, reason, pieces, domain):
    def one(rows):
        return (rows, *advance(sc, bounds, tuple(None if v is None else v[rows] for v in state), k, pieces, domain))

    try:
        return [one(live)]
    except Unbounded:
        pass
    out = []
    for b in live:
        try:
            out.append(one(np.array([b])))
        except Unbounded as e:
            fail[b] = k + 1
            reason[b] = f"step {k + 1}: {e}"
    return out


@dataclass
class Verification:
    """The boxes that partition the start set, each with its reachable boxes and first failure:
    boxes of true start positions, or of perceived ones (P + b_0) where the bias has memory
    (certify.reach.threat.split_box)."""

    boxes_lo: np.ndarray  # (M, 3)
    boxes_hi: np.ndarray
    run: Run
    splits: int
    seconds: float
    certified_steps: int  # every box certified for steps 1..certified_steps
    reasons: list[str] = field(default_factory=list)

    @property
    def certified(self) -> bool:
        return bool(np.all(self.run.fail > len(self.run.pos) - 1))

    def clearance_bound(self) -> np.ndarray:
        """(H + 1,) the certified lower bound on the true clearance at each step (min over boxes)."""
        return np.array([np.min(c) for c in self.run.clearance])

    def hull(self) -> tuple[np.ndarray, np.ndarray]:
        """(H + 1, 3) bounds of the union of the boxes at each step (NaN-free only where certified)."""
        steps = len(self.run.pos)
        lo, hi = np.full((steps, 3), np.nan), np.full((steps, 3), np.nan)
        for k, p in enumerate(self.run.pos):
            # a failed row's NaN box leaves the step's hull unknown; an ended row's (after the
            # goal, where its trajectories have all stopped) does not
            known = ~np.isnan(p.lo).any(axis=1)
            gone = (self.run.ended_how == encounter.GOAL) & (self.run.ended >= 0) & (self.run.ended < k)
            if np.all(known | gone) and np.any(known):
                lo[k], hi[k] = p.lo[known].min(axis=0), p.hi[known].max(axis=0)
        return lo, hi


def verify(sc: Scenario, bounds: ActorBounds, max_splits: int = 64, domain: Domain | str | None = None,
           pieces: int = PIECES) -> Verification:  # fmt: skip
    """Certify the scenario by start-set splitting (widest failing box first) within max_splits
    bisections; the result says how far every box is certified. Each round runs only the new
    halves: a box's result does not depend on the others in its batch (rows are independent,
    certify.reach.affine, and every decision is made row by row; up to rounding, whose outward
    margin grows with a batch's symbol count), so a certified box is never run again. `domain`:
    as reach's."""
    t0 = time.perf_counter()
    domain = as_domain(domain)
    lo, hi = split_box(sc)
    todo, done = [(lo, hi)], []  # done: (lo, hi, run, row)
    splits, H = 0, sc.horizon
    while todo:
        run = reach(sc, bounds, np.stack([b[0] for b in todo]), np.stack([b[1] for b in todo]), domain, pieces=pieces)
        failing = np.flatnonzero(run.fail <= H)
        done += [(*todo[i], run, i) for i in np.flatnonzero(run.fail > H)]
        widths = np.array([(b - a).max() for a, b in todo])
        nxt = []
        for i in failing[np.argsort(-widths[failing], kind="stable")]:
            if splits >= max_splits or widths[i] <= 0:
                done.append((*todo[i], run, i))
                continue
            a, b = todo[i]
            d = int(np.argmax(b - a))
            m = 0.5 * (a[d] + b[d])
            b1, a2 = b.copy(), a.copy()
            b1[d], a2[d] = m, m
            nxt += [(a, b1), (a2, b)]
            splits += 1
        todo = nxt
    run = _join([(r, i) for _, _, r, i in done])
    cert = int(min(run.fail.min() - 1, H))
    return Verification(np.stack([x[0] for x in done]), np.stack([x[1] for x in done]), run, splits,
                        time.perf_counter() - t0, cert, [run.reason[i] for i in np.flatnonzero(run.fail <= H)])  # fmt: skip


def _join(rows: list[tuple[Run, int]]) -> Run:
    """One Run of the given rows of several Runs (same horizon)."""
    steps = len(rows[0][0].pos)
    pos = [Interval(np.stack([r.pos[k].lo[i] for r, i in rows]), np.stack([r.pos[k].hi[i] for r, i in rows]))
           for k in range(steps)]  # fmt: skip
    clearance = [np.array([r.clearance[k][i] for r, i in rows]) for k in range(steps)]
    return Run(pos, clearance, np.array([r.fail[i] for r, i in rows]), [r.reason[i] for r, i in rows],
               np.array([r.ended[i] for r, i in rows]), np.array([r.ended_how[i] for r, i in rows]))  # fmt: skip
