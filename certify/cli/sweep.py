"""`certify sweep`: an evaluation grid (methods × threats × densities × seeds × episode blocks) into
a resumable store, on a local process pool or on Ray (see certify.runner.sweep)."""

from __future__ import annotations

import argparse
from pathlib import Path

from certify.spread_text import plus_minus
from certify.user_input import UserError, load_checked
from common.atomic_io import atomic_write_json
from common.outputs import OutputError


def run_sweep_cmd(args: argparse.Namespace) -> int:
    from certify.attacks.threats import distinct
    from certify.runner.sweep import SweepStore, check_threat, grid, run_sweep, summarize

    from .compare import method_paths

    try:  # the arguments first, before any file is read
        threats = distinct([check_threat(t) for t in args.threats])
    except ValueError as e:
        raise UserError(str(e)) from None
    from certify.runner.seed_runs import across_seeds, expand_seed_folders

    # a `certify train --seeds` folder is one method per training seed (NAME#<s>)
    methods = expand_seed_folders(method_paths(args.methods or [], args.policies))
    if not methods:
        raise UserError("no method: name some with --methods or --policies")
    bundles = {k: load_checked(v, k) for k, v in methods.items()}
    weights = {k: b.meta["weights_sha256"] for k, b in bundles.items()}
    refuse_inapplicable(bundles, [t for t in threats if t != "none"])
    attacker = attacker_weights = ""
    if any(t.startswith("transfer:") for t in threats):  # the paper's PGD: the nominal DDPG attacks
        from certify.user_input import nominal_ddpg

        attacker = str(nominal_ddpg())
        attacker_weights = load_checked(attacker, "the transfer threat's model").meta["weights_sha256"]
        inputs_extra = [attacker]
    else:
        inputs_extra = []
    try:
        jobs = grid(methods, threats, args.densities, args.seeds, args.episodes, args.block,
                    args.spoof_mode == "faithful", attacker=attacker, weights=weights,
                    attacker_weights=attacker_weights)  # fmt: skip
    except ValueError as e:
        raise UserError(str(e)) from None
    try:
        store = SweepStore(Path(args.store), jobs, inputs=list(methods.values()) + inputs_extra)
        if args.results:
            from common.outputs import check_output_file

            check_output_file(Path(args.results), inputs=list(methods.values()), flag="--results")
    except OutputError as e:
        raise UserError(str(e)) from None
    held = len(store.done() & {j.key() for j in jobs})
    print(f"{len(jobs)} jobs, {held} already in {args.store}; backend {args.backend}")
    results = run_sweep(jobs, store, backend=args.backend, workers=args.jobs, address=args.address)
    summary = summarize(jobs, results)
    merged_jobs, merged_from = 0, None
    if getattr(args, "merge", None) is not None:
        merged_from = merge_groups(Path(args.merge), summary)
        merged_jobs = merged_from["jobs"]
        summary = {**merged_from["groups"], **summary}
    seeds = across_seeds(summary)
    doc = {"jobs": len(jobs) + merged_jobs, "groups": summary, "across_seeds": seeds}
    if merged_from is not None:
        doc["merged"] = {"from": str(args.merge), "methods": merged_from["methods"],
                         **({"earlier": merged_from["earlier"]} if merged_from.get("earlier") else {})}  # fmt: skip
    atomic_write_json(Path(args.store) / "summary.json", doc)
    store.close()
    print(f"{'method':10} {'threat':10} {'N':>2} {'episodes':>8} {'success':>8} {'return':>18} {'conflicts':>9}")
    for g in summary.values():
        print(f"{g['method']:10} {g['threat']:10} {g['density']:>2} {g['episodes']:>8} {100 * g['success']['mean']:7.1f}% "
              f"{g['reward']['mean']:9.3f} {plus_minus(g['reward']['sem'], '6.3f'):>8} {g['conflict_steps']['mean']:9.2f}")
    if seeds:
        print(f"\nacross training seeds (return IQM over seeds x {len(seeds['tasks'])} conditions, 95% stratified "
              f"bootstrap; P(improvement) over {seeds['reference']}):")
        for m, row in seeds["methods"].items():
            p, lo, hi = row["iqm"]
            poi = row.get("poi_over_reference")
            poi_text = f"  P(>{seeds['reference']}) {poi[0]:.2f} [{poi[1]:.2f}, {poi[2]:.2f}]" if poi else ""
            print(f"  {m:12} {len(row['seeds'])} seeds  IQM {p:9.3f} [{lo:.3f}, {hi:.3f}]{poi_text}")
    if args.results:
        from certify.runner.seed_runs import seeds_markdown
        from common.atomic_io import atomic_write_text

        merged = {} if merged_from is None else {m: f"(merged from {args.merge})" for m in merged_from["methods"]}
        atomic_write_text(Path(args.results), seeds_markdown(seeds, summary, methods, args, merged))
        print(f"wrote {args.results}")
    print(f"wrote {args.store}/summary.json (episodes in {args.store}/results.sqlite)")
    return 0


def refuse_inapplicable(bundles: dict, threats: list[str], flag: str = "--threats") -> None:
    """One line, before any job runs, for a threat a method's policy cannot face (e.g. a critic
    attack on an actor-only checkpoint): a sweep's grid is every threat on every method."""
    from certify.attacks.threats import applicable_threats

    for name, bundle in bundles.items():
        _, skipped = applicable_threats(bundle, threats)
        if skipped:
            t, why = next(iter(skipped.items()))
            raise UserError(f"{flag} {t}: {name} {why}; leave the threat out or run that method apart")


def merge_groups(path: Path, groups: dict) -> dict:
    """The groups of an earlier sweep's summary.json to fold into this one's (`--merge`): other
    methods, on exactly this sweep's tasks (threat, density), so that every method's aggregate is
    over the same tasks. Returns {groups, jobs, methods}; a clash is a UserError."""
    from certify.runner.seed_runs import split_method
    from common.files import UnreadableFile, loads_bounded, read_bytes_checked

    try:
        doc = loads_bounded(read_bytes_checked(path, "--merge summary", 256 << 20).decode("utf-8"), str(path))
        old = doc["groups"]
        if not isinstance(old, dict) or not all(isinstance(g, dict) for g in old.values()):
            raise TypeError("groups must map names to objects")
        old_tasks = {(g["threat"], int(g["density"])) for g in old.values()}
        old_methods = list(dict.fromkeys(split_method(g["method"])[0] for g in old.values()))
    except UnreadableFile as e:
        raise UserError(str(e)) from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise UserError(f"--merge {path}: not a sweep summary ({type(e).__name__}: {e})") from None
    new_tasks = {(g["threat"], int(g["density"])) for g in groups.values()}
    new_methods = {split_method(g["method"])[0] for g in groups.values()}
    if old_tasks != new_tasks:
        raise UserError(f"--merge {path}: its tasks {sorted(old_tasks)} are not this sweep's {sorted(new_tasks)}")
    clash = sorted(new_methods & set(old_methods))
    if clash:
        raise UserError(f"--merge {path}: method {clash[0]} is in both; name the new one differently")
    return {"groups": old, "jobs": int(doc.get("jobs") or 0), "methods": old_methods, "earlier": doc.get("merged")}
