"""The gradient GNSS search (`gradient-search`, certify/attacks/gnss_gradient.py) against its own
start, the derivative-free `varying-search`, measured in the same run: the shipped DDPG, faithful,
density 4, norm budget β = 1, episodes seeded 0..E-1. Prints the mean return of the start and of
the gradient search's kept sequences (env returns), the port's mean return after each Adam step,
the ratio of the lost return (gradient / start, against clean) and the time of each.

    python bench/gnss_gradient.py --episodes 10 --iterations 6 --lr 0.01
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.attacks.gnss_gradient import searched_gradient_bias
from certify.attacks.gnss_search import searched_varying_bias
from envs import EnvConfig
from envs.rollout import run_episodes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--lr", type=float, default=0.01)
    ap.add_argument("--budget", type=float, default=1.0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    victim = load_policy("policies/ddpg")
    policy = NumpyPolicy(victim.actor)
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 4, "spoof_planner": True})
    clean = run_episodes(policy, cfg, a.episodes, seed=0).reward.mean()
    t0 = time.perf_counter()
    start = searched_varying_bias(policy, cfg, a.episodes, 0, a.budget)
    t1 = time.perf_counter()
    found = searched_gradient_bias(victim.actor, cfg, a.episodes, 0, a.budget, iterations=a.iterations, lr=a.lr,
                                   start=start.schedules)  # fmt: skip
    t2 = time.perf_counter()
    s, g = start.metrics.reward.mean(), found.metrics.reward.mean()
    print(f"clean {clean:.2f}; varying-search {s:.2f} ({t1 - t0:.0f} s); gradient-search from it {g:.2f} "
          f"({t2 - t1:.0f} s, {a.iterations} Adam steps of {a.lr:g}); lost-return ratio gradient / start "
          f"{(clean - g) / (clean - s):.3f}; episodes improved {int(np.sum(found.metrics.reward < start.metrics.reward))}"
          f" of {a.episodes}")  # fmt: skip
    print("port mean return per Adam step:", ", ".join(f"{r / a.episodes:.2f}" for r in found.port_returns))


if __name__ == "__main__":
    main()
