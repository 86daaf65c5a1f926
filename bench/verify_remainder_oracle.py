"""How much a tighter set representation could buy at most (an UNSOUND what-if, never a
certificate): the verifier's steps from one unsplit start box (±0.05 around (0.5, 2.5, 5.5),
β = 0.05 against every bias sequence, faithful mode, one obstacle) with every linearisation
remainder of the affine operations (the fresh symbol of Aff._unary, _chebyshev, maximum, sqr and
__mul__: the field, the limits, tanh) scaled by s ("field s"), and every remainder, the actor's
CROWN offset and the range caps too, scaled by s ("all s"; s = 0: the first-order propagation
around the centre, nothing for the nonlinearity). A second-order representation (polynomial
zonotopes, Taylor models) shrinks these remainders; where even s = 0 certifies few more steps, the
tube is not lost to them (what second-order terms add beyond smaller remainders, a set that bends
with the flow, this does not measure). Beside the baseline (s = 1, today's verifier) in the same run.

    python bench/verify_remainder_oracle.py [--policy policies/ddpg] [--patterns 0,5,7]
                                            [--scales 1,0.5,0.25,0] [--pieces 0] [--steps 300]
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import sys
import time

import numpy as np
import torch

from certify.reach.actor_bounds import for_policy
from certify.reach.affine import Aff, Symbols
from certify.reach.domains.affine_forms import KEEP_SYMBOLS
from certify.reach.interval import Interval, Unbounded
from certify.reach.order_reduction import reduce_order
from certify.reach.scenario import Scenario
from certify.reach.verifier import clearance_lower, step_sets

OPERATIONS = ("_unary", "_chebyshev", "maximum", "sqr", "__mul__")
BARE = OPERATIONS + ("affine", "intersect")  # + the actor's CROWN offset (ActorBounds.affine), range caps


@contextlib.contextmanager
def scaled_remainders(scale: float, callers: tuple[str, ...]):
    """Aff._with_fresh called from one of `callers` adds scale x its coefficient (UNSOUND for s < 1)."""
    original = Aff._with_fresh

    def patched(self, coef):
        if sys._getframe(1).f_code.co_name in callers:
            coef = np.asarray(coef, np.float64) * scale
        return original(self, coef)

    Aff._with_fresh = patched
    try:
        yield
    finally:
        Aff._with_fresh = original


def steps_certified(sc, bounds, pieces: int) -> tuple[int, str]:
    lo, hi = sc.start_box()
    pos, prev = Aff.from_interval(Interval(lo[None].astype(float), hi[None].astype(float)), Symbols()), None
    for k in range(sc.horizon):
        try:
            nxt, st = step_sets(sc, bounds, pos, prev, k, pieces)
        except Unbounded as e:
            return k, str(e)
        if not clearance_lower(sc, nxt.interval(), k + 1)[0] > 0:
            return k, "the clearance bound"
        pos, prev = reduce_order([nxt, st], KEEP_SYMBOLS)
    return sc.horizon, "the step limit"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,5,7")
    ap.add_argument("--scales", default="1,0.5,0.25,0")
    ap.add_argument("--pieces", type=int, default=0)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    bundle, env_cfg, bounds = for_policy(a.policy)
    scales = [float(x) for x in a.scales.split(",")]
    print(f"{a.policy}, {platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; "
          f"pieces {a.pieces}; steps from one unsplit box (what ends it, s); s < 1 is UNSOUND")  # fmt: skip
    runs = [(s, OPERATIONS, f"field s = {s:g}") for s in scales] + [(s, BARE, f"all s = {s:g}") for s in scales if s < 1]
    print("| pattern | " + " | ".join(r[2] for r in runs) + " |")
    print("| --- |" + " --- |" * len(runs))
    for p in (int(x) for x in a.patterns.split(",")):
        sc = Scenario(env_cfg, p, (0.5, 2.5, 5.5), 0.05, 0.05, a.steps)
        cells = []
        for s, callers, _ in runs:
            t0 = time.perf_counter()
            with scaled_remainders(s, callers):
                k, why = steps_certified(sc, bounds, a.pieces)
            cells.append(f"{k} ({why}, {time.perf_counter() - t0:.0f} s)")
        print(f"| {p} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
