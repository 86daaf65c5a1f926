"""`certify report`: the certificate of a trained policy, per attack (see certify.report.pipeline)."""

from __future__ import annotations

import argparse
from pathlib import Path

from certify.user_input import UserError, load_checked, nominal_ddpg, shipped


def default_policy() -> Path:
    for name in ("curad", "ar_alpha0.1"):
        try:
            return shipped(name)
        except UserError:
            continue
    raise UserError("no shipped policy found (see CERTIFY_POLICIES); pass --policy")


def run_report_cmd(args: argparse.Namespace) -> int:
    from certify.attacks.threats import distinct
    from certify.report.config import DEFAULT_ATTACKS, ReportConfig
    from certify.report.pipeline import run_report
    from certify.report.render import print_summary
    from certify.report.suite import condition_of
    from common.outputs import check_output_dir

    try:  # transfer:ε is the paper's pgd:ε (condition_of)
        attacks = [condition_of(a) for a in (args.attacks or DEFAULT_ATTACKS.split(","))]
        distinct(attacks)  # pgd:1 and transfer:1.0 are one condition
    except ValueError as e:
        raise UserError(str(e)) from None
    from certify.attacks.threats import entries_where, kinds
    from certify.report.suite import DEFAULT_BUDGETS
    from certify.runner.attack_suite import cache_folder, chosen_threats

    threats = tuple(chosen_threats(args.threats, kinds(suite_default=True)))
    cache = cache_folder(args.adversary_cache, args.out) if entries_where(threats, learned=True) else None
    policy = Path(args.policy) if args.policy else default_policy()
    attacker = Path(args.attacker) if args.attacker else nominal_ddpg()
    check_output_dir(Path(args.out), "report", inputs=[policy, attacker])  # before reading anything
    load_checked(policy, "--policy")
    load_checked(attacker, "--attacker")
    cfg = ReportConfig(policy=policy, attacker=attacker, attacks=attacks, episodes=args.episodes, out=Path(args.out),
                       seed=args.seed, delta=args.delta, density=args.density, noise_policies=args.noise_policies,
                       faithful=args.spoof_mode == "faithful",
                       lipsdp=not args.no_lipsdp, progress=not args.quiet,
                       population_episodes=args.population_episodes, bootstrap_resamples=args.bootstrap_resamples,
                       smoothing_budgets=args.smoothing, smoothing_episodes=args.smoothing_episodes, threats=threats,
                       threat_budgets=tuple(args.threat_budgets or DEFAULT_BUDGETS), adversary_cache=cache)  # fmt: skip
    report = run_report(cfg)
    print_summary(report)
    print(f"wrote {cfg.out}/report.md, report.html, report.json, td_samples.npz, figures/")
    return 0
