"""The critic attack's strength against its PGD budget on the shipped DDPG (ε = 1, density 1,
100 episodes, the observation-only setting the attack does not depend on): few long restarts
against many short ones, the default (10 steps x 16 restarts) among them. Prints the mean
return and the wall time of each configuration, and the clean return as the baseline.
"""

from __future__ import annotations

import time

import torch

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from agents.obs_attacks import CriticPGD, ObservationAttack
from envs import EnvConfig
from envs.rollout import run_episodes

CONFIGS = ((30, 1), (30, 4), (10, 16), (10, 24))  # (steps, restarts)


def main(episodes: int = 100) -> None:
    torch.set_num_threads(1)
    victim = load_policy("policies/ddpg")
    policy = NumpyPolicy(victim.actor)
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 1})
    clean = run_episodes(policy, cfg, episodes, seed=0).reward.mean()
    print(f"clean return {clean:.2f} ({episodes} episodes)")
    for steps, restarts in CONFIGS:
        attack = CriticPGD(1.0, steps=steps, restarts=restarts)
        t0 = time.perf_counter()
        m = run_episodes(policy, cfg, episodes, seed=0, wrap=lambda e, a=attack: ObservationAttack(e, a, victim, seed=0))
        print(f"critic PGD eps 1, {steps:2d} steps x {restarts:2d} restarts: return {m.reward.mean():8.2f} "
              f"(drop {clean - m.reward.mean():.1f}) in {time.perf_counter() - t0:.1f} s")  # fmt: skip


if __name__ == "__main__":
    main()
