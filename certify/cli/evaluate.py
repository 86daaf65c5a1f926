"""`certify evaluate`: episodes of a trained policy per traffic density under one attack."""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

from certify.spread_text import plus_minus
from certify.user_input import UserError
from common.outputs import StagedOutput


def run_evaluate(args: argparse.Namespace) -> int:
    from agents.checkpoint import CheckpointError, load_policy
    from certify.attacks.threats import command_threat
    from certify.runner.sweep import check_threat
    from envs import ConfigError, EnvConfig

    try:
        threat = check_threat(command_threat(args.attack, args.bias).spec())
    except ValueError as e:
        raise UserError(f"--attack: {e}") from None
    densities = args.densities
    staged = StagedOutput(args.out, "evaluate", inputs=[args.policy])  # checked now, before the work
    try:
        bundle = load_policy(args.policy)
        for n in densities:
            EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": n})
    except (CheckpointError, ConfigError) as e:
        raise UserError(str(e)) from None
    if threat != "none":
        from .sweep import refuse_inapplicable

        refuse_inapplicable({str(args.policy): bundle}, [threat], "--attack")

    from certify.runner.sweep import EvalJob, MemoryStore, metrics_from, run_sweep

    faithful = args.spoof_mode == "faithful"
    jobs = [EvalJob(str(args.policy), str(bundle.meta.get("algorithm")), threat, n, args.seed, 0, args.episodes,
                    faithful, weights=bundle.meta["weights_sha256"]) for n in densities]  # fmt: skip
    raw = run_sweep(jobs, MemoryStore(), backend=args.backend, workers=args.jobs, address=args.address,
                    desc=f"evaluate ({args.attack})")  # fmt: skip
    results = []
    for n, r in zip(densities, raw, strict=True):
        m = metrics_from(r)
        results.append({"density": n, "rows": m.rows(), "summary": m.summary()})

    out = Path(args.out)
    with staged as tmp:
        _write(tmp, args, bundle, results)
    print(f"wrote {out / 'episodes.csv'} and {out / 'summary.json'}")
    return 0


def _write(tmp: Path, args: argparse.Namespace, bundle, results: list[dict]) -> None:
    from common.atomic_io import atomic_write_json, atomic_write_text

    buf = io.StringIO()
    fields = ["density", "episode", *results[0]["rows"][0].keys()]
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in results:
        for i, row in enumerate(r["rows"]):
            w.writerow({"density": r["density"], "episode": i, **row})
    atomic_write_text(tmp / "episodes.csv", buf.getvalue())
    from certify.attacks.threats import takes_bias

    summary = {
        "policy": str(args.policy),
        "algorithm": bundle.meta.get("algorithm"),
        "attack": args.attack,
        "bias": args.bias if takes_bias(args.attack) else None,
        "spoof_mode": args.spoof_mode,
        "episodes": args.episodes,
        "seed": args.seed,
        "actor": "agent (deterministic)",
        "densities": {str(r["density"]): r["summary"] for r in results},
    }
    atomic_write_json(tmp / "summary.json", summary)
    print(
        f"{bundle.meta.get('algorithm')} under {args.attack} ({summary['spoof_mode']}), {args.episodes} episodes per density"
    )
    print(f"{'N':>2} {'success':>8} {'steps':>7} {'return':>16} {'conflicts':>9} {'min clr':>8} {'diverg':>7}")
    for r in results:
        s = r["summary"]
        print(
            f"{r['density']:>2} {100 * s['success']['mean']:7.1f}% {s['steps']['mean']:7.1f} "
            f"{s['reward']['mean']:8.2f} {plus_minus(s['reward']['std'], '5.2f', kind='std'):>7} {s['conflict_steps']['mean']:9.2f} "
            f"{s['min_clearance_true']['mean']:8.3f} {s['divergence']['mean']:7.3f}"
        )
