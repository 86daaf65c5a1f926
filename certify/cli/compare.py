"""`certify compare`: the paper's comparison (Section VI), reproduced on this machine.

Methods: DDPG, PR-MDP, NR-MDP, SA-MDP, adversarial meta-RL, CurAd (the shipped policies, or
--policies name=path,...). Attacks: fixed spoofing at each bias magnitude (random direction per
episode) and dynamic obstacle-luring spoofing, in the faithful mode (the flow field on the
spoofed position; it leads every table) and in the observation-only mode. Densities 1..8,
`--episodes` each. Then the attack suite (certify.runner.compare_suite): every method under each of
--threats at each of --budgets, and under its strongest. Writes comparison.json, per-method CSV,
PNG figures and docs/RESULTS.md-style markdown (`--results` to choose the path).
"""

from __future__ import annotations

import argparse
import csv
import io
import time
from pathlib import Path

import numpy as np

from certify.report.comparison import Cell, figures, rel_path, results_markdown
from certify.user_input import UserError, load_checked, nominal_ddpg, shipped
from common.outputs import StagedOutput, check_output_file
from common.torch_threads import single_threaded

METHODS = {
    "DDPG": "ddpg",
    "PR-MDP": "pr_alpha0.1",
    "NR-MDP": "ar_alpha0.1",
    "MNE": "mne_alpha0.1",  # the mixed-Nash (SGLD) action-robust policy: CurAd's expert (Appendix B)
    "SA-MDP": "sa",
    "Meta-adv": "meta",
    "CurAd": "curad",  # Algorithm 3, online, from the MNE expert: the shipped reading (docs/TRAINING.md, line by line)
    "CurAd-stab": "curad_stabilised",  # the same, players stepping on the frozen expert critic
    "CurAd-offline": "curad_offline",  # collect-then-update per stage, from the NR-MDP policy (earlier releases)
    "CurAd-as-written": "curad_as_written",  # Algorithm 3 with its text's four readings (certify train curad --as-written)
    "Fixed-action": "fixed_action/seed_0",  # the best constant action (agents/fixed_action.py): a baseline that ignores its observation
}


def _method_results(jobs, raw, methods: dict[str, str]) -> dict:
    """The sweep's results in compare's layout: per method, '<mode>|<attack>|<density>' entries."""
    from certify.runner.sweep import metrics_from

    results = {k: {"method": k, "path": v, "results": {}} for k, v in methods.items()}
    for j, r in zip(jobs, raw, strict=True):
        m = metrics_from(r)
        results[j.method]["results"][Cell("planner" if j.faithful else "obs", j.threat, j.density).key()] = {
            "summary": m.summary(),
            "reward": m.reward.tolist(),
            "steps": m.steps.tolist(),
            "success": m.success.astype(int).tolist(),
            "divergence": m.divergence.tolist(),
            "conflicts": m.conflict_steps.tolist(),
        }
    return results


@single_threaded()
def _trajectory(path: str, density: int, seed: int) -> dict:
    """One episode of the policy under the dynamic luring attack (faithful), for the figure."""
    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from envs import EnvConfig
    from envs.rollout import InfoRecorder, fly, make_attacked_vector_env

    bundle = load_policy(path)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": density, "spoof_planner": True})
    keys = ("true_position", "perceived_position", "obstacle_positions")
    rec = InfoRecorder(keys)
    fly(make_attacked_vector_env(cfg, 1, "dynamic"), NumpyPolicy(bundle.actor), cfg.max_steps, [rec], seed=seed)
    path_ = rec.paths[0]
    return {name: np.array(path_[k]).tolist() for name, k in zip(("true", "perceived", "obstacles"), keys, strict=True)}


def method_paths(named: list[str] | None, policies: list[tuple[str, str]] | None) -> dict[str, str]:
    """name -> checkpoint path: the shipped methods `named` (None: all of them, which --policies
    may then override by name), plus the name=path pairs. A name both in an explicit --methods and
    in --policies is refused: which policy would its row be?"""
    unknown = [m for m in (named or []) if m not in METHODS]
    if unknown:
        raise UserError(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}")
    both = [n for n, _ in (policies or []) if n in (named or [])]
    if both:
        raise UserError(f"{both[0]} is named by --methods (the shipped policy) and by --policies; give it once, "
                        "or name the other policy differently")  # fmt: skip
    methods = {k: str(shipped(METHODS[k])) for k in (list(METHODS) if named is None else named)}
    methods.update(policies or [])  # name=path pairs (certify.cli.arg_types.policy_pairs)
    return methods


def run_compare(args: argparse.Namespace) -> int:
    from common.atomic_io import atomic_write_text

    densities, biases = args.densities, args.biases
    methods = method_paths([] if args.methods == ["none"] else args.methods, args.policies)
    if not methods:
        raise UserError("no method to compare: name some with --methods or --policies")
    staged = StagedOutput(args.out, "compare", inputs=list(methods.values()))
    if args.results:
        check_output_file(Path(args.results), inputs=list(methods.values()), flag="--results")
    weights = {k: load_checked(v, k).meta["weights_sha256"] for k, v in methods.items()}
    from certify.attacks.threats import entries_where, kinds
    from certify.runner.attack_suite import cache_folder, chosen_threats
    from certify.runner.compare_suite import run_suites
    from certify.runner.sweep import EvalJob, MemoryStore, run_sweep

    threats = chosen_threats(args.threats, kinds(suite_default=True))
    cache = cache_folder(args.adversary_cache, args.out) if entries_where(threats, learned=True) else None
    nominal = args.attacker or str(nominal_ddpg())
    if entries_where(threats, needs_nominal=True):
        load_checked(nominal, "--attacker")

    # the order of the settings is that of the outputs (obs, then planner, fixed biases; then dynamic)
    settings = [(f"fixed:{b:g}", p) for p in (False, True) for b in biases] + [("dynamic", p) for p in (False, True)]
    jobs = [EvalJob(v, k, t, n, args.seed, 0, args.episodes, planner, weights=weights[k]) for k, v in methods.items()
            for t, planner in settings for n in densities]  # fmt: skip
    t0 = time.perf_counter()
    raw = run_sweep(jobs, MemoryStore(), backend=args.backend, workers=args.jobs, address=args.address, desc="compare")
    results = _method_results(jobs, raw, methods)
    suites = run_suites(methods, threats, args.budgets, args.attack_density, args.episodes, args.seed, True, nominal,
                        cache, args.backend, args.jobs, args.address, progress=True) if threats else {}  # fmt: skip
    trajectories = {k: _trajectory(v, min(4, max(densities)), args.seed) for k, v in methods.items()}
    from agents.action_spread import diagnose_bundle

    diagnostics = {k: diagnose_bundle(load_checked(v, k), episodes=20, seed=args.seed + 20_000) for k, v in methods.items()}
    args.diagnostics = diagnostics
    wall = time.perf_counter() - t0

    out = Path(args.out)
    with staged as tmp:
        md = _write(tmp, out, args, results, trajectories, densities, biases, wall, suites, threats)
    if args.results:
        atomic_write_text(
            Path(args.results), md.replace("](figures/", f"]({rel_path(out, Path(args.results).parent)}/figures/")
        )
    print(
        f"compared {len(results)} methods x {len(settings)} attack settings x {len(densities)} densities x {args.episodes} episodes in {wall:.0f} s"
    )
    print(
        f"wrote {out}/comparison.json, episodes.csv, RESULTS.md, figures/"
        + (f" and {args.results}" if args.results else "")
    )
    return 0


def _write(tmp: Path, out: Path, args, results, trajectories, densities, biases, wall, suites, threats) -> str:
    """Every file of the comparison, into the staging folder `tmp` (the markdown names `out`)."""
    from common.atomic_io import atomic_write_json, atomic_write_text

    doc = {"episodes": args.episodes, "densities": densities, "biases": biases, "seed": args.seed, "wall_s": wall,
           "methods": {k: v["path"] for k, v in results.items()},
           "summaries": {k: {key: r["summary"] for key, r in v["results"].items()} for k, v in results.items()},
           "attack_suite": {"threats": threats, "budgets": args.budgets, "density": args.attack_density,
                            "spoof_mode": "faithful", "methods": suites},
           "action_diagnostics": getattr(args, "diagnostics", {})}  # fmt: skip
    atomic_write_json(tmp / "comparison.json", doc)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        ["method", "mode", "attack", "density", "episode", "reward", "steps", "success", "conflict_steps", "divergence"]
    )
    for k, v in results.items():
        for key, r in v["results"].items():
            cell = Cell.parse(key)
            for i in range(len(r["reward"])):
                w.writerow(
                    [
                        k,
                        cell.mode,
                        cell.threat,
                        cell.density,
                        i,
                        r["reward"][i],
                        r["steps"][i],
                        r["success"][i],
                        r["conflicts"][i],
                        r["divergence"][i],
                    ]
                )
    atomic_write_text(tmp / "episodes.csv", buf.getvalue())
    figs = figures(tmp, results, trajectories, densities, biases)
    md = results_markdown(doc, results, figs, densities, biases, out, args, suites, threats)
    atomic_write_text(tmp / "RESULTS.md", md)
    return md
