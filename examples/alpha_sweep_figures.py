"""The paper's action-robust α sweep (Figs. 3-5) and CurAd against AR in forgetting (Fig. 6b), over
seeds, from trained runs.

    python examples/alpha_sweep_figures.py --group 'DDPG=runs/eval/DDPG' --group 'α=0.1=runs/eval/MNE' \\
        --group 'α=0.2=runs/alpha_sweep/mne_a0.2' ... --out DIR [--eps 1:5:0.5] [--episodes 20] [--density 1]

A group is LABEL=FOLDER: a folder of seed_k/ policy folders (`certify train ... --seeds`) or one
policy folder. Writes into DIR:
- convergence.png (Fig. 3): each seed's training curve (train_log.json: the mean return of the
  last 20 training episodes against the episodes begun), the seeds' mean and range per group on
  a common grid of episodes (groups without training logs, e.g. CurAd, are left out);
- reward_kde.png (Fig. 4): a Gaussian KDE (scipy, Scott's bandwidth) of the clean returns of
  `--kde-episodes` evaluation episodes per seed, pooled over a group's seeds;
- forgetting.png (Figs. 5 and 6b): f^ε of eq. 18 (certify.bounds.forgetting: the nominal DDPG's
  clean TD errors against the policy's under 10-step PGD-ε from the nominal DDPG) on `--episodes`
  episodes per seed and ε, the mean and standard deviation over the group's seeds;
- alpha_sweep.json: every number plotted, with the command and the machine.
Every number is an estimate: descriptive statistics of the episodes and seeds flown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def seeds_of(folder: Path) -> list[Path]:
    """The policy folders of a group: its seed_k/ subfolders (in k order), or the folder itself."""
    seeds = sorted(folder.glob("seed_*/policy.safetensors"), key=lambda p: int(p.parent.name.split("_")[1]))
    out = [p.parent for p in seeds] if seeds else [folder]
    for p in out:
        if not (p / "policy.safetensors").is_file():
            raise SystemExit(f"{p}: no policy.safetensors (not a policy folder nor a folder of seed_k/ policies)")
    return out


def parse_group(spec: str) -> tuple[str, Path]:
    label, sep, folder = spec.rpartition("=")
    if not sep or not label:
        raise SystemExit(f"--group {spec!r}: expected LABEL=FOLDER")
    return label, Path(folder)


def parse_eps(spec: str) -> list[float]:
    if ":" in spec:
        lo, hi, step = map(float, spec.split(":"))
        return [round(x, 10) for x in np.arange(lo, hi + step / 2, step)]
    return [float(x) for x in spec.split(",")]


def training_curve(run: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(episodes begun, mean return of the last 20 training episodes) from train_log.json."""
    path = run / "train_log.json"
    if not path.is_file():
        return None
    rows = [r for r in json.loads(path.read_text()).get("log", []) if r.get("mean_return_last20") is not None]
    if not rows:
        return None
    return np.array([r["episodes"] for r in rows], float), np.array([r["mean_return_last20"] for r in rows], float)


def on_grid(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """The curves interpolated onto a common grid of episodes (up to the shortest run's last)."""
    hi = min(c[0][-1] for c in curves)
    lo = max(c[0][0] for c in curves)
    grid = np.linspace(lo, hi, points)
    return grid, np.stack([np.interp(grid, x, y) for x, y in curves])


def finish(plt, fig, ax, path: Path, xlabel: str, ylabel: str, title: str) -> None:
    """Label one figure and write it as PNG."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    from scipy.stats import gaussian_kde

    from agents.checkpoint import load_policy
    from certify.attacks.threats import Threat
    from certify.bounds.forgetting import forgetting_value
    from certify.runner.collect import collect
    from common.atomic_io import atomic_write_json
    from common.progress import progress
    from common.torch_threads import single_threaded

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", action="append", required=True, help="LABEL=FOLDER (repeat)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--eps", default="1:5:0.5", help="PGD ε of the forgetting curve: lo:hi:step or a list")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per seed and ε for f^ε")
    ap.add_argument("--kde-episodes", type=int, default=100, help="clean evaluation episodes per seed for the KDE")
    ap.add_argument("--density", type=int, default=None, help="obstacles (default: each policy's training env)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    groups = [parse_group(g) for g in a.group]
    eps_list = parse_eps(a.eps)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    nominal = load_policy(ROOT / "policies" / "ddpg")
    t0 = time.perf_counter()
    result: dict = {"command": "python " + " ".join(sys.argv), "machine": f"{platform.machine()}, {platform.python_version()}",
                    "date": time.strftime("%Y-%m-%d"), "eps": eps_list, "episodes": a.episodes,
                    "kde_episodes": a.kde_episodes, "groups": {}}  # fmt: skip
    runs = {label: seeds_of(folder) for label, folder in groups}
    bar = progress(total=sum(len(r) for r in runs.values()) * (len(eps_list) + 1), desc="alpha sweep", unit="batch")
    with single_threaded():
        for label, seeds in runs.items():
            g = {"folders": [str(p) for p in seeds], "seeds": len(seeds), "returns": [], "forgetting": []}
            curves = [c for c in map(training_curve, seeds) if c is not None]
            if curves:
                grid, ys = on_grid(curves)
                g["convergence"] = {"episodes": grid.tolist(), "mean": ys.mean(0).tolist(), "min": ys.min(0).tolist(),
                                    "max": ys.max(0).tolist(),
                                    # the exploitation phase: the last quarter of the grid, per seed
                                    "last_quarter_mean": ys[:, -25:].mean(1).tolist(),
                                    "last_quarter_std": ys[:, -25:].std(1).tolist()}  # fmt: skip
            for k, run in enumerate(seeds):
                pol = load_policy(run)
                cfg = pol.env_config if a.density is None else dataclasses.replace(pol.env_config, num_obstacles=a.density)
                ep = collect(pol.actor, cfg, Threat("clean"), a.kde_episodes, seed=a.seed + 50_000, keep_trajectories=False)
                g["returns"].append([float(r.sum()) for r in ep.rew])
                bar.update()
                row = []
                for eps in eps_list:
                    row.append(forgetting_value(pol, nominal, eps, a.episodes, a.seed + 1000 * k,
                                                env_config=None if a.density is None else cfg))  # fmt: skip
                    bar.update()
                g["forgetting"].append(row)
            f = np.array(g["forgetting"])
            g["forgetting_mean"], g["forgetting_std"] = f.mean(0).tolist(), f.std(0, ddof=1 if len(f) > 1 else 0).tolist()
            pooled = np.concatenate([np.array(r) for r in g["returns"]])
            g["return_mean"], g["return_std"] = float(pooled.mean()), float(pooled.std(ddof=1))
            result["groups"][label] = g
    bar.close()
    result["wall_s"] = time.perf_counter() - t0

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, g in result["groups"].items():
        c = g.get("convergence")
        if c:
            line = ax.plot(c["episodes"], c["mean"], label=f"{label} ({g['seeds']} seeds)")[0]
            ax.fill_between(c["episodes"], c["min"], c["max"], color=line.get_color(), alpha=0.2)
    finish(plt, fig, ax, out / "convergence.png", "training episodes", "mean return of the last 20 training episodes",
           "Convergence (mean and range over seeds)")  # fmt: skip

    fig, ax = plt.subplots(figsize=(7, 4.2))
    lo = min(min(min(r) for r in g["returns"]) for g in result["groups"].values())
    hi = max(max(max(r) for r in g["returns"]) for g in result["groups"].values())
    xs = np.linspace(lo - 5, hi + 5, 400)
    for label, g in result["groups"].items():
        pooled = np.concatenate([np.array(r) for r in g["returns"]])
        if np.ptp(pooled) > 0:
            ax.plot(xs, gaussian_kde(pooled)(xs), label=f"{label}: {pooled.mean():.1f} ± {pooled.std(ddof=1):.1f}")
    finish(plt, fig, ax, out / "reward_kde.png", "clean episode return", "density (Gaussian KDE)",
           f"Reward distributions ({a.kde_episodes} episodes per seed, pooled)")  # fmt: skip

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, g in result["groups"].items():
        ax.errorbar(eps_list, g["forgetting_mean"], yerr=g["forgetting_std"], marker="o", capsize=3,
                    label=f"{label} ({g['seeds']} seeds)")  # fmt: skip
    finish(plt, fig, ax, out / "forgetting.png", "PGD ε (standardized units, 10 steps, from the nominal DDPG)",
           "forgetting f^ε (eq. 18)", "Forgetting against ε (mean ± std over seeds)")  # fmt: skip
    atomic_write_json(out / "alpha_sweep.json", result)

    print(f"{'group':>12} {'seeds':>5} {'clean return':>16} {'last-quarter training':>22}  f^ε mean (std) at ε = "
          + ", ".join(f"{e:g}" for e in eps_list))  # fmt: skip
    for label, g in result["groups"].items():
        c = g.get("convergence")
        tr = f"{np.mean(c['last_quarter_mean']):8.1f} ± {np.mean(c['last_quarter_std']):4.1f}" if c else "—"
        fs = ", ".join(f"{m:.1f} ({s:.1f})" for m, s in zip(g["forgetting_mean"], g["forgetting_std"], strict=True))
        print(f"{label:>12} {g['seeds']:5d} {g['return_mean']:8.1f} ± {g['return_std']:5.1f} {tr:>22}  {fs}")
    print(f"wrote {out}/convergence.png, reward_kde.png, forgetting.png, alpha_sweep.json ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
