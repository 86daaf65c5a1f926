"""What each subcommand runs: the command module it loads (lazily: `certify --help` loads none),
after the defaults that depend on other options (--env) are filled in."""

from __future__ import annotations

import argparse

from certify.user_input import UserError


def cmd_rollout(args: argparse.Namespace) -> int:
    from .rollout import run_rollout

    return run_rollout(args)


def cmd_train(args: argparse.Namespace) -> int:
    from .train import run_train

    return run_train(args)


def foreign_policy(args: argparse.Namespace) -> bool:
    """--env given: the policy is a foreign (SB3) model on that Gymnasium env (certify.foreign)."""
    if getattr(args, "env", None):
        return True
    if str(getattr(args, "policy", "") or "").endswith(".zip"):
        raise UserError(f"--policy {args.policy}: a Stable-Baselines3 model needs --env ENV_ID (its Gymnasium env)")
    return False


def cmd_evaluate(args: argparse.Namespace) -> int:
    if foreign_policy(args):
        from .foreign import run_evaluate as run_foreign

        return run_foreign(args)
    from .evaluate import run_evaluate

    return run_evaluate(args)


def cmd_report(args: argparse.Namespace) -> int:
    if foreign_policy(args):
        from .foreign import run_report

        return run_report(args)
    args.episodes = args.episodes or 100
    args.smoothing_episodes = args.smoothing_episodes or 4000
    from .report import run_report_cmd

    return run_report_cmd(args)


def cmd_proofs(args: argparse.Namespace) -> int:
    import json

    from proofs_checks.ledger import format_ledger, run_ledger

    if args.max_examples < 1:
        raise UserError(f"--max-examples must be >= 1, got {args.max_examples}")
    rows = run_ledger(args.max_examples)
    print(json.dumps(rows, indent=2) if args.json else format_ledger(rows))
    return 0


def cmd_forgetting(args: argparse.Namespace) -> int:
    from .forgetting import run_forgetting

    return run_forgetting(args)


def cmd_monitor(args: argparse.Namespace) -> int:
    if foreign_policy(args):
        from .foreign import run_monitor

        return run_monitor(args)
    args.attack = args.attack or "dynamic"
    from .monitor import run_monitor_cmd

    return run_monitor_cmd(args)


def cmd_attack(args: argparse.Namespace) -> int:
    if foreign_policy(args):
        from .foreign import run_attack

        return run_attack(args)
    args.budget = args.budget or [1.0]
    args.episodes = args.episodes or 100
    from .attack import run_attack_cmd

    return run_attack_cmd(args)


def cmd_compare(args: argparse.Namespace) -> int:
    from .compare import run_compare

    return run_compare(args)


def cmd_diagnose(args: argparse.Namespace) -> int:
    from .diagnose import run_diagnose

    return run_diagnose(args)


def cmd_verify(args: argparse.Namespace) -> int:
    from .verify import run_verify_cmd

    return run_verify_cmd(args)


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import run_sweep_cmd

    return run_sweep_cmd(args)
