"""Coverage and width of the population bounds on the project's own rollouts.

A large-sample truth (the mean discounted return of TRUTH episodes of the shipped DDPG under a
condition) against many small-sample certificates (disjoint blocks of episodes with other seeds):
the fraction of blocks whose betting lower bound is <= the truth (target >= 1 - δ - 0.02), the
same for the upper bound, and the width at 1,000 episodes against the normal-approximation
half-width (target <= 1.5x) and against the distribution-free floor (mean - lo)·log(1/δ)/n.

    python bench/population_coverage.py [--truth 40000] [--block 100] [--blocks 200]
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np

from agents.checkpoint import load_policy
from certify.attacks.threats import Threat
from certify.runner.collect import collect
from certify.stats.bounded_means import betting_lower_bound, betting_upper_bound, normal_half_width
from certify.stats.return_support import return_support
from envs import EnvConfig


def returns(bundle, cfg, cond, n, seed, gamma):
    return collect(bundle.actor, cfg, cond, n, seed=seed, keep_trajectories=False).discounted_returns(gamma)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--truth", type=int, default=40_000)
    ap.add_argument("--block", type=int, default=100)
    ap.add_argument("--blocks", type=int, default=200)
    ap.add_argument("--delta", type=float, default=0.05)
    a = ap.parse_args()
    t0 = time.perf_counter()
    bundle = load_policy("policies/ddpg")
    gamma = 0.99
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 4, "spoof_planner": True})
    lo, hi = return_support(cfg, gamma)
    print(f"{platform.machine()}, Python {platform.python_version()}; support [{lo:.1f}, {hi:.2f}], delta {a.delta}")
    for cond in (Threat("clean"), Threat("fixed", 1.0)):
        truth = returns(bundle, cfg, cond, a.truth, 10_000_000, gamma)
        mu = float(truth.mean())
        sample = returns(bundle, cfg, cond, a.block * a.blocks, 0, gamma).reshape(a.blocks, a.block)
        low = np.array([betting_lower_bound(b, lo, a.delta, hi - lo) for b in sample])
        up = np.array([betting_upper_bound(b, hi, a.delta, hi - lo) for b in sample])
        big = sample.reshape(-1)[:1000]
        width = float(big.mean() - betting_lower_bound(big, lo, a.delta, hi - lo))
        floor = (big.mean() - lo) * math.log(1 / a.delta) / big.size
        print(f"{cond.spec():8} truth {mu:.3f} (sem {truth.std() / math.sqrt(truth.size):.3f}); blocks of {a.block}: "
              f"lower covers {np.mean(low <= mu):.3f}, upper covers {np.mean(up >= mu):.3f}; at 1000 episodes width "
              f"{width:.3f} = {width / normal_half_width(big, a.delta):.1f}x the normal half-width, "
              f"{width / floor:.2f}x the floor {floor:.3f}")  # fmt: skip
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
