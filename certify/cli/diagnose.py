"""`certify diagnose`: does each policy use its observation? Seeing vs blind vs the best fixed action.

Per policy (a training-seed folder is one row per seed) and density: the action spread of
agents.action_spread, the return seeing, blind (noise observations) and with the best fixed action
searched at that density (agents.observation_use), and the verdict in words. `--recorded
NAME=FILE` adds the training seeds whose files are not kept, from the action diagnostics their
training recorded (a `certify train --seeds` summary such as docs/seeds/ddpg.seeds.json), the fixed
action flown on the same episodes. `--write-fixed DIR` writes the best fixed action of each
`--fixed-seeds` search as a constant policy (DIR/seed_<k>), a method for every other command.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from certify.user_input import UserError


def _live_rows(methods: dict[str, str], densities, episodes: int, seed: int) -> list[dict]:
    from agents.action_spread import diagnose_bundle
    from certify.runner.seed_runs import split_method
    from certify.user_input import load_checked

    rows = []
    for name, path in methods.items():
        bundle = load_checked(path, name)
        base, s = split_method(name)
        s = bundle.meta.get("seed") if s is None else s
        for n in densities or [bundle.env_config.num_obstacles]:
            d = diagnose_bundle(bundle, episodes, seed, density=n)
            use = {k: v for k, v in d["use"].items() if k != "search"}
            rows.append({"method": base, "seed": s, "path": str(path), **use, "spread_verdict": d["verdict"],
                         "range_frac": d["spread"]["range_frac"], "all_at_bound_frac": d["spread"]["all_at_bound_frac"],
                         "episode_seed": seed, "fixed_search": d["use"]["search"]})  # fmt: skip
    return rows


def _read_recorded(recorded: list[tuple[str, str]], methods: dict[str, str]) -> list[tuple[str, str, object, dict]]:
    """(name, file, env config, {seed: recorded diagnostics}) of each --recorded pair, every file read
    and checked before any episode is flown."""
    from certify.runner.seed_runs import split_method
    from certify.user_input import load_checked
    from common.files import UnreadableFile, loads_bounded, read_bytes_checked

    bases = {split_method(k)[0]: v for k, v in methods.items()}
    out = []
    for name, file in recorded:
        if name not in bases:
            raise UserError(f"--recorded {name}: name the method's policy too (--policies {name}=PATH or "
                            "--methods): its env config is the recorded seeds'")  # fmt: skip
        cfg = load_checked(bases[name], name).env_config
        try:
            doc = loads_bounded(read_bytes_checked(file, "--recorded summary", 64 << 20).decode("utf-8"), str(file))
            seeds = {int(k): v["action_diagnostics"] for k, v in doc["seeds"].items() if v.get("action_diagnostics")}
            for s, d in seeds.items():
                for key in ("clean_return", "noise_observation_return", "episodes", "seed"):
                    if not isinstance(d.get(key), int | float) or isinstance(d.get(key), bool):
                        raise ValueError(f"seed {s}: {key} must be a number")
        except UnreadableFile as e:
            raise UserError(str(e)) from None
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise UserError(f"--recorded {name}={file}: not a training-seeds summary ({type(e).__name__}: {e})") from None
        out.append((name, file, cfg, seeds))
    return out


def _recorded_rows(recorded: list[tuple[str, str, object, dict]]) -> list[dict]:
    from agents.observation_use import best_fixed_action, from_recorded

    rows = []
    for name, file, cfg, seeds in recorded:
        found = best_fixed_action(cfg)
        for s, diag in sorted(seeds.items()):
            try:
                v = from_recorded(diag, cfg, found["action"])
            except (KeyError, TypeError, ValueError) as e:
                raise UserError(f"--recorded {name}={file}: seed {s}'s diagnostics are malformed ({e})") from None
            rows.append({"method": name, "path": str(file), **v, "seed": s, "episode_seed": v["seed"],
                         "fixed_search": {k: x for k, x in found.items() if k != "action"}})  # fmt: skip
    return rows


def method_verdicts(rows: list[dict]) -> dict[str, str]:
    """Per method, its seeds' verdicts in words: `uses its observation (5 of 5 seeds)`, or the
    other verdicts with their counts, per density."""
    from agents.observation_use import USES

    out: dict[str, dict[int, list[str]]] = {}
    for r in rows:
        out.setdefault(r["method"], {}).setdefault(r["density"], []).append(r["verdict"])
    text = {}
    for m, per in out.items():
        parts = []
        for n, vs in sorted(per.items()):
            counts = {v: vs.count(v) for v in dict.fromkeys(vs)}
            if list(counts) == [USES]:
                parts.append(f"N={n}: uses its observation ({len(vs)} of {len(vs)} seeds)")
            else:
                parts.append(f"N={n}: " + "; ".join(f"{v} ({c} of {len(vs)} seeds)" for v, c in counts.items()))
        text[m] = ", ".join(parts)
    return text


def markdown(rows: list[dict], command: str, when: str) -> str:
    lines = ["# Does each policy use its observation?", "",
             f"`{command}`, {when}. Per policy, seed and density: the return seeing, blind (every observation "
             "replaced by N(mean, std) noise of the policy's normalizer) and with the best fixed action (a "
             "cross-entropy search over the action box at that density, on other episodes), on the same episodes; "
             "the margin is seeing minus the better of the two (± its paired standard error; recorded seeds: the "
             "one recorded, or none). Verdict (agents/observation_use.py): `uses its observation` when the margin "
             "exceeds both 2 standard errors and 5% of the clean return, `flies better without its observation` "
             "when it is below -2 standard errors, else `flies as well without its observation`. Estimates over "
             "finitely many episodes; a recorded seed's blind and clean returns are its training run's.", "",
             "| method | seed | N | verdict | clean | blind | best fixed | margin | actions |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in rows:
        sem = "" if r.get("margin_sem") is None else f" ± {r['margin_sem']:.1f}"
        src = " (recorded)" if r.get("recorded") else ""
        lines.append(f"| {r['method']} | {'—' if r['seed'] is None else r['seed']}{src} | {r['density']} | "
                     f"{r['verdict']} | {r['clean_return']:.1f} | {r['blind_return']:.1f} | {r['fixed_return']:.1f} | "
                     f"{r['margin']:.1f}{sem} | {r.get('spread_verdict') or 'not recorded'} |")  # fmt: skip
    lines += ["", "## Per method", ""]
    lines += [f"- **{m}**: {t}" for m, t in method_verdicts(rows).items()]
    return "\n".join(lines) + "\n"


def write_fixed(staged, seeds: list[int], command: str) -> list[dict]:
    """The best fixed action of each search seed at the shipped DDPG's env config, as DIR/seed_<k>
    (built in `staged`'s staging folder and swapped in whole: common.outputs.StagedOutput)."""
    from agents.fixed_action import save_fixed_policy
    from agents.observation_use import best_fixed_action
    from certify.user_input import load_checked, nominal_ddpg

    cfg = load_checked(nominal_ddpg(), "the shipped DDPG").env_config
    found = []
    with staged as tmp:
        for k in seeds:
            f = best_fixed_action(cfg, k)
            (tmp / f"seed_{k}").mkdir()
            save_fixed_policy(tmp / f"seed_{k}", f["action"], cfg, k, command,
                              {key: v for key, v in f.items() if key != "action"})  # fmt: skip
            found.append(f)
    return found


def run_diagnose(args: argparse.Namespace) -> int:
    import datetime as dt
    import platform
    import shlex
    import sys

    from certify.runner.seed_runs import expand_seed_folders
    from common.atomic_io import atomic_write_json, atomic_write_text
    from common.outputs import OutputError, check_output_file

    from .compare import method_paths

    command = "certify " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    methods = method_paths(None if args.methods is None else ([] if args.methods == ["none"] else args.methods),
                           args.policies)  # fmt: skip
    methods = expand_seed_folders(methods)
    for flag, path in (("--results", args.results), ("--json", args.json)):
        if path is not None:
            try:
                check_output_file(Path(path), inputs=list(methods.values()), flag=flag)
            except OutputError as e:
                raise UserError(str(e)) from None
    recorded = _read_recorded(args.recorded or [], methods)
    if args.write_fixed is not None:
        from common.outputs import StagedOutput

        try:  # checked before any work: --write-fixed must be new, empty, or an earlier one
            staged = StagedOutput(args.write_fixed, "fixed-action", inputs=list(methods.values()), flag="--write-fixed")
        except OutputError as e:
            raise UserError(str(e)) from None
        found = write_fixed(staged, args.fixed_seeds, command)
        for k, f in zip(args.fixed_seeds, found, strict=True):
            print(f"fixed action seed {k}: {', '.join(f'{x:+.3f}' for x in f['action'])} (search return "
                  f"{f['search_return']:.1f} over {f['search_episodes']} episodes) -> {args.write_fixed}/seed_{k}")  # fmt: skip
    rows = _live_rows(methods, args.densities, args.episodes, args.seed) + _recorded_rows(recorded)
    if not rows and args.write_fixed is None:
        raise UserError("no policy to diagnose: name some with --methods or --policies")
    if not rows:
        return 0
    print(f"{'method':14} {'actions':12} {'seed':>4} {'N':>2} {'clean':>8} {'blind':>8} {'fixed':>8} {'margin':>7}  verdict")
    for r in rows:
        print(f"{r['method']:14} {r.get('spread_verdict') or 'not recorded':12} {'-' if r['seed'] is None else r['seed']:>4} "
              f"{r['density']:>2} {r['clean_return']:8.1f} "
              f"{r['blind_return']:8.1f} {r['fixed_return']:8.1f} {r['margin']:7.1f}  {r['verdict']}"
              f"{' (recorded)' if r.get('recorded') else ''}")  # fmt: skip
    when = f"{dt.date.today().isoformat()} on a {platform.machine()} machine (Python {platform.python_version()})"
    if args.results:
        atomic_write_text(Path(args.results), markdown(rows, command, when))
        print(f"wrote {args.results}")
    if args.json:
        atomic_write_json(Path(args.json), {"command": command, "when": when, "rows": rows,
                                            "per_method": method_verdicts(rows)})  # fmt: skip
        print(f"wrote {args.json}")
    return 0
