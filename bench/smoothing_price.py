"""The price of GNSS smoothing per σ: each policy flown in the faithful mode (flow field and actor on
the perceived position) with a fresh N(0, σ² I₃) offset on the perceived position at reset and every
step (the `gnss-seq` smoothing noise, envs/position_smoothing.py), against the same policy without
it on the same episodes (σ = 0, the baseline of the same run): discounted return (the smoothing
certificate's), goal rate, conflict steps. For a policy trained with the noise in the loop
(`certify train ddpg --smoothing-sigma σ`) beside one trained without it. `--blind` adds, per
policy, the floor a certificate should clear: the same policy flown on pure noise observations
(N(mean, std²) of its own normalizer, agents.action_spread.NoiseObservations) on the same
episodes; the best constant action is a policy of its own (policies/fixed_action/seed_0).

    python bench/smoothing_price.py [--policies DDPG=policies/ddpg,S=runs/smooth/seed_0]
                                    [--sigmas 0,1.118,2.236,4.472,8.944] [--episodes 300] [--density 4] [--blind]
"""

from __future__ import annotations

import argparse
import math
import platform
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="DDPG=policies/ddpg,CurAd=policies/curad")
    ap.add_argument("--sigmas", default="0,1.118,2.236,4.472,8.944")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--density", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blind", action="store_true", help="also fly each policy on pure noise observations (σ = 0)")
    a = ap.parse_args(argv)
    import numpy as np
    import torch

    from agents.checkpoint import load_policy
    from certify.bounds.telescoping import td_form
    from certify.smoothing.certificate import SmoothingSetup, _returns
    from common.torch_threads import single_threaded
    from envs import EnvConfig

    sigmas = [float(x) for x in a.sigmas.split(",")]
    if sigmas[0] != 0:
        sigmas = [0.0, *sigmas]
    print(f"{platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; density {a.density}, "
          f"{a.episodes} episodes per cell (seeds from {a.seed}), faithful mode; discounted returns ± sem")  # fmt: skip
    print("| policy | σ | discounted return | price (vs σ = 0) | goal | conflict-free | CPU-s |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with single_threaded():
        for spec in a.policies.split(","):
            name, path = spec.split("=", 1)
            bundle = load_policy(path)
            cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": a.density, "spoof_planner": True})
            _, gamma = td_form(bundle)
            s = SmoothingSetup(bundle.actor, bundle.normalizer.std.numpy(), cfg, gamma, (0.0, 0.0), None, seed=a.seed)
            base = None
            for sigma in sigmas:
                t0 = time.process_time()
                g, goal, safe = _returns(s, "gnss-seq", sigma, a.episodes, a.seed)
                base = g.mean() if base is None else base
                sem = g.std(ddof=1) / math.sqrt(g.size)
                print(f"| {name} | {sigma:g} | {g.mean():.2f} ± {sem:.2f} | {g.mean() - base:+.2f} | {np.mean(goal):.2f} | "
                      f"{np.mean(safe):.2f} | {time.process_time() - t0:.1f} |", flush=True)  # fmt: skip
            if a.blind:
                t0 = time.process_time()
                g, goal, safe = _blind(bundle, cfg, gamma, a.episodes, a.seed)
                sem = g.std(ddof=1) / math.sqrt(g.size)
                print(f"| {name} on noise observations | 0 | {g.mean():.2f} ± {sem:.2f} | {g.mean() - base:+.2f} | "
                      f"{np.mean(goal):.2f} | {np.mean(safe):.2f} | {time.process_time() - t0:.1f} |", flush=True)  # fmt: skip
    return 0


def _blind(bundle, cfg, gamma: float, episodes: int, seed: int):
    """(discounted returns, goal, conflict-free) of the policy flown on N(mean, std²) noise
    observations of its own normalizer (no attack, no smoothing), episodes seeded seed, seed + 1, ..."""
    from agents.action_spread import NoiseObservations
    from certify.attacks.threats import Threat
    from certify.runner.collect import collect
    from envs.vector_env import UAVDeconflictionVectorEnv

    norm = bundle.normalizer
    env = NoiseObservations(UAVDeconflictionVectorEnv(episodes, config=cfg), norm.mean.numpy(), norm.std.numpy(),
                            seed + 7_919)  # fmt: skip
    ep = collect(bundle.actor, cfg, Threat("clean"), episodes, seed=seed, keep_trajectories=False, env=env)
    return ep.discounted_returns(gamma), ep.terminated, ep.conflict_steps == 0


if __name__ == "__main__":
    raise SystemExit(main())
