"""Keeping the tube through the rate limits' regime switch: the kinematic limits bounded in
three forms, from one unsplit start box (±0.05 around (0.5, 2.5, 5.5)), β = 0.05 against every
bias sequence, faithful mode, one obstacle, run until a bound fails (or --steps):

- polar (the baseline, today's verifier: certify.reach.step_interval.limit_step);
- turned back: elementwise the tighter of the polar form and certify.reach.regimes.turned_back;
- regime branches: the unlimited step bounded as today, then the limits as a union over their
  regimes (certify.reach.regimes.regime_branches), each regime a set of its own for every later
  step, up to --rows sets (a set beyond the budget takes the polar form).

Printed per pattern: steps certified, the sets carried at the end, the hull's width at the last
certified step and the seconds, for each form, all in the same run.

    python bench/verify_regimes.py [--policy policies/ddpg] [--patterns 0,...,7] [--rows 64]
                                   [--pieces 4] [--steps 300]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from certify.reach.actor_bounds import for_policy
from certify.reach.affine import Aff, Symbols
from certify.reach.domains.affine_forms import AFFINE, KEEP_SYMBOLS
from certify.reach.interval import Interval, Unbounded
from certify.reach.order_reduction import reduce_order
from certify.reach.pieces import narrower
from certify.reach.regimes import regime_branches, turned_back
from certify.reach.scenario import Scenario
from certify.reach.step_interval import limit_step
from certify.reach.verifier import FLOAT64_MARGIN, PIECES, clearance_lower, step_sets


def _tighter_limit(step, prev, cfg):
    polar = limit_step(step, prev, cfg)
    try:
        return narrower(polar, turned_back(step, prev, cfg))
    except Unbounded:
        return polar


def _unlimited(step, prev, cfg):
    return step


def _rows(parts: list[Aff]) -> Aff:
    """Rows of one batch (one Symbols: a row keeps its own symbols' meaning) stacked."""
    n = max(p.sym.n for p in parts)
    return Aff(np.concatenate([p.c for p in parts]), np.concatenate([p._pad(n) for p in parts]),
               np.concatenate([p.d for p in parts]), parts[0].sym)  # fmt: skip


def _advance(sc, bounds, pos, prev, k, pieces, form, budget):
    """(next positions, steps) of every set; for "branches" several per set where the limits'
    regime is mixed, within `budget` sets in all."""
    if form != "branches":
        limit = limit_step if form == "polar" else _tighter_limit
        return step_sets(sc, bounds, pos, prev, k, pieces, limit=limit)
    _, u = step_sets(sc, bounds, pos, prev, k, pieces, limit=_unlimited)
    B = u.c.shape[0]
    spare = budget - B
    nxt, steps = [], []
    for i in range(B):  # row by row: where the step's direction cannot be bounded, the polar form's fallback
        p = None if prev is None else prev[i:i + 1]
        try:
            ch = [out for rows, out in regime_branches(u[i:i + 1], p, sc.env) if rows[0]]
        except Unbounded:
            ch = []
        if len(ch) > 1 and len(ch) - 1 <= spare:
            spare -= len(ch) - 1
        elif len(ch) != 1:  # beyond the budget, or no regime form: the polar form
            ch = [limit_step(u[i:i + 1], p, sc.env)]
        for o in ch:
            o = AFFINE.remainder(o)  # as step_sets: shared with the position
            x = pos[i:i + 1] + o
            nxt.append(x.widened(FLOAT64_MARGIN * (1.0 + np.maximum(np.abs(x.lo), np.abs(x.hi)))))
            steps.append(o)
    return _rows(nxt), _rows(steps)


def _run(sc, bounds, pieces: int, form: str, budget: int) -> tuple[int, int, float, float, str]:
    t0 = time.perf_counter()
    lo, hi = sc.start_box()
    pos, prev = Aff.from_interval(Interval(lo[None].astype(float), hi[None].astype(float)), Symbols()), None
    k, why, width = 0, "the step limit", float(np.max(hi - lo))
    while k < sc.horizon:
        try:
            nxt, st = _advance(sc, bounds, pos, prev, k, pieces, form, budget)
        except Unbounded as e:
            why = str(e)
            break
        if not np.all(clearance_lower(sc, nxt.interval(), k + 1) > 0):
            why = "the clearance bound"
            break
        pos, prev = reduce_order([nxt, st], KEEP_SYMBOLS)
        width = float(np.max(pos.hi.max(axis=0) - pos.lo.min(axis=0)))
        k += 1
    return k, pos.c.shape[0], width, time.perf_counter() - t0, why


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--rows", type=int, default=64, help="the regime branches' budget of sets")
    ap.add_argument("--pieces", type=int, default=PIECES)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    bundle, env_cfg, bounds = for_policy(a.policy)
    print(f"{a.policy}, {platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; "
          f"pieces {a.pieces}, rows {a.rows}; steps certified from one unsplit box (sets at the end, hull width, s; "
          f"what ends it)")  # fmt: skip
    print("| pattern | polar (today) | turned back | regime branches |")
    print("| --- | --- | --- | --- |")
    for p in (int(x) for x in a.patterns.split(",")):
        sc = Scenario(env_cfg, p, (0.5, 2.5, 5.5), 0.05, 0.05, a.steps)
        cells = []
        for form in ("polar", "turned back", "branches"):
            k, sets, width, s, why = _run(sc, bounds, a.pieces, form, a.rows)
            cells.append(f"{k} ({sets} sets, {width:.3f}, {s:.0f} s; {why})")
        print(f"| {p} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
