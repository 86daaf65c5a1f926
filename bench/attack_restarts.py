"""The critic attack's strength against its PGD budget and step rule on the shipped DDPG (ε = 1,
density 1, the observation-only setting the attack does not depend on): few long restarts
against many short ones, then momentum (MI-FGSM) with and without the best iterate kept, the
defaults of `critic` (10 steps x 16 restarts) and `momentum` (10 x 48, μ 0.5, best iterate)
among them. Prints each configuration's mean return, the return it takes from the victim as a
ratio of the `critic` default's (measured in the same run), and its wall time.
"""

from __future__ import annotations

import argparse
import time

import torch

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from agents.obs_attacks import CriticPGD, MomentumCriticPGD, ObservationAttack
from envs import EnvConfig
from envs.rollout import run_episodes

# (steps, restarts, momentum, best iterate); the first is the critic attack's default, the baseline
CONFIGS = ((10, 16, 0.0, False), (30, 1, 0.0, False), (30, 4, 0.0, False), (10, 24, 0.0, False),
           (10, 16, 0.9, False), (10, 16, 0.5, True), (10, 48, 0.5, True))  # fmt: skip


def main(episodes: int = 100) -> None:
    torch.set_num_threads(1)
    victim = load_policy("policies/ddpg")
    policy = NumpyPolicy(victim.actor)
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 1})
    clean = run_episodes(policy, cfg, episodes, seed=0).reward.mean()
    print(f"clean return {clean:.2f} ({episodes} episodes)")
    base = None
    for steps, restarts, mu, best in CONFIGS:
        attack = (CriticPGD(1.0, steps=steps, restarts=restarts) if mu == 0 and not best else
                  MomentumCriticPGD(1.0, steps, restarts, mu, best_iterate=best))  # fmt: skip
        t0 = time.perf_counter()
        m = run_episodes(policy, cfg, episodes, seed=0, wrap=lambda e, a=attack: ObservationAttack(e, a, victim, seed=0))
        drop = clean - m.reward.mean()
        base = drop if base is None else base
        print(f"critic PGD eps 1, {steps:2d} steps x {restarts:2d} restarts, momentum {mu:.1f}, best iterate "
              f"{'yes' if best else 'no ':3}: return {m.reward.mean():8.2f} (drop {drop:6.1f}, {drop / base:.2f}x the "
              f"critic default's) in {time.perf_counter() - t0:.1f} s")  # fmt: skip


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    main(p.parse_args().episodes)
