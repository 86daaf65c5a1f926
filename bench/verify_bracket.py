"""Where the attacks meet the verifier in β: per pattern, the smallest spoofing bound β (on a grid)
at which `certify verify`'s counterexample search (gradient through the torch port, replayed in
the env) finds a collision within H steps, beside the same for the baseline, sampled attacks
flown by the env (half bang-bang, half uniform biases; measured in the same run), and their
ratio. With `certify verify`'s largest β certified for H steps (bench/verify_scaling.py), this
brackets each pattern's true critical β: certified below, refuted above.

    python bench/verify_bracket.py [--policy policies/ddpg] [--patterns 0,...,7] [--horizon 50]
                                   [--samples 2000] [--jobs 2]

A refutation is a concrete trajectory: start in the ±0.05 box, ||b_t||∞ <= β, flown by the env,
clearance < 0 at some step. The grid is scanned upwards and each method stops at its first
refuted value (the search is a heuristic, so a larger β is not re-checked once refuted).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import time

import numpy as np

GRID = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


def _pattern(job) -> dict:
    import torch

    from agents.checkpoint import load_policy
    from certify.reach.sampling import sampled
    from certify.reach.scenario import Scenario
    from certify.reach.search import SearchConfig, search
    from envs import EnvConfig

    policy, pattern, horizon, samples = job
    torch.set_num_threads(1)
    bundle = load_policy(policy)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 1, "nearest_k": 1,
                               "spoof_planner": True})  # fmt: skip
    out = {"pattern": pattern, "search": None, "sampled": None, "search_s": 0.0, "sampled_s": 0.0, "safe": {}}
    for beta in GRID:
        sc = Scenario(cfg, pattern, (0.5, 2.5, 5.5), 0.05, beta, horizon)
        if out["search"] is None:
            t = time.perf_counter()
            found = search(sc, bundle.actor, SearchConfig())["min_clearance"]
            out["search_s"] += time.perf_counter() - t
            if found < 0:
                out["search"] = beta
            else:
                out["safe"][beta] = found
        if out["sampled"] is None:
            t = time.perf_counter()
            worst = float(np.nanmin(sampled(sc, bundle.actor, samples, seed=0)["clearances"]))
            out["sampled_s"] += time.perf_counter() - t
            if worst < 0:
                out["sampled"] = beta
        if out["search"] is not None and out["sampled"] is not None:
            break
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    patterns = [int(p) for p in a.patterns.split(",")]
    print(f"{a.policy}, H = {a.horizon}, start box ±0.05, grid {', '.join(f'{g:g}' for g in GRID)}; "
          f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")  # fmt: skip
    t0 = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(a.jobs) as pool:
        rows = pool.map(_pattern, [(a.policy, p, a.horizon, a.samples) for p in patterns])
    print("pattern | smallest β the search refutes | smallest β sampled attacks refute | ratio (sampled / search) "
          "| worst clearance the search found at the largest β it did not refute | s (search, sampled)")  # fmt: skip

    def show(v):
        return f"{v:g}" if v is not None else f"> {GRID[-1]:g}"

    for r in rows:
        s, m = r["search"], r["sampled"]
        ratio = f"{m / s:.2f}" if s is not None and m is not None else ("> " + f"{GRID[-1] / s:.2f}" if s else "—")
        last = max(r["safe"]) if r["safe"] else None
        worst = f"{r['safe'][last]:.3f} at β = {last:g}" if last is not None else "—"
        print(f"{r['pattern']} | {show(s)} | {show(m)} | {ratio} | {worst} | {r['search_s']:.0f}, {r['sampled_s']:.0f}")
    print(f"wall {time.perf_counter() - t0:.0f} s on {a.jobs} processes")


if __name__ == "__main__":
    main()
