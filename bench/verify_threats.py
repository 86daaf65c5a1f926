"""`certify verify` against the attack models of the paper, beside every bias sequence: per pattern,
start box ±0.05 (--start-box) around (0.5, 2.5, 5.5), β = 0.05, H = 50, faithful mode, the steps
certified and the time (verification alone) for a rate-capped threat (--rate; 0: one constant bias
for the episode, the fixed spoofing attack), and the baseline measured in the same run: the same
verifier against every bias sequence with ||b_t||∞ <= β (the default threat), with the same split
budget. The ratio is the certified horizon under the cap over the baseline's. Then the worst
clearance found under the cap (2,000 sampled attacks of the threat set and the counterexample
search restricted to it) beside the certified bound, and, with --betas, the largest β of that
grid certified for all H steps under the cap. --split set runs the set-splitting tree
(certify.reach.tree) for both, with --lookback for the capped run (default: the tree's own).

    python bench/verify_threats.py [--policy policies/ddpg] [--patterns 0,...,7] [--rate 0]
                                   [--splits 256] [--pieces 0] [--betas 0.05,0.1]
                                   [--split start|set] [--lookback N]
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace

import numpy as np
import torch

from agents.checkpoint import load_policy
from certify.reach.actor_bounds import ActorBounds
from certify.reach.sampling import sampled
from certify.reach.scenario import Scenario
from certify.reach.search import SearchConfig, search
from certify.reach.tree import verify_tree
from certify.reach.verifier import verify
from envs import EnvConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--beta", type=float, default=0.05)
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--splits", type=int, default=256)
    ap.add_argument("--pieces", type=int, default=0)
    ap.add_argument("--start-box", type=float, default=0.05)
    ap.add_argument("--betas", default="", help="a grid of β for the largest certified under the cap")
    ap.add_argument("--split", choices=["start", "set"], default="start")
    ap.add_argument("--lookback", type=int, default=None, help="--split set: the capped run's lookback")
    a = ap.parse_args()

    def run(sc, bounds, lookback=None):
        if a.split == "set":
            return verify_tree(sc, bounds, max_splits=a.splits, pieces=a.pieces, lookback=lookback)
        return verify(sc, bounds, max_splits=a.splits, pieces=a.pieces)

    torch.set_num_threads(1)
    bundle = load_policy(a.policy)
    print(f"{platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; {a.policy}, rate cap "
          f"{a.rate:g}, β {a.beta:g}, H {a.horizon}, splits {a.splits} ({a.split}, lookback {a.lookback}), pieces "
          f"{a.pieces}, start box ±{a.start_box:g}")  # fmt: skip
    print(f"{'pattern':>7} {'H cert (cap)':>12} {'s (cap)':>8} {'boxes':>6} {'H cert (every seq.)':>19} {'s':>6} "
          f"{'ratio':>5} {'bound min':>9} {'worst found':>11} {'largest β for H':>15}")  # fmt: skip
    for p in (int(x) for x in a.patterns.split(",")):
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "patterns": (p,), "spoof_planner": True})
        sc = Scenario(cfg, p, (0.5, 2.5, 5.5), a.start_box, a.beta, a.horizon, a.rate)
        bounds = ActorBounds(bundle.actor, cfg.goal)
        capped = run(sc, bounds, a.lookback)
        base = run(replace(sc, bias_rate=None), bounds)
        h, h0 = capped.certified_steps, base.certified_steps
        s = sampled(sc, bundle.actor, 2000)
        found = search(sc, bundle.actor, SearchConfig(restarts=16, iterations=40))
        worst = float(min(np.nanmin(s["clearances"]), found["min_clearance"]))
        bmin = float(np.min(capped.clearance_bound()[: h + 1])) if h >= 0 else float("nan")
        best = "—"
        for beta in (float(x) for x in a.betas.split(",") if x):
            if run(replace(sc, beta=beta), bounds, a.lookback).certified:
                best = f"{beta:g}"
            else:
                break
        print(f"{p:>7} {h:>12} {capped.seconds:8.1f} {len(capped.boxes_lo):>6} {h0:>19} {base.seconds:6.1f} "
              f"{h / max(h0, 1):5.2f} {bmin:9.3f} {worst:11.3f} {best:>15}", flush=True)  # fmt: skip
    print(f"date {time.strftime('%Y-%m-%d')}")


if __name__ == "__main__":
    main()
