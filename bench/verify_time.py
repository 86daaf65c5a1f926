"""CPU of `certify verify` per stage on the README's example (CurAd, pattern 1, β = 0.05, the ±0.05
start box, through the encounter, 16 splits, 500 samples): the set propagation (the default affine
domain), the sampled soundness flights, the clean flights and the counterexample search, each with
its CPU per unit of work, beside the baseline measured in the same run: the same propagation in
the interval domain (plain boxes: the cheapest sound representation), CPU per box-step.
Target (issue 45): the whole command <= 45 CPU-s.

    python bench/verify_time.py [--policy P] [--pattern 1] [--samples 500] [--splits 16]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def _timed(f):
    t0 = time.process_time()
    out = f()
    return out, time.process_time() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=str(ROOT / "policies" / "curad"))
    ap.add_argument("--pattern", type=int, default=1)
    ap.add_argument("--samples", type=int, default=500)
    ap.add_argument("--splits", type=int, default=16)
    a = ap.parse_args(argv)

    from agents.checkpoint import load_policy
    from certify.reach import verifier as V
    from certify.reach.actor_bounds import ActorBounds
    from certify.reach.coverage import search_scenario
    from certify.reach.sampling import clean_flights, sampled
    from certify.reach.scenario import Scenario
    from certify.reach.search import SearchConfig, search
    from common.torch_threads import single_threaded
    from envs import EnvConfig

    bundle = load_policy(a.policy)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 1, "nearest_k": 1, "spoof_planner": True,
                               "patterns": (a.pattern,)})  # fmt: skip
    sc = Scenario(cfg, a.pattern, (0.5, 2.5, 5.5), 0.05, 0.05, cfg.max_steps, None, True, ())
    bounds = ActorBounds(bundle.actor, cfg.goal)
    rows = []
    with single_threaded(), torch.random.fork_rng():
        for name in ("affine", "interval"):
            s0 = V.STEPPED[0]
            res, cpu = _timed(lambda name=name: V.verify(sc, bounds, max_splits=a.splits, domain=name))
            rows.append((f"propagation ({name})", cpu, V.STEPPED[0] - s0, "box-steps", res.certified_steps))
        samples, cpu = _timed(lambda: sampled(sc, bundle.actor, a.samples, seed=0))
        rows.append(("sampled flights", cpu, int(np.isfinite(samples["clearances"]).sum()), "flight-steps", None))
        clean, cpu = _timed(lambda: clean_flights(sc, bundle.actor))
        rows.append(("clean flights", cpu, int(np.isfinite(clean["clearances"]).sum()), "flight-steps", None))
        _, cpu = _timed(lambda: search(search_scenario(sc, samples), bundle.actor, SearchConfig(restarts=16, iterations=40,
                                                                                            seed=0)))  # fmt: skip
        rows.append(("counterexample search", cpu, 16 * 40, "restart-iterations", None))
    base = rows[1][1] / max(rows[1][2], 1)
    total = sum(r[1] for r in rows if r[0] != "propagation (interval)")
    print(f"{Path(a.policy).name}, pattern {a.pattern}, {a.samples} samples, {a.splits} splits; {platform.machine()}, "
          f"Python {platform.python_version()}, torch {torch.__version__}, one thread")  # fmt: skip
    print(f"the command's stages: {total:.1f} CPU-s (target <= 45); baseline: the interval domain, "
          f"{1e3 * base:.2f} ms per box-step (this run)")  # fmt: skip
    print("| stage | CPU-s | work | per unit (ms) | x interval per box-step | certified steps |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, cpu, work, unit, cert in rows:
        per = 1e3 * cpu / max(work, 1)
        ratio = f"{per / (1e3 * base):.1f}" if unit == "box-steps" else "-"
        print(f"| {name} | {cpu:.1f} | {work:,} {unit} | {per:.3f} | {ratio} | {'-' if cert is None else cert} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
