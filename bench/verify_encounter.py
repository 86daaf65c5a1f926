"""How much of the encounter `certify verify` covers: per shipped policy and pattern (one obstacle,
faithful mode, start (0.5, 2.5, 5.5), the encounter horizon: to the episode's end, a box stopping
where its exposure has soundly ended), the largest β of a grid certified through the whole
encounter, and at the largest grid β not certified, how many steps were certified. A grid walk
from β = 0 up, stopping at the first β not certified (a certificate for β covers every smaller
one). Baseline in the same run: the same walk with a fixed horizon of 50 steps (the verifier's
earlier default), whose "certified" covers the approach only.

    python bench/verify_encounter.py --policy policies/ddpg [--patterns 0,...,7] [--start-box 0]
                                     [--precision float64] [--splits 0]
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

from agents.checkpoint import load_policy
from certify.reach.actor_bounds import ActorBounds
from certify.reach.scenario import Scenario
from certify.reach.verifier import verify
from envs import EnvConfig

BETAS = (0.0, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05)


def walk(cfg, p: int, bounds, start_box: float, horizon: int, encounter: bool, splits: int) -> tuple[str, str, float]:
    """(largest β certified or 'none', the certified steps at the first β that fails, seconds)."""
    best, failed_at, t0 = "none", "-", time.perf_counter()
    for beta in BETAS:
        sc = Scenario(cfg, p, (0.5, 2.5, 5.5), start_box, beta, horizon, None, encounter)
        res = verify(sc, bounds, max_splits=splits)
        if not res.certified:
            failed_at = f"{res.certified_steps} at β={beta:g}"
            break
        ends = int(res.run.ended.max()) if encounter and (res.run.ended >= 0).all() else horizon
        best = f"{beta:g} (ends by {ends})" if encounter else f"{beta:g}"
    return best, failed_at, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--precision", default="float64", choices=["float32", "float64"])
    ap.add_argument("--start-box", type=float, default=0.0)
    ap.add_argument("--splits", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    bundle = load_policy(a.policy)
    print(f"{platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; {a.policy}, "
          f"precision {a.precision}, start box ±{a.start_box:g}, splits {a.splits}; β grid {BETAS}")  # fmt: skip
    print(f"{'pattern':>7} | {'largest β through the encounter':32} | {'certified steps where it fails':30} | {'s':>5} | "
          f"{'largest β for H = 50':20} | {'H=50: steps where it fails':26} | {'s':>5}")  # fmt: skip
    for p in (int(x) for x in a.patterns.split(",")):
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "patterns": (p,), "spoof_planner": True})
        bounds = ActorBounds(bundle.actor, cfg.goal, precision=a.precision)
        enc = walk(cfg, p, bounds, a.start_box, cfg.max_steps, True, a.splits)
        fixed = walk(cfg, p, bounds, a.start_box, 50, False, a.splits)
        print(f"{p:>7} | {enc[0]:32} | {enc[1]:30} | {enc[2]:5.0f} | {fixed[0]:20} | {fixed[1]:26} | {fixed[2]:5.0f}",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
