"""The foreign-policy forms of `certify evaluate`, `attack` and `report` (--policy MODEL.zip
--env ENV_ID): each loads the model (sb3_zip, nothing unpickled), checks it against the env, and
writes its output folder atomically (common.outputs.StagedOutput)."""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path

from certify.foreign import attacks
from certify.foreign.gym_env import EnvSpecError, fly, load
from certify.foreign.sb3_zip import ForeignModelError
from certify.spread_text import mean_std_sem, plus_minus
from certify.user_input import UserError
from common.outputs import StagedOutput


def one_line_errors(run):
    """A foreign command whose model, env or option refusals, wherever they arise (loading, or an
    env that returns a NaN mid-episode), end as the CLI's one-line error."""
    import functools

    from certify.foreign.report import SupportError

    @functools.wraps(run)
    def wrapped(args: argparse.Namespace) -> int:
        try:
            return run(args)
        except (ForeignModelError, EnvSpecError, attacks.AttackChoiceError, SupportError) as e:
            raise UserError(str(e)) from None

    return wrapped


def loaded(args: argparse.Namespace):
    """The model, with the VecNormalize statistics saved beside it used unless --vecnormalize names
    others or --no-vecnormalize refuses them (certify.foreign.locate); what was used is said on
    stderr and in the model's metadata. args.policy / args.vecnormalize become the files used, so
    worker processes load the same ones."""
    import sys

    from certify.foreign.locate import locate

    # a refusal here is the one-line error of the command's @one_line_errors
    where = locate(args.policy, args.env, getattr(args, "vecnormalize", None), getattr(args, "no_vecnormalize", False))
    args.policy, args.vecnormalize = str(where.model), (str(where.vecnormalize) if where.vecnormalize else None)
    policy = load(args.policy, args.env, args.vecnormalize, getattr(args, "activation", None))
    policy.meta["vecnormalize_file"] = args.vecnormalize
    policy.meta["vecnormalize_source"] = where.how
    if where.how == "found beside the model":
        used = "using its observation statistics" if policy.meta["vecnormalize"] else \
            "it does not normalize observations (norm_obs=False), so none are applied"  # fmt: skip
        print(f"certify: note: VecNormalize file {where.vecnormalize} found beside the model: {used} "
              "(--no-vecnormalize to fly without it)", file=sys.stderr)  # fmt: skip
    elif "refused" in where.how:
        print(f"certify: note: VecNormalize file {where.how}: observations enter unnormalized", file=sys.stderr)
    return policy


def _threats(args, policy, default):
    try:
        return attacks.chosen(args.threats, policy, default)
    except attacks.AttackChoiceError as e:
        raise UserError(str(e)) from None


@one_line_errors
def run_attack(args: argparse.Namespace) -> int:
    from certify.runner.attack_suite import figure as _figure

    staged = StagedOutput(args.out, "attack", inputs=[args.policy])
    policy = loaded(args)
    threats = _threats(args, policy, attacks.default_threats(policy))
    budgets = args.budget or [0.1, 0.2]
    episodes = args.episodes or 64
    res = attacks.run(policy, args.env, threats, budgets, episodes, args.seed, not args.quiet, jobs=args.jobs,
                      source=attacks.model_source(args))  # fmt: skip
    res.pop("_clean")
    for e in res["budgets"].values():
        for r in e["threats"]:
            r.pop("_returns")
    doc = {"policy": str(args.policy), "env": args.env, "algorithm": policy.algorithm, "model": policy.meta,
           "episodes": episodes, "seed": args.seed, "threats": threats, **res}  # fmt: skip
    with staged as tmp:
        doc["figures"] = {"return_vs_budget": _figure(tmp, doc, "budget ε (ℓ∞ ball, σ units)")}
        (tmp / "attacks.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    c = doc["clean"]
    print(f"{args.policy} ({policy.algorithm}) on {args.env}, {episodes} episodes; clean return "
          f"{mean_std_sem(c['return_mean'], c['return_std'], c['return_sem'])}")  # fmt: skip
    print(f"{'budget':>6} {'threat':14} {'return (± sem)':>22} {'s':>6}")
    for b, entry in doc["budgets"].items():
        for r in entry["threats"]:
            mark = " <- strongest at this budget" if r["spec"] == entry["strongest_at_budget"] else ""
            print(f"{b:>6} {r['spec']:14} {r['return_mean']:9.2f} {plus_minus(r['return_sem'], '6.2f'):>8} {r['wall_s']:6.1f}{mark}")
    for b, entry in doc["budgets"].items():
        print(f"strongest within budget {b}: {entry['strongest']} (return {entry['strongest_return_mean']:.2f})")
    print(f"wrote {Path(args.out) / 'attacks.json'} and figures/")
    return 0


def _attack(spec: str, policy, args: argparse.Namespace):
    """--attack KIND:EPS for a foreign policy: the attack built (a learned one trained), or a one-line refusal."""
    import math

    kind, _, eps = spec.partition(":")
    try:
        b = float(eps)
    except ValueError:
        b = math.nan
    if not (math.isfinite(b) and 0 <= b <= 100):
        raise UserError(f"--attack {spec}: for a foreign policy give KIND:EPS, EPS in 0..100, KIND one of "
                        f"{', '.join(attacks.default_threats(policy))}")  # fmt: skip
    _threats(argparse.Namespace(threats=[kind]), policy, ())
    return attacks.make_attack(kind, b, policy, args.env, seed=args.seed)


@one_line_errors
def run_evaluate(args: argparse.Namespace) -> int:
    staged = StagedOutput(args.out, "evaluate", inputs=[args.policy])
    policy = loaded(args)
    spec = args.attack or "none"
    attack = None if spec == "none" else _attack(spec, policy, args)
    ep = fly(policy, args.env, args.episodes, args.seed, attack=attack)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["episode", "seed", "return", "length"])
    for i, (r, n) in enumerate(zip(ep.returns, ep.lengths, strict=True)):
        w.writerow([i, args.seed + i, repr(float(r)), int(n)])
    summary = {"policy": str(args.policy), "env": args.env, "model": policy.meta, "attack": spec,
               "episodes": args.episodes, "seed": args.seed, **ep.metrics()}  # fmt: skip
    with staged as tmp:
        (tmp / "episodes.csv").write_text(buf.getvalue())
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    print(f"{policy.algorithm} on {args.env} under {spec}, {args.episodes} episodes: return "
          f"{mean_std_sem(summary['return_mean'], summary['return_std'], summary['return_sem'])}, "
          f"length {summary['length_mean']:.1f}")  # fmt: skip
    print(f"wrote {Path(args.out) / 'episodes.csv'} and {Path(args.out) / 'summary.json'}")
    return 0


@one_line_errors
def run_report(args: argparse.Namespace) -> int:
    from certify.foreign import report

    staged = StagedOutput(args.out, "report", inputs=[args.policy])
    policy = loaded(args)
    try:
        doc = report.build(policy, args.env, args, progress=not args.quiet)
    except (attacks.AttackChoiceError, report.SupportError) as e:
        raise UserError(str(e)) from None
    with staged as tmp:
        report.write(tmp, doc)
    print(report.markdown(doc) if not args.quiet else "", end="")
    print(f"wrote {Path(args.out) / 'report.md'} and report.json in {doc['wall_s']:.0f} s")
    return 0


@one_line_errors
def run_monitor(args: argparse.Namespace) -> int:
    from certify.foreign import monitor

    staged = StagedOutput(args.out, "monitor", inputs=[args.policy])
    policy = loaded(args)
    if policy.critic is None:
        raise UserError(f"the TD-gap monitor needs a Q-function and a {policy.algorithm} model has none (its value net is V(s))")
    spec = args.attack or "critic:0.1"
    attack = _attack(spec, policy, args)
    try:
        res = monitor.evaluate(policy, args.env, attack, args.episodes, args.calibration, args.clean_test,
                               args.false_alarm, args.window, args.seed, args.threshold_rule, args.threshold_delta)  # fmt: skip
    except ValueError as e:  # certify.monitor.calibration: too few clean episodes for the rate
        raise UserError(str(e)) from None
    doc = {"policy": str(args.policy), "env": args.env, "model": policy.meta, "attack": spec, "episodes": args.episodes,
           "calibration": args.calibration, "clean_test": args.clean_test, "false_alarm": args.false_alarm,
           "threshold_rule": args.threshold_rule,
           "window": args.window, "seed": args.seed, **res}  # fmt: skip
    with staged as tmp:
        (tmp / "monitor.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    print(f"TD-gap monitor on {policy.algorithm} / {args.env} under {spec} (γ = {res['gamma']:g}, {res['gamma_source']}); "
          f"thresholds at false-alarm rate {args.false_alarm:g} per clean episode from {args.calibration} clean episodes "
          f"({args.threshold_rule} rule)")  # fmt: skip
    print(f"  delta_A = W1(TD attacked, TD clean) = {res['delta_A']['value']:.4f} (exact for the samples)")
    for name, d in res["detectors"].items():
        rate = "n/a" if d["detection_rate"] is None else f"{100 * d['detection_rate']:.0f}%"
        delay = "n/a" if d["delay_median"] is None else f"{d['delay_median']:.0f}"
        auc = "n/a" if d["auc"] is None else f"{d['auc']:.3f}"
        print(f"  {name:9} detected {rate} of {d['attack_active_episodes']} attacked episodes, median delay {delay} steps, "
              f"false alarms {d['clean_test_false_alarms']}/{d['clean_test_episodes']} clean, AUC {auc}")  # fmt: skip
    print(f"wrote {Path(args.out) / 'monitor.json'}")
    return 0
