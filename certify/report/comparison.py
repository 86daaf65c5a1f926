"""The comparison's document (`certify compare`): the cell key of comparison.json, the ranked-apart
rule, the figures and RESULTS.md's markdown."""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from certify.runner.compare_suite import suite_markdown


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
             "The best fixed action is a cross-entropy search over the action box (agents/fixed_action.py) flown on "
             "the same episodes; the last verdict is agents/observation_use.py's.", "",
             "| method | verdict | action range per output | all at a bound | clean return | noise-observation return | "
             "best fixed action's return | flies better than without its observation? | ranked apart |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for m, d in diags.items():
        why = ranked_apart(d, ref)
        u = d.get("use")
        fixed, use = (f"{u['fixed_return']:.1f}", u["verdict"]) if u else ("not measured", "not measured")
        lines.append(f"| {m} | {d['verdict']} | {', '.join(f'{x:.2f}' for x in d['spread']['range_frac'])} | "
                     f"{100 * d['spread']['all_at_bound_frac']:.0f}% | {d['clean_return']:.1f} | "
                     f"{d['noise_observation_return']:.1f} | {fixed} | {use} | {why or 'no'} |")  # fmt: skip
    return lines + [""]


def _machine() -> str:
    import os
    import platform

    return f"{os.cpu_count()}-core {platform.machine()} (Python {platform.python_version()})"


def _change(ours: float, theirs: float) -> str:
    frac = 1.0 - ours / theirs
    return f"{100 * frac:.1f}% fewer" if frac >= 0 else f"{100 * -frac:.1f}% more"


def rel_path(target: Path, base: Path) -> str:
    import os

    return os.path.relpath(target.resolve(), base.resolve())


def _get(results, method, mode, attack, n, metric):
    return results[method]["results"][Cell(mode, attack, n).key()]["summary"][metric]["mean"]


def figures(out: Path, results: dict, traj: dict, densities: list[int], biases: list[float]) -> dict:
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


def results_markdown(doc, results, figs, densities, biases, out, args, suites, threats) -> str:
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
        "observation, so it cannot lure). The GNSS receiver is each policy's environment's, the same under every "
        "condition (its noise σ: 0 for every shipped policy; docs/ATTACKS.md, \"One receiver\").",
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
