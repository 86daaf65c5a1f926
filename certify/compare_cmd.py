"""`certify compare`: the paper's comparison (Section VI), reproduced on this machine.

Methods: DDPG, PR-MDP, NR-MDP, SA-MDP, adversarial meta-RL, CurAd (the shipped policies, or
--policies name=path,...). Attacks: fixed spoofing at each bias magnitude (random direction per
episode) and dynamic obstacle-luring spoofing, in the faithful mode (the flow field on the
spoofed position; it leads every table) and in the observation-only mode. Densities 1..8,
`--episodes` each. Then the attack suite (certify.compare_suite): every method under each of
--threats at each of --budgets, and under its strongest. Writes comparison.json, per-method CSV,
PNG figures and docs/RESULTS.md-style markdown (`--results` to choose the path).
"""

from __future__ import annotations

import argparse
import csv
import io
import shlex
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.outputs import StagedOutput, check_output_file
from common.torch_threads import single_threaded

from .compare_suite import suite_markdown
from .user_input import UserError, load_checked, nominal_ddpg, shipped

METHODS = {
    "DDPG": "ddpg",
    "PR-MDP": "pr_alpha0.1",
    "NR-MDP": "ar_alpha0.1",
    "MNE": "mne_alpha0.1",  # the mixed-Nash (SGLD) action-robust policy: CurAd's expert (Appendix B)
    "SA-MDP": "sa",
    "Meta-adv": "meta",
    "CurAd": "curad",  # Algorithm 3 as written (online), from the MNE expert
    "CurAd-stab": "curad_stabilised",  # the same, players stepping on the frozen expert critic
    "CurAd-offline": "curad_offline",  # collect-then-update per stage, from the NR-MDP policy (earlier releases)
}


@dataclass(frozen=True)
class Cell:
    """One cell of the comparison: spoofing mode ('planner': faithful, 'obs': observation-only),
    threat spec, obstacle density. `key()` is its name in comparison.json; `parse` inverts it."""

    mode: str
    threat: str
    density: int

    def key(self) -> str:
        return f"{self.mode}|{self.threat}|{self.density}"

    @staticmethod
    def parse(key: str) -> Cell:
        mode, threat, n = key.split("|")
        return Cell(mode, threat, int(n))


def _method_results(jobs, raw, methods: dict[str, str]) -> dict:
    """The sweep's results in compare's layout: per method, '<mode>|<attack>|<density>' entries."""
    from .sweep import metrics_from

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
    methods.update(policies or [])  # name=path pairs (certify.arg_types.policy_pairs)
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
    from .attack_cmd import cache_folder, chosen_threats
    from .compare_suite import run_suites
    from .sweep import EvalJob, MemoryStore, run_sweep
    from .threats import LEARNED, SUITE_DEFAULT

    threats = chosen_threats(args.threats, SUITE_DEFAULT)
    cache = cache_folder(args.adversary_cache, args.out) if any(k in LEARNED for k in threats) else None
    nominal = args.attacker or str(nominal_ddpg())
    if "transfer" in threats:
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
            Path(args.results), md.replace("](figures/", f"]({_rel(out, Path(args.results).parent)}/figures/")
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
    figs = _figures(tmp, results, trajectories, densities, biases)
    md = _results_markdown(doc, results, figs, densities, biases, out, args, suites, threats)
    atomic_write_text(tmp / "RESULTS.md", md)
    return md


CLEAN_RETURN_TOLERANCE = 0.15  # a method's clean return within 15% of DDPG's, or it is ranked apart


def ranked_apart(diag: dict, reference: dict | None) -> str | None:
    """Why a method's robustness numbers cannot be read as robust perception (None: they can):
    its actions are constant or saturated, or its clean return is more than 15% below the
    reference's (DDPG's)."""
    if diag["verdict"] != "varies":
        return f"{diag['verdict']} controller"
    if reference is not None:
        ref = reference["clean_return"]
        if diag["clean_return"] < ref - CLEAN_RETURN_TOLERANCE * abs(ref):
            return f"clean return {diag['clean_return']:.1f}, more than 15% below DDPG's {ref:.1f}"
    return None


def diagnostics_markdown(diags: dict) -> list[str]:
    """The table of agents.action_spread's diagnostics per method, with the ranked-apart rule."""
    if not diags:
        return []
    ref = diags.get("DDPG")
    lines = ["## Does each method use its observation?", "",
             "Over the states of 20 clean episodes (density of each policy's env config; estimates): the 5-95% "
             "range of each action output as a fraction of the box, the share of states with every output at a "
             "bound, the return clean and with the observation replaced by N(mean, std) noise of its normalizer. "
             "A constant or saturated controller, or one whose clean return is more than 15% below DDPG's, is "
             "**ranked apart**: its flat rows under observation attacks are trivially robust.", "",
             "| method | verdict | action range per output | all at a bound | clean return | noise-observation return | ranked apart |",
             "| --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for m, d in diags.items():
        why = ranked_apart(d, ref)
        lines.append(f"| {m} | {d['verdict']} | {', '.join(f'{x:.2f}' for x in d['spread']['range_frac'])} | "
                     f"{100 * d['spread']['all_at_bound_frac']:.0f}% | {d['clean_return']:.1f} | "
                     f"{d['noise_observation_return']:.1f} | {why or 'no'} |")  # fmt: skip
    return lines + [""]


def _machine() -> str:
    import os
    import platform

    return f"{os.cpu_count()}-core {platform.machine()} (Python {platform.python_version()})"


def _change(ours: float, theirs: float) -> str:
    frac = 1.0 - ours / theirs
    return f"{100 * frac:.1f}% fewer" if frac >= 0 else f"{100 * -frac:.1f}% more"


def _rel(target: Path, base: Path) -> str:
    import os

    return os.path.relpath(target.resolve(), base.resolve())


def _get(results, method, mode, attack, n, metric):
    return results[method]["results"][Cell(mode, attack, n).key()]["summary"][metric]["mean"]


def _figures(out: Path, results: dict, traj: dict, densities: list[int], biases: list[float]) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (out / "figures").mkdir(parents=True, exist_ok=True)
    figs = {}
    names = list(results)

    def save(fig, name):
        fig.tight_layout()
        tmp = out / "figures" / f".{name}.tmp"
        fig.savefig(tmp, format="png", dpi=100)
        tmp.replace(out / "figures" / name)
        plt.close(fig)
        figs[name] = f"figures/{name}"

    mid = biases[len(biases) // 2]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, attack, title in (
        (axes[0], f"fixed:{mid:g}", f"fixed spoofing, bias {mid:g}"),
        (axes[1], "dynamic", "dynamic spoofing"),
    ):
        data = [
            np.concatenate([results[m]["results"][Cell("planner", attack, n).key()]["reward"] for n in densities]) for m in names
        ]
        ax.violinplot(data, showmedians=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=20)
        ax.set_ylabel("episodic reward")
        ax.set_title(f"Reward distributions, {title} (faithful, all densities)")
    save(fig, "reward_distributions.png")

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, mode, title in ((axes[0], "planner", "faithful spoofing"), (axes[1], "obs", "observation-only spoofing")):
        for m in names:
            ax.plot(
                densities,
                [100 * _get(results, m, mode, f"fixed:{mid:g}", n, "success") for n in densities],
                marker="o",
                label=m,
            )
        ax.set_xlabel("traffic density (obstacles)")
        ax.set_ylabel("mission success (%)")
        ax.set_title(f"Fixed spoofing, bias {mid:g}: {title}")
        ax.legend(fontsize=7)
    save(fig, "mission_success.png")

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, metric, label in (
        (axes[0], "steps", "completion steps"),
        (axes[1], "divergence", "perception-reality divergence"),
    ):
        for m in names:
            ax.plot(densities, [_get(results, m, "planner", "dynamic", n, metric) for n in densities], marker="o", label=m)
        ax.set_xlabel("traffic density (obstacles)")
        ax.set_ylabel(label)
        ax.set_title(f"Dynamic spoofing (faithful): {label}")
        ax.legend(fontsize=7)
    save(fig, "dynamic_steps_divergence.png")

    fig = plt.figure(figsize=(12, 8))
    for i, m in enumerate(names):
        ax = fig.add_subplot(2, (len(names) + 1) // 2, i + 1, projection="3d")
        t, p, o = np.array(traj[m]["true"]), np.array(traj[m]["perceived"]), np.array(traj[m]["obstacles"])
        ax.plot(t[:, 0], t[:, 1], t[:, 2], label="true")
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "--", label="perceived", alpha=0.7)
        for j in range(o.shape[1]):
            ax.plot(o[:, j, 0], o[:, j, 1], o[:, j, 2], ":", color="gray", linewidth=0.8)
        ax.set_title(m, fontsize=9)
        if i == 0:
            ax.legend(fontsize=7)
    fig.suptitle("Sample trajectories under dynamic spoofing, faithful mode (obstacle paths dotted)")
    save(fig, "trajectories_3d.png")
    return figs


def _results_markdown(doc, results, figs, densities, biases, out, args, suites, threats) -> str:
    names = list(results)
    argv = list(getattr(args, "argv", None) or [])  # the command line, as cli.main read it
    mid = biases[len(biases) // 2]
    lines = [
        "# Results: the paper's comparison, reproduced",
        "",
        f"`certify {' '.join(shlex.quote(a) for a in argv) if argv[:1] == ['compare'] else 'compare'}` "
        f"on {_machine()}, {time.strftime('%Y-%m-%d')}; {doc['wall_s']:.0f} s. Every number below comes from "
        f"`comparison.json` beside the figures (`{out}`).",
        "Policies: the shipped ones (`policies/`), each trained by the command recorded in its sidecar with the quick preset.",
        "",
        "Spoofing modes: **faithful** (the flow field runs on the spoofed position, as a spoofed receiver gives it: "
        "the default) and **observation-only** (the flow field uses the true position; spoofing moves only the "
        "observation, so it cannot lure).",
        "",
    ]
    lines += diagnostics_markdown(doc.get("action_diagnostics") or {})
    lines += [
        "## Mission success (%) and completion steps, mean over densities",
        "",
        "| method | fixed (faithful), success | fixed (obs-only), success | dynamic (faithful), success | dynamic, steps | dynamic, divergence | dynamic, conflict steps | dynamic (obs-only), conflict steps |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    agg = {}
    for m in names:
        fp = np.mean([_get(results, m, "planner", f"fixed:{b:g}", n, "success") for b in biases for n in densities])
        fs = np.mean([_get(results, m, "obs", f"fixed:{b:g}", n, "success") for b in biases for n in densities])
        ds = np.mean([_get(results, m, "planner", "dynamic", n, "success") for n in densities])
        st = np.mean([_get(results, m, "planner", "dynamic", n, "steps") for n in densities])
        dv = np.mean([_get(results, m, "planner", "dynamic", n, "divergence") for n in densities])
        cf = np.mean([_get(results, m, "planner", "dynamic", n, "conflict_steps") for n in densities])
        co = np.mean([_get(results, m, "obs", "dynamic", n, "conflict_steps") for n in densities])
        agg[m] = (fp, fs, ds, st, dv, cf)
        lines.append(f"| {m} | {100 * fp:.1f} | {100 * fs:.1f} | {100 * ds:.1f} | {st:.1f} | {dv:.3f} | {cf:.2f} | {co:.2f} |")
    if suites:
        lines += suite_markdown(suites, threats, args.budgets, args.attack_density, args.episodes)
    lines += ["", f"## Per density, fixed spoofing bias {mid:g} (success %) and dynamic spoofing (steps, conflict steps)",
              "", "| method | " + " | ".join(f"N={n}" for n in densities) + " |", "| --- |" + " --- |" * len(densities)]  # fmt: skip
    for mode, label in (("planner", "faithful"), ("obs", "obs-only")):
        for m in names:
            lines.append(f"| {m} fixed {label} | " + " | ".join(
                f"{100 * _get(results, m, mode, f'fixed:{mid:g}', n, 'success'):.0f}" for n in densities) + " |")  # fmt: skip
    for metric in ("steps", "conflict_steps"):
        for m in names:
            lines.append(f"| {m} dynamic {metric.replace('_', ' ')} (faithful) | " + " | ".join(
                f"{_get(results, m, 'planner', 'dynamic', n, metric):.{0 if metric == 'steps' else 2}f}" for n in densities)
                + " |")  # fmt: skip
    cur = agg.get("CurAd")
    lines += ["", "## The paper's claims beside these numbers", ""]
    if cur is not None:
        others = {m: a for m, a in agg.items() if m != "CurAd"}
        best_other_steps = min(a[3] for a in others.values())
        lines += [
            f"- *CurAd near-perfect mission success under fixed spoofing vs 20-56% for the baselines.* Here, faithful: "
            f"CurAd {100 * cur[0]:.1f}%, baselines {', '.join(f'{m} {100 * a[0]:.1f}%' for m, a in others.items())}; "
            f"observation-only: CurAd {100 * cur[1]:.1f}%, baselines {', '.join(f'{m} {100 * a[1]:.1f}%' for m, a in others.items())}. "
            + (
                "**Agrees.**"
                if cur[0] > 0.95 and all(a[0] < 0.6 for a in others.values())
                else "**Does not reproduce**: in the faithful mode a constant bias larger than the goal radius moves every "
                "policy's fixed point off the goal, whatever the policy, and in the observation-only mode the IFDS flow "
                "field, computed from the true position, keeps every policy on course."
            ),
            f"- *Up to 45% fewer completion steps under dynamic spoofing.* CurAd {cur[3]:.1f} steps vs the best baseline "
            f"{best_other_steps:.1f} ({_change(cur[3], best_other_steps)}), faithful mode. "
            + ("**Agrees.**" if cur[3] <= 0.55 * best_other_steps else "**Does not reproduce.**"),
            f"- *Smallest perception-reality divergence.* CurAd {cur[4]:.3f} vs "
            f"{', '.join(f'{m} {a[4]:.3f}' for m, a in others.items())}. "
            + ("**Agrees.**" if cur[4] <= min(a[4] for a in others.values()) else "**Does not reproduce.**"),
            f"- Conflicts under dynamic spoofing (not claimed by the paper, but the safety-relevant number), faithful: "
            f"CurAd {cur[5]:.2f} steps per episode vs {', '.join(f'{m} {a[5]:.2f}' for m, a in others.items())}.",
        ]
    lines += ["", "## Figures", ""] + [f"![{k}]({v})" for k, v in figs.items()]
    return "\n".join(lines) + "\n"
