"""`certify verify`'s figures on a shipped policy, one obstacle, start box ±0.05 (--start-box) around
(0.5, 2.5, 5.5), faithful mode: per pattern at β = 0.05, H = 50, the verdict, the largest H
certified, the time (verification + counterexample search, target <= 60 s per pattern), the box
width at steps 10/20/30 and the largest gap, over the certified steps, between the worst
clearance found (2,000 sampled attacks and the search) and the certified lower bound; then the largest β (of a grid) certified for all 50
steps. Baselines measured in the same run: the affine verifier without the pieced step
(--pieces 0, the previous method; the ratio is the certified horizon with pieces over it) and
plain interval arithmetic.

    python bench/verify_scaling.py [--policy policies/ddpg] [--patterns 0,...,7] [--precision float32]
                                   [--splits 16] [--pieces 4] [--start-box 0.05]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from agents.checkpoint import load_policy
from certify.reach.actor_bounds import ActorBounds
from certify.reach.sampling import sampled
from certify.reach.scenario import Scenario
from certify.reach.search import SearchConfig, search
from certify.reach.verifier import verify
from envs import EnvConfig

BETAS = (0.0, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--splits", type=int, default=16)
    ap.add_argument("--pieces", type=int, default=4)
    ap.add_argument("--start-box", type=float, default=0.05)
    a = ap.parse_args()
    torch.set_num_threads(1)
    bundle = load_policy(a.policy)
    print(f"{platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; {a.policy}, "
          f"precision {a.precision}, splits {a.splits}, pieces {a.pieces}, start box ±{a.start_box:g}")  # fmt: skip
    print(f"{'pattern':>7} {'verdict at β=0.05, H=50':34} {'H cert':>6} {'no pieces H':>11} {'ratio':>5} "
          f"{'interval H':>10} {'s':>5} {'s no pieces':>11} {'w@10':>6} {'w@20':>6} {'w@30':>6} {'worst-bound':>11} "
          f"{'largest β for H=50':>18}")  # fmt: skip
    for p in (int(x) for x in a.patterns.split(",")):
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "patterns": (p,), "spoof_planner": True})
        sc = Scenario(cfg, p, (0.5, 2.5, 5.5), a.start_box, 0.05, 50)
        bounds = ActorBounds(bundle.actor, cfg.goal, precision=a.precision)
        t0 = time.perf_counter()
        res = verify(sc, bounds, max_splits=a.splits, pieces=a.pieces)
        found = search(sc, bundle.actor, SearchConfig(restarts=16, iterations=40), precision=a.precision)
        secs = time.perf_counter() - t0
        unpieced = verify(sc, bounds, max_splits=a.splits, pieces=0)
        secs0 = unpieced.seconds + (secs - res.seconds)  # the same search beside it
        base = verify(sc, bounds, max_splits=a.splits, domain="interval")
        s = sampled(sc, bundle.actor, 2000, precision=a.precision)
        worst = np.minimum(np.nanmin(s["clearances"], axis=0), found["clearances"])
        h = res.certified_steps
        gap = float(np.nanmax(worst[: h + 1] - res.clearance_bound()[: h + 1]))  # >= 0: the bound is below
        lo, hi = res.hull()
        w = [(hi[k] - lo[k]).max() if k <= h else float("nan") for k in (10, 20, 30)]
        if res.certified:
            verdict = "certified"
        elif np.nanmin(worst) <= 0:
            verdict = f"violated (step {int(np.nanargmin(worst))})"
        else:
            verdict = f"unknown after step {h}"
        best = None
        for beta in BETAS:
            sc_b = Scenario(cfg, p, (0.5, 2.5, 5.5), a.start_box, beta, 50)
            if verify(sc_b, bounds, max_splits=a.splits, pieces=a.pieces).certified:
                best = beta
            else:
                break
        h0 = unpieced.certified_steps
        print(f"{p:>7} {verdict:34} {h:>6} {h0:>11} {h / max(h0, 1):5.2f} {base.certified_steps:>10} {secs:5.1f} "
              f"{secs0:11.1f} {w[0]:6.3f} {w[1]:6.3f} {w[2]:6.3f} {gap:11.3f} "
              f"{'none of the grid' if best is None else f'{best:g}':>18}")  # fmt: skip


if __name__ == "__main__":
    main()
