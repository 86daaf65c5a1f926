"""The report's attack suite: every threat of `certify attack` against the policy at each budget
(on episode seeds of its own), and the strongest per budget, which then joins the report's
conditions, so its certificate is computed like any other (the SA-DDPG evaluation protocol:
a policy is read against the worst attack found, beside the per-attack rows).

The strongest is chosen on the suite's seeds (SUITE_SEED_OFFSET + seed ..) and certified on the
report's own TD and population seeds: choosing the attack does not select the episodes its
statistics are computed on.
"""

from __future__ import annotations

from pathlib import Path

from certify.attacks.threats import Threat, ThreatContext, kinds

SUITE_SEED_OFFSET = 5_000_011
DEFAULT_BUDGETS = (1.0,)


def condition_of(spec: str) -> Threat:
    """The report condition that runs the suite's threat `spec` (transfer:ε is the paper's pgd:ε)."""
    th = Threat.parse(spec)
    if th.needs_nominal:  # the paper's spelling of the transfer PGD
        return Threat("pgd", th.budget)
    return th


def learned_models(cfg, kinds: tuple[str, ...]) -> dict:
    """kind -> budget -> cache entry of the learned threats named in cfg.threats (trained once per
    (policy weights, budget, config) into cfg.adversary_cache and reused from there)."""
    from certify.runner.attack_suite import adversary_cache

    if not kinds:
        return {}
    return adversary_cache(Path(cfg.adversary_cache), str(cfg.policy), list(cfg.threat_budgets), cfg.progress, kinds,
                           cfg.density, cfg.faithful)  # fmt: skip


def run_suite(run, learned: dict) -> dict:
    """attacks.json's layout (certify.runner.attack_suite.run_attacks) for the report's policy, density and
    spoofing mode, with `episodes` per threat."""
    from certify.runner.attack_suite import run_attacks

    cfg = run.cfg
    return run_attacks(run.bundle, run.env_cfg, list(cfg.threats), list(cfg.threat_budgets), cfg.episodes,
                       cfg.seed + SUITE_SEED_OFFSET, progress=False, policy_path=str(cfg.policy),
                       nominal_path=str(cfg.attacker), learned=learned, fresh=False)  # fmt: skip


def attack_suite(run) -> dict | None:
    """Every threat of cfg.threats at each of cfg.threat_budgets against the report's policy
    (learned threats trained or reused first; run.learned keeps them for the conditions), or None."""
    cfg = run.cfg
    if not cfg.threats:
        return None
    run.bar.set_postfix_str("attack suite")
    run.learned = learned_models(cfg, tuple(k for k in kinds(learned=True) if k in cfg.threats))
    suite = run_suite(run, run.learned)
    suite["threats"] = list(cfg.threats)
    suite["seeds"] = [cfg.seed + SUITE_SEED_OFFSET, cfg.seed + SUITE_SEED_OFFSET + cfg.episodes - 1]
    run.bar.update()
    return suite


def strongest_conditions(suite: dict) -> list[Threat]:
    """The strongest threat within each budget, as report conditions, in budget order, no repeats."""
    out: list[Threat] = []
    for entry in suite["budgets"].values():
        if entry["strongest"] is None:  # no threat of the suite within this budget
            continue
        c = condition_of(entry["strongest"])
        if c not in out:
            out.append(c)
    return out


def context_for(run, condition: Threat) -> ThreatContext:
    """What `condition` needs on the report's policy: the victim, the nominal model of the transfer
    PGD, and the learned model of a learned threat (from the suite's cache)."""
    model = None
    if condition.needs_learned_model:
        entry = run.learned.get(condition.kind, {}).get(condition.budget)
        if entry is None:
            raise ValueError(f"{condition.spec()}: no learned model (name {condition.kind} in --threats at this budget)")
        model = condition.kind_info.load_learned(entry["path"], run.bundle)
    return ThreatContext(victim=run.bundle, nominal=run.attacker, learned=model)
