"""The curriculum's convergence across seeds, from stored stage logs only (no evaluation): per stage
ε_k, the W1 between successive experts' TD distributions (β_k, Algorithm 3's stopping statistic),
the stage policy's clean return and its return with the observation replaced by noise (each stage
log's 20-episode estimates), for one or more groups of `certify train curad` runs.

    python examples/curriculum_convergence.py CurAd=runs/curad_online_s0,runs/curad_seeds \\
        CurAd-stab=runs/curad_stab_s0,runs/curad_stab_seeds --out docs/seeds/curad_convergence

Writes OUT/beta.png (β_k per stage, each seed a line), OUT/clean_return.png (the stage policies'
clean and noise-observation returns, median and range over seeds) and OUT/convergence.json (the
numbers). A `--seeds` folder (seed_k/ inside) counts as its seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def stage_logs(paths: str) -> list[dict]:
    out = []
    for p in map(Path, paths.split(",")):
        seeds = sorted(p.glob("seed_*/stage_log.json"))
        for f in seeds or [p / "stage_log.json"]:
            if not f.is_file():
                raise SystemExit(f"{f.parent}: no stage_log.json (not a certify train curad folder)")
            out.append(json.loads(f.read_text()))
    return out


def table(logs: list[dict]) -> dict:
    """Per stage: ε, and β, clean and noise-observation return per seed (NaN where a seed stopped)."""
    n = max(len(d["stages"]) for d in logs)
    eps, beta, clean, noise = [None] * n, np.full((len(logs), n), np.nan), np.full((len(logs), n), np.nan), \
        np.full((len(logs), n), np.nan)  # fmt: skip
    for i, d in enumerate(logs):
        for j, e in enumerate(d["stages"]):
            eps[j] = e["eps"]
            beta[i, j] = e["beta"] if e["beta"] is not None else np.nan
            clean[i, j] = e["policy"]["clean_return"]
            noise[i, j] = e["policy"]["noise_observation_return"]
    return {"eps": eps, "beta": beta, "clean_return": clean, "noise_observation_return": noise}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("groups", nargs="+", help="name=RUN[,RUN...]")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    groups = {g.partition("=")[0]: table(stage_logs(g.partition("=")[2])) for g in a.groups}
    fig, ax = plt.subplots(figsize=(7, 4))
    for (name, t), color in zip(groups.items(), ("tab:red", "tab:blue", "tab:green", "tab:purple"), strict=False):
        for i, row in enumerate(t["beta"]):
            ax.plot(t["eps"], row, color=color, alpha=0.6, marker="o", markersize=3, label=name if i == 0 else None)
    ax.set_xlabel("stage ε (standardized units)")
    ax.set_ylabel("β_k = W1(TD of successive experts)")
    ax.set_yscale("log")
    ax.set_title("Algorithm 3's stopping statistic per stage, each seed a line")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "beta.png", dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4))
    for (name, t), color in zip(groups.items(), ("tab:red", "tab:blue", "tab:green", "tab:purple"), strict=False):
        for key, style in (("clean_return", "-"), ("noise_observation_return", ":")):
            v = t[key]
            ax.plot(t["eps"], np.nanmedian(v, axis=0), style, color=color, marker="o", markersize=3,
                    label=f"{name}: {'clean' if key == 'clean_return' else 'noise observation'} (median)")  # fmt: skip
            ax.fill_between(t["eps"], np.nanmin(v, axis=0), np.nanmax(v, axis=0), color=color, alpha=0.12)
    ax.set_xlabel("stage ε (standardized units)")
    ax.set_ylabel("return of the stage policy (20 episodes)")
    ax.set_title("Stage policies' returns: median and range over seeds")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "clean_return.png", dpi=100)
    plt.close(fig)
    doc = {name: {k: (v if k == "eps" else np.where(np.isfinite(v), v, None).tolist()) for k, v in t.items()}
           for name, t in groups.items()}  # fmt: skip
    (out / "convergence.json").write_text(json.dumps(doc, indent=1) + "\n")
    for name, t in groups.items():
        med = np.nanmedian(t["beta"], axis=0)
        print(f"{name}: {len(t['beta'])} seeds; β_k median per stage " + ", ".join(f"{x:.3g}" for x in med)
              + "; clean return median first/last stage "
              f"{np.nanmedian(t['clean_return'][:, 0]):.1f} / {np.nanmedian(t['clean_return'][:, -1]):.1f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
