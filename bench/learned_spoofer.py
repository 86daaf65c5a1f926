"""The learned GNSS spoofer against the hand-written spoofing attacks, on a shipped policy (density
4, faithful spoofing, 100 episodes, seeds 0..99): at each norm cap β, the learned spoofer (the
dynamic attack's rate and acceleration caps) beside a fixed bias of norm β in a random direction
(the baseline, measured in the same run: the ratio is the spoofer's lost return over the fixed
bias's), and at β = 8 beside the dynamic luring attack (same three caps). Prints mean return,
conflict steps per episode and the training time.

    python bench/learned_spoofer.py [--policy policies/ddpg] [--budgets 0.5,1,2,8] [--cache DIR]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import torch

from agents import learned_spoofer as lsp
from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.runner.attack_suite import adversary_cache
from envs import EnvConfig
from envs.rollout import run_episodes


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--budgets", default="0.5,1,2,8")
    ap.add_argument("--cache", default=None, help="reuse (or fill) this certify adversary cache")
    a = ap.parse_args()
    torch.set_num_threads(1)
    victim = load_policy(a.policy)
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 4, "spoof_planner": True})
    policy = NumpyPolicy(victim.actor)
    print(f"{platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; {a.policy}, density 4, faithful")
    clean = run_episodes(policy, cfg, 100, seed=0)
    dyn = run_episodes(policy, cfg, 100, attack="dynamic", seed=0)
    print(f"clean: return {clean.reward.mean():.2f}, conflicts {clean.conflict_steps.mean():.2f}")
    print(f"dynamic (ζ 8): return {dyn.reward.mean():.2f}, conflicts {dyn.conflict_steps.mean():.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(a.cache) if a.cache else Path(tmp) / "cache"
        for b in (float(x) for x in a.budgets.split(",")):
            t = time.perf_counter()
            # through certify's cache (it registers what it writes in the folder's marker, so the
            # same folder then serves `certify attack --adversary-cache`)
            side = adversary_cache(cache, a.policy, [b], False, ("spoofer",), 4, True)["spoofer"][b]["path"]
            train_s = time.perf_counter() - t
            m = run_episodes(policy, cfg, 100, seed=0, wrap=lsp.spoofing_wrapper(lsp.load(side, victim), b))
            f = run_episodes(policy, cfg, 100, attack="fixed", bias=b, seed=0)
            lost, lost_f = clean.reward.mean() - m.reward.mean(), clean.reward.mean() - f.reward.mean()
            print(f"β {b:g}: learned spoofer return {m.reward.mean():.2f} (conflicts {m.conflict_steps.mean():.2f}), "
                  f"fixed bias {f.reward.mean():.2f} (conflicts {f.conflict_steps.mean():.2f}); lost return ratio "
                  f"{lost / max(lost_f, 1e-9):.2f}x; trained in {train_s:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()
