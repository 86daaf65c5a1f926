"""How the learned attacks' strength depends on their training, on the shipped DDPG at ε = 1
(density 1, faithful spoofing, 100 episodes, seeds 0..99): Robust Sarsa against the width of the
action noise in its data, and the learned adversary against its training steps. Prints each
attack's mean return and training time; the critic PGD on the victim's own critic is the yardstick.

    python bench/learned_attacks.py [--noise 0.2,0.7,1.2,2.0] [--steps 1000,6000,20000,50000]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import torch

from agents import learned_adversary as la
from agents import robust_sarsa as rs
from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from agents.obs_attacks import CriticPGD, ObservationAttack
from envs import EnvConfig
from envs.rollout import run_episodes

POLICY = "policies/ddpg"


def attacked_return(victim, cfg, attack) -> float:
    wrap = lambda env: ObservationAttack(env, attack, victim, seed=0)  # noqa: E731
    return float(run_episodes(NumpyPolicy(victim.actor), cfg, 100, seed=0, wrap=wrap).reward.mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise", default="0.2,0.7,1.2,2.0")
    ap.add_argument("--steps", default="1000,6000,20000,50000")
    a = ap.parse_args()
    torch.set_num_threads(1)
    victim = load_policy(POLICY)
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 1, "spoof_planner": True})
    print(f"{platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; {POLICY}, eps 1")
    print(f"critic PGD (the victim's own critic): {attacked_return(victim, cfg, CriticPGD(1.0)):.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        for noise in (float(x) for x in a.noise.split(",")):
            t = time.perf_counter()
            side = rs.cached(POLICY, 1.0, Path(tmp), rs.RobustSarsaConfig(action_noise=noise))
            train_s = time.perf_counter() - t
            ret = attacked_return(victim, cfg, rs.SarsaPGD(1.0, rs.load(side, victim)))
            print(f"robust sarsa, action noise {noise:g}: {ret:.2f} (trained in {train_s:.0f} s)")
        for steps in (int(x) for x in a.steps.split(",")):
            t = time.perf_counter()
            side = la.cached(POLICY, 1.0, Path(tmp), la.AdversaryConfig(steps=steps))
            train_s = time.perf_counter() - t
            ret = attacked_return(victim, cfg, la.LearnedPerturbation(1.0, la.load(side, victim)))
            print(f"learned adversary, {steps} steps: {ret:.2f} (trained in {train_s:.0f} s)")


if __name__ == "__main__":
    main()
