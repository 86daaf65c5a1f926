"""The paper's forgetting value f^ε_π (eq. 18) of one batch of episodes.

f^ε_π = W1(TD errors of the nominal DDPG on clean episodes, TD errors of π on episodes under
PGD-ε), the TD errors of Algorithm 2 (signed, online networks), the PGD (10 steps) against the
nominal DDPG actor-critic: the paper's transfer attack. Both batches fly the same episode seeds.
Cost: two batches of `episodes` episodes, the attacked one with 10 PGD steps per env step.
Guarantee: an estimate (the W1 of two empirical distributions of one batch each).
"""

from __future__ import annotations

from agents.checkpoint import PolicyBundle


def forgetting_value(policy: PolicyBundle, nominal: PolicyBundle, eps: float, episodes: int, seed: int,
                     env_config=None) -> float:  # fmt: skip
    """f^ε_π on `episodes` episodes from `seed` (env_config: the policy's own unless given)."""
    from certify.attacks.threats import Threat, ThreatContext
    from certify.bounds.telescoping import paper_td
    from certify.runner.collect import collect
    from certify.stats.wasserstein import w1

    gamma = float(policy.meta.get("algo_config", {}).get("gamma", 0.99))
    cfg = policy.env_config if env_config is None else env_config
    ref_cfg = nominal.env_config if env_config is None else env_config
    ref = paper_td(collect(nominal.actor, ref_cfg, Threat("clean"), episodes, seed=seed), nominal, gamma)
    ep = collect(policy.actor, cfg, Threat("pgd", eps), episodes, seed=seed, context=ThreatContext(nominal=nominal))
    return float(w1(ref, paper_td(ep, policy, gamma)))
