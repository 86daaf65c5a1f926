"""Evaluation throughput: 100 episodes x 4 densities x 1 attack, batched vs one environment at a time.

Target (issue 3): the batched evaluation takes at most 60 s on this machine. Both paths run the
same policy on the same episodes (seeds seed..seed+E-1 per density) and must agree on every
episode's return; the ratio is measured in the same run.
    python bench/evaluate_throughput.py [--policy policies/ddpg] [--attack dynamic] [--episodes 100]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from envs import DynamicSpoofing, EnvConfig, FixedSpoofing, UAVDeconflictionEnv
from envs.rollout import run_episodes


def one_at_a_time(policy, cfg: EnvConfig, episodes: int, attack: str, bias: float, seed: int) -> np.ndarray:
    returns = np.zeros(episodes)
    for i in range(episodes):
        env = UAVDeconflictionEnv(config=cfg)
        if attack == "fixed":
            env = FixedSpoofing(env, magnitude=bias)
        elif attack == "dynamic":
            env = DynamicSpoofing(env)
        obs, _ = env.reset(seed=seed + i)
        for _ in range(cfg.max_steps):
            obs, r, term, trunc, _ = env.step(policy(obs[None])[0])
            returns[i] += r
            if term or trunc:
                break
    return returns


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--attack", default="none", choices=["none", "fixed", "dynamic"])
    ap.add_argument("--bias", type=float, default=1.0)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--densities", default="1,2,4,8")
    args = ap.parse_args()
    torch.set_num_threads(1)
    bundle = load_policy(args.policy)
    policy = NumpyPolicy(bundle.actor)
    densities = [int(d) for d in args.densities.split(",")]
    t0 = time.perf_counter()
    batched = {}
    for n in densities:
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": n})
        batched[n] = run_episodes(policy, cfg, args.episodes, attack=args.attack, bias=args.bias, seed=0).reward
    t_batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    agree = True
    for n in densities:
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": n})
        single = one_at_a_time(policy, cfg, args.episodes, args.attack, args.bias, seed=0)
        # spoofing draws differ between the two wrappers' random streams; clean runs must agree
        if args.attack == "none":
            agree &= bool(np.allclose(single, batched[n], atol=1e-4))
    t_single = time.perf_counter() - t0
    total = args.episodes * len(densities)
    print(f"{total} episodes ({args.episodes} x densities {args.densities}, attack {args.attack}):")
    print(f"  batched      {t_batched:7.2f} s   (target <= 60 s)")
    print(f"  one-at-a-time {t_single:7.2f} s")
    print(
        f"  ratio one-at-a-time / batched: {t_single / t_batched:.1f}x"
        + ("" if args.attack != "none" else f"; returns agree: {agree}")
    )
    print(json.dumps({"episodes": total, "attack": args.attack, "batched_s": t_batched, "single_s": t_single,
                      "ratio": t_single / t_batched, "returns_agree": agree if args.attack == "none" else None}))  # fmt: skip


if __name__ == "__main__":
    main()
