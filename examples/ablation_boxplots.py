"""The paper's ablation box plots over training seeds (its Figs. on the curriculum's stopping
condition and Δε: the test-time reward distribution, the conflict distribution, the count of
episodes with a conflict, and the sensitivity to the adversarial step), from a `certify sweep`
store.

    python examples/ablation_boxplots.py --store STORE --out DIR [--threat fixed:0.05] [--density 8]
        [--stopping MNE-expert,CurAd.emax3,CurAd.emax4,CurAd.emax5] [--steps CurAd.emax4,CurAd.deps1,CurAd.deps2]

STORE is the folder of a sweep (`certify sweep ... --store STORE`) over the variants' training seeds
(each method a `certify train --seeds` folder, so its jobs are NAME#<s>). The episodes are read
through the sweep's own store (certify.runner.sweep_store: every row checked, never trusted), one
task (threat, density) at a time. Writes into DIR:
- stopping_rewards.png, stopping_conflicts.png: per method of `--stopping`, one box of the episodes'
  returns (conflict steps) pooled over its seeds, each seed's median as a dot beside it;
- stopping_nonzero.png: per method and seed, the episodes with at least one conflict step;
- steps_rewards.png: the same box for the methods of `--steps` (the Δε sensitivity);
- ablation_boxplots.json: every number plotted (per method and seed: the quartiles, mean, the
  nonzero-conflict count), the command, the machine and date.
Every number is an estimate: descriptive statistics of the episodes flown.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def episodes_by_seed(store_dir: Path, threat: str, density: int) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """{method: {training seed: {metric: (episodes,) array}}} of one task of a sweep store; a
    method without a training seed (a single policy) is seed 0. Blocks of one seed are joined in
    block order."""
    from certify.runner.seed_runs import split_method
    from certify.runner.sweep import EvalJob
    from certify.runner.sweep_store import MANIFEST, METRICS, SweepStore, read_manifest
    from common.outputs import OutputError

    path = store_dir / MANIFEST
    if not path.is_file():
        raise SystemExit(f"--store {store_dir}: no {MANIFEST} (not a certify sweep store)")
    try:
        jobs = [EvalJob(**d) for d in read_manifest(path)["jobs"]]
        store = SweepStore(store_dir, jobs)
    except OutputError as e:
        raise SystemExit(f"--store {store_dir}: {e}") from None
    except (TypeError, KeyError) as e:
        raise SystemExit(f"--store {store_dir}: {MANIFEST} does not list sweep jobs ({e})") from None
    try:
        held = store.done()
        picked = sorted((j for j in jobs if j.threat == threat and j.density == density and j.key() in held),
                        key=lambda j: (j.method, j.block))  # fmt: skip
        out: dict[str, dict[int, dict[str, list]]] = {}
        for j in picked:
            base, seed = split_method(j.method)
            row = out.setdefault(base, {}).setdefault(0 if seed is None else seed, {m: [] for m in METRICS})
            for m, v in store.get(j).items():
                row[m].extend(v)
    finally:
        store.close()
    if not out:
        tasks = sorted({(j.threat, j.density) for j in jobs})
        raise SystemExit(f"--store {store_dir}: no finished job of threat {threat!r} at density {density} "
                         f"(its tasks: {', '.join(f'{t} N={n}' for t, n in tasks)})")  # fmt: skip
    return {m: {s: {k: np.asarray(v, float) for k, v in d.items()} for s, d in sorted(seeds.items())}
            for m, seeds in out.items()}  # fmt: skip


def describe(x: np.ndarray) -> dict:
    """Quartiles, whisker ends (1.5 IQR, matplotlib's rule), mean and count of one sample."""
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    iqr = q3 - q1
    inside = x[(x >= q1 - 1.5 * iqr) & (x <= q3 + 1.5 * iqr)]
    return {"n": int(x.size), "mean": float(x.mean()), "q1": float(q1), "median": float(med), "q3": float(q3),
            "whisker_lo": float(inside.min()), "whisker_hi": float(inside.max())}  # fmt: skip


def box_figure(plt, path: Path, data: dict, metric: str, ylabel: str, title: str) -> None:
    """One box per method of the episodes pooled over its seeds, each seed's median a dot."""
    names = list(data)
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2, 4.5))
    ax.boxplot([np.concatenate([s[metric] for s in data[m].values()]) for m in names], tick_labels=names)
    for i, m in enumerate(names, start=1):
        meds = [float(np.median(s[metric])) for s in data[m].values()]
        ax.scatter(np.full(len(meds), i + 0.3), meds, s=14, color="tab:red", zorder=3,
                   label="a seed's median" if i == 1 else None)  # fmt: skip
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--threat", default="fixed:0.05")
    ap.add_argument("--density", type=int, default=8)
    ap.add_argument("--stopping", default="MNE-expert,CurAd.emax3,CurAd.emax4,CurAd.emax5")
    ap.add_argument("--steps", default="CurAd.emax4,CurAd.deps1,CurAd.deps2")
    a = ap.parse_args()
    data = episodes_by_seed(Path(a.store), a.threat, a.density)
    stopping, steps = a.stopping.split(","), a.steps.split(",")
    missing = [m for m in stopping + steps if m not in data]
    if missing:
        raise SystemExit(f"--store {a.store}: no episodes of {', '.join(missing)} on {a.threat} N={a.density} "
                         f"(it has {', '.join(sorted(data))})")  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = {m: len(data[m]) for m in data}
    task = f"{a.threat}, {a.density} obstacles;\nepisodes pooled over each method's training seeds"
    box_figure(plt, out / "stopping_rewards.png", {m: data[m] for m in stopping}, "reward", "return per episode",
               f"Test-time return by the curriculum's stopping point ({task})")  # fmt: skip
    box_figure(plt, out / "stopping_conflicts.png", {m: data[m] for m in stopping}, "conflict_steps",
               "conflict steps per episode", f"Conflicts by the curriculum's stopping point ({task})")  # fmt: skip
    box_figure(plt, out / "steps_rewards.png", {m: data[m] for m in steps}, "reward", "return per episode",
               f"Test-time return by the curriculum's step Δε ({task})")  # fmt: skip
    fig, ax = plt.subplots(figsize=(1.6 * len(stopping) + 2, 4.5))
    width = 0.8 / max(seeds[m] for m in stopping)
    labelled: set[int] = set()
    for i, m in enumerate(stopping):
        for k, (s, ep) in enumerate(data[m].items()):
            ax.bar(i + k * width, int(np.count_nonzero(ep["conflict_steps"])), width,
                   color=f"C{k}", label=None if k in labelled else f"seed {s}")  # fmt: skip
            labelled.add(k)
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(stopping))], stopping, fontsize=8)
    ax.set_ylabel("episodes with a conflict step")
    ax.set_title(f"Episodes with a conflict, per training seed ({a.threat}, {a.density} obstacles)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "stopping_nonzero.png", dpi=100)
    plt.close(fig)
    doc = {"command": "python " + " ".join(sys.argv), "machine": f"{platform.machine()}, {platform.python_version()}",
           "date": time.strftime("%Y-%m-%d"), "threat": a.threat, "density": a.density,
           "guarantee": "estimate (descriptive statistics of the episodes flown)",
           "methods": {m: {"pooled": {k: describe(np.concatenate([s[k] for s in d.values()])) for k in ("reward", "conflict_steps")},
                           "seeds": {str(s): {"reward": describe(ep["reward"]), "conflict_steps": describe(ep["conflict_steps"]),
                                              "episodes_with_conflict": int(np.count_nonzero(ep["conflict_steps"]))}
                                     for s, ep in d.items()}}
                       for m, d in data.items() if m in stopping + steps}}  # fmt: skip
    from common.atomic_io import atomic_write_json

    atomic_write_json(out / "ablation_boxplots.json", doc)
    print(f"wrote {out}/stopping_rewards.png, stopping_conflicts.png, stopping_nonzero.png, steps_rewards.png, "
          "ablation_boxplots.json")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
