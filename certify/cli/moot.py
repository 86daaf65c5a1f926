"""Options the rest of the command line makes moot are refused, not silently dropped."""

from __future__ import annotations

import argparse

from certify.user_input import UserError

FOREIGN_MOOT = ("--density", "--densities", "--spoof-mode", "--receiver-sigma", "--attacker", "--adversary-cache", "--backend",
                "--address", "--attacks", "--noise-policies", "--population-episodes", "--bootstrap-resamples",
                "--smoothing", "--bias", "--onset", "--fallback")  # fmt: skip
CURAD_OPTIONS = ("--from", "--data-flow", "--player-critic", "--explore-episodes", "--attacker", "--eps0", "--deps", "--eps-max",
                 "--stop-threshold", "--bellman-weight", "--td-form", "--expert-td", "--player-action", "--stage-rule",
                 "--as-written")


def _given(args: argparse.Namespace, options: dict, flag: str) -> bool:
    """Whether the command line named `flag` (as --flag, --flag=v, or an abbreviation argparse
    resolves to it), not just left it at its default."""
    for tok in args.argv:
        name = tok.split("=", 1)[0]
        if name == flag or (name.startswith("--") and name not in options and flag.startswith(name)
                            and sum(o.startswith(name) for o in options) == 1):  # fmt: skip
            return True
    return False


def _moot_options(args: argparse.Namespace, given) -> list[tuple[str, str]]:
    """(flag, why) for each option the rest of the command line makes moot."""
    out = []
    if getattr(args, "address", None) is not None and args.backend != "ray":
        out.append(("--address", "--backend ray"))
    elif getattr(args, "address", None) is not None and given("--jobs"):  # the cluster's CPUs set the parallelism
        out.append(("--jobs", "a local pool or a local Ray (with --address, the cluster's CPUs run the jobs)"))
    cmd = args.command
    if getattr(args, "env", None):  # a foreign policy: the UAV-only options have no effect
        out += [(f, "this toolkit's UAV policies (not with --env)") for f in FOREIGN_MOOT if given(f)]
        if given("--vecnormalize") and given("--no-vecnormalize"):
            out.append(("--no-vecnormalize", "no --vecnormalize naming the file to use"))
        if cmd == "evaluate" and given("--jobs"):  # one condition: nothing to run in parallel
            out.append(("--jobs", "certify attack or this toolkit's UAV policies (evaluate --env runs one condition)"))
        return out
    out += [(f, "--env (a Stable-Baselines3 model)") for f in ("--vecnormalize", "--no-vecnormalize", "--activation", "--reward-range")
            if given(f)]  # fmt: skip
    if cmd == "train":
        if args.seeds is None:
            out += [(f, "training several seeds (--seeds)") for f in ("--jobs", "--backend", "--address") if given(f)]
        elif given("--seed"):  # each run of --seeds takes its seed from the list
            out.append(("--seed", "a single run (without --seeds, which gives each run its own seed)"))
        if args.algorithm != "curad":
            out += [(f, "the curad algorithm") for f in CURAD_OPTIONS if given(f)]
        if args.algorithm != "ar":
            out += [(f, "the ar algorithm") for f in ("--alpha", "--variant") if given(f)]
        if args.algorithm != "verifiable":
            out += [(f, "the verifiable algorithm") for f in ("--kappa", "--tube-radius") if given(f)]
        if args.algorithm == "curad" and given("--planner-margin"):  # its env is its source policy's
            out.append(("--planner-margin", "ddpg, ar, sa, meta or verifiable"))
        if args.algorithm == "curad" and given("--smoothing-sigma"):  # its stages train under PGD, not the noise
            out.append(("--smoothing-sigma", "ddpg, ar, sa or meta (the trainer's collection loop)"))
    from certify.attacks.threats import takes_bias

    if cmd == "evaluate" and not takes_bias(args.attack) and given("--bias"):
        out.append(("--bias", "--attack fixed (a bare kind that takes a budget)"))
    if cmd == "verify" and args.threat is not None:
        out += [(f, "the offset set given by hand (no --threat: the threat gives it)")
                for f in ("--bias", "--bias-rate", "--wander", "--receiver-noise", "--late-onset") if given(f)]  # fmt: skip
    if cmd == "verify" and args.receiver_noise == 0 and given("--noise-p") and args.threat is None:
        out.append(("--noise-p", "--receiver-noise above 0"))
    if cmd == "verify" and args.bias_rate is None and given("--late-onset"):  # every sequence includes a late onset
        out.append(("--late-onset", "--bias-rate (every sequence already starts whenever it likes)"))
    if cmd == "rollout" and not any(takes_bias(a) for a in args.attacks) and given("--bias"):
        out.append(("--bias", "fixed in --attacks (a bare kind that takes a budget)"))
    if cmd in ("report", "attack", "compare"):
        from certify.attacks.threats import entries_where, kinds
        from certify.runner.attack_suite import chosen_threats

        try:
            threats = chosen_threats(args.threats, kinds(attack=True) if cmd == "attack" else kinds(suite_default=True))
        except UserError:
            return out  # the command itself says what is wrong with --threats
        if not entries_where(threats, learned=True) and given("--adversary-cache"):
            out.append(("--adversary-cache", "a learned threat (" + ", ".join(kinds(learned=True)) + ") in --threats"))
        if cmd == "report":
            if not threats and given("--threat-budgets"):
                out.append(("--threat-budgets", "an attack suite (--threats other than none)"))
            if args.smoothing == {} and given("--smoothing-episodes"):
                out.append(("--smoothing-episodes", "smoothing certificates (--smoothing other than none)"))
        elif not entries_where(threats, needs_nominal=True) and given("--attacker"):
            out.append(("--attacker", "the transfer threat in --threats"))
        if cmd == "compare" and not threats:
            out += [(f, "an attack suite (--threats other than none)") for f in ("--budgets", "--attack-density") if given(f)]
    return out


def refuse_options_without_effect(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """An option the rest of the command line makes moot is refused, not silently dropped (a
    user who passes --address expects a cluster, not a local pool; --bias with a dynamic attack,
    a fixed one)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[args.command]
    options = sub._option_string_actions
    moot = _moot_options(args, lambda flag: _given(args, options, flag))
    if moot:
        flag, why = moot[0]
        raise UserError(f"{flag} applies with {why} only")
