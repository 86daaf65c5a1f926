"""Certify a policy from Python: fly it clean and under a threat, then the population lower bound
on its expected discounted return under that threat and the upper bound on the gap to the clean
return (betting bounds, Waudby-Smith & Ramdas 2023, statistical at the given δ), and, for a GNSS
threat, the offset set `certify verify` would check. The same numbers the report's certificates
hold (certify/bounds/certificate.py), without the rest of the report.

    python examples/certify_a_policy.py --policy policies/curad --threat fixed:1 --episodes 300
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=str(ROOT / "policies" / "curad"))
    p.add_argument("--threat", default="fixed:1", help="any threat spec of certify attack (fixed:1, critic:1, dynamic, ...)")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--density", type=int, default=4)
    p.add_argument("--delta", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)

    from agents.checkpoint import load_policy
    from certify.attacks.threats import Threat, ThreatContext
    from certify.bounds.certificate import population_bounds
    from certify.runner.collect import collect
    from certify.stats.return_support import return_support
    from envs import EnvConfig

    bundle = load_policy(a.policy)
    nominal = load_policy(ROOT / "policies" / "ddpg")  # the transfer PGD's model, should the threat be one
    gamma = float(bundle.meta.get("algo_config", {}).get("gamma", 0.99))
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": a.density, "spoof_planner": True})
    threat = Threat.parse(a.threat)
    ctx = ThreatContext(victim=bundle, nominal=nominal)
    clean = collect(bundle.actor, cfg, Threat("clean"), a.episodes, seed=a.seed, keep_trajectories=False)
    attacked = collect(bundle.actor, cfg, threat, a.episodes, seed=a.seed, keep_trajectories=False, context=ctx)
    g_k, g_a = clean.discounted_returns(gamma), attacked.discounted_returns(gamma)
    support = return_support(cfg, gamma)  # sound: every return an episode of this env can have
    pop = population_bounds(g_a, g_k, support, a.delta)
    print(f"{bundle.meta.get('algorithm')} at density {a.density}, {a.episodes} episodes each (seeds {a.seed}..), "
          f"discounted returns (γ = {gamma:g}); sound return support [{support[0]:.4g}, {support[1]:.4g}]")  # fmt: skip
    print(f"  clean      mean {g_k.mean():9.3f} ± {g_k.std(ddof=1) / np.sqrt(g_k.size):.3f} (sem; estimate)")
    print(f"  {threat.spec():<10} mean {g_a.mean():9.3f} ± {g_a.std(ddof=1) / np.sqrt(g_a.size):.3f} (sem; estimate; "
          f"{threat.attacker_model} attacker)")  # fmt: skip
    print(f"  E G under {threat.spec()} >= {pop.lower_a:.3f}   (statistical: betting, with probability >= 1-{a.delta:g} "
          "together with the next line)")  # fmt: skip
    print(f"  |E G_A - E G_clean| <= {pop.gap_upper:.3f}   (statistical: the four betting bounds at δ/4 each)")
    vt = threat.verifier_threat(cfg.dt)
    if vt is not None:
        beta, rate = vt.checked_set(cfg.max_steps)
        print(f"  certify verify --threat {threat.spec()} checks ||b_t||∞ <= {beta:g}"
              + ("" if rate is None else f", ||b_t - b_(t-1)||∞ <= {rate:g}") + " (a proof, no statistics)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
