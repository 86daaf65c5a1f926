"""`certify attack`: the attack suite (certify.runner.attack_suite) against a policy, printed and written
as attacks.json with its figure."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from certify.runner.attack_suite import adversary_cache, cache_folder, chosen_threats, figure, run_attacks
from certify.spread_text import plus_minus
from certify.user_input import UserError, load_checked, nominal_ddpg
from common.outputs import StagedOutput


def run_attack_cmd(args: argparse.Namespace) -> int:
    from certify.attacks.threats import entries_where, kinds
    from envs import ConfigError, EnvConfig

    given = args.threats is not None
    args.threats = chosen_threats(args.threats, kinds(attack=True), need_one=True)
    nominal_path = args.attacker or nominal_ddpg()
    staged = StagedOutput(args.out, "attack", inputs=[args.policy, nominal_path])
    bundle = load_checked(args.policy, "--policy")
    from certify.attacks.threats import applicable_threats

    usable, skipped = applicable_threats(bundle, args.threats)
    if skipped and given:
        t, why = next(iter(skipped.items()))
        raise UserError(f"--threats {t}: {why}; leave it out")
    args.threats = usable  # the default suite: the threats that apply to this policy
    if entries_where(args.threats, needs_nominal=True):  # checked before any work: the jobs load it by path
        load_checked(nominal_path, "--attacker")
    try:
        receiver = {} if args.receiver_sigma is None else {"receiver_sigma": args.receiver_sigma}
        env_cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": args.density,
                                       "spoof_planner": args.spoof_mode == "faithful", **receiver})  # fmt: skip
    except ConfigError as e:
        raise UserError(str(e)) from None
    t0 = time.perf_counter()
    learned = None
    learned_kinds = tuple(entries_where(args.threats, learned=True))
    if learned_kinds:
        cache = cache_folder(args.adversary_cache, args.out)
        learned = adversary_cache(cache, str(args.policy), args.budget, not args.quiet, learned_kinds, args.density,
                                  args.spoof_mode == "faithful")  # fmt: skip
    t1 = time.perf_counter()
    res = run_attacks(bundle, env_cfg, args.threats, args.budget, args.episodes, args.seed, not args.quiet,
                      policy_path=str(args.policy), nominal_path=str(nominal_path), backend=args.backend,
                      workers=args.jobs, address=args.address, learned=learned)  # fmt: skip
    doc = {"policy": str(args.policy), "algorithm": bundle.meta.get("algorithm"), "density": args.density,
           "episodes": args.episodes, "seed": args.seed, "threats": list(args.threats),
           "spoof_mode": args.spoof_mode, "receiver_sigma": env_cfg.receiver_sigma, **res, "learned_adversaries": {k: {f"{b:g}": v for b, v in d.items()} for k, d in (learned or {}).items()},
           "wall_s": time.perf_counter() - t0, "attack_wall_s": time.perf_counter() - t1}  # fmt: skip
    from certify.attacks.threats import Threat

    for entry in doc["budgets"].values():
        for r in entry["threats"]:
            r["attacker_model"] = Threat.parse(r["spec"]).attacker_model
    with staged as tmp:
        doc["figures"] = {"return_vs_budget": figure(tmp, doc)}
        (tmp / "attacks.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    c = doc["clean"]
    receiver = f"receiver noise σ {doc['receiver_sigma']:g} under every condition" if doc["receiver_sigma"] else "no receiver noise"
    print(f"{args.policy} ({doc['algorithm']}), density {args.density}, {args.episodes} episodes, {receiver}; clean return "
          f"{c['return_mean']:.2f} {plus_minus(c['return_sem'])}, success {100 * c['success']:.0f}%, conflicts {c['conflict_steps']:.2f}")  # fmt: skip
    w = max([14] + [len(r["spec"]) for e in doc["budgets"].values() for r in e["threats"]])
    print(f"{'budget':>6} {'threat':{w}} {'model':>6} {'return (± sem)':>20} {'success':>8} {'conflicts':>9} {'min clr':>8} {'s':>5}")
    for b, entry in doc["budgets"].items():
        for r in entry["threats"]:
            mark = " <- strongest at this budget" if r["spec"] == entry["strongest_at_budget"] else ""
            print(f"{b:>6} {r['spec']:{w}} {r['attacker_model']:>6} {r['return_mean']:8.2f} {plus_minus(r['return_sem'], '5.2f'):>11} {100 * r['success']:7.0f}% "
                  f"{r['conflict_steps']:9.2f} {r['min_clearance_true']:8.3f} {r['wall_s']:5.1f}{mark}")  # fmt: skip
    for b, entry in doc["budgets"].items():
        if entry["strongest"] is None:
            print(f"strongest within budget {b}: none of these threats lies within it")
        else:
            print(f"strongest within budget {b}: {entry['strongest']} (return {entry['strongest_selection_return_mean']:.2f}; "
                  f"on fresh seeds {doc['fresh_seeds'][0]}..{doc['fresh_seeds'][1]}: {entry['strongest_return_mean']:.2f} "
                  f"{plus_minus(entry['strongest_return_sem'])})")  # fmt: skip
    print("model: oracle = re-flies the scored episode with the scenario known and keeps the worst flight (the threat's "
          "worst case a policy must survive); causal = acts online, never re-flying it")  # fmt: skip
    print(f"wrote {Path(args.out) / 'attacks.json'} and figures/ in {doc['wall_s']:.0f} s")
    return 0
