"""`certify rollout`: the IFDS planner flown clean and under spoofing, metrics per density."""

from __future__ import annotations

import argparse

from certify.user_input import UserError
from common.atomic_io import atomic_write_json
from common.outputs import check_output_file
from common.progress import progress
from envs import ConfigError, EnvConfig, IFDSPlanner


def run_rollout(args: argparse.Namespace) -> int:
    densities = args.densities
    attacks = args.attacks
    from certify.attacks.threats import ThreatContext, command_threat

    threats = {}
    for a in attacks:
        try:
            threats[a] = command_threat(a, args.bias)
        except ValueError as e:
            raise UserError(f"--attacks: {e}") from None
        if threats[a].kind_info.space == "observation" or threats[a].learned:
            raise UserError(f"--attacks: {a} attacks a learned policy's networks; the IFDS planner has none "
                            "(use certify attack --policy)")  # fmt: skip
    if args.json_out is not None:
        check_output_file(args.json_out, flag="--json")
    planner = IFDSPlanner()
    results = []
    jobs = [(a, n) for a in attacks for n in densities]
    for attack, n in progress(jobs, desc="rollout", unit="setting"):
        try:
            cfg = EnvConfig(num_obstacles=n, spoof_planner=args.spoof_planner)
        except ConfigError as e:
            raise UserError(str(e)) from None
        m = threats[attack].metrics(cfg, args.episodes, args.seed, ThreatContext(policy=planner))
        results.append({"attack": attack, "density": n, "summary": m.summary()})

    mode = "spoof_planner" if args.spoof_planner else "observation-only spoofing"
    print(f"IFDS planner (rho0, sigma0, theta) = {planner.params}, {args.episodes} episodes each, {mode}")
    head = (
        f"{'attack':8} {'N':>2} {'success':>8} {'steps':>7} {'return':>9} {'conflicts':>9} {'min clr':>8} {'diverg':>7}"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        s = r["summary"]
        print(
            f"{r['attack']:8} {r['density']:>2} {100 * s['success']['mean']:7.1f}% {s['steps']['mean']:7.1f} "
            f"{s['reward']['mean']:9.2f} {s['conflict_steps']['mean']:9.2f} "
            f"{s['min_clearance_true']['mean']:8.3f} {s['divergence']['mean']:7.3f}"
        )
    if args.json_out:
        atomic_write_json(
            args.json_out,
            {"planner": list(planner.params), "bias": args.bias, "mode": mode, "seed": args.seed, "results": results},
        )
        print(f"wrote {args.json_out}")
    return 0
