"""The paper's per-stage figures of the curriculum (its appendix: computational time per curriculum
stage; box plot of the episodes' steps per stage), from CurAd runs' stage logs and checkpoints.

    python examples/curriculum_stage_figures.py RUN [RUN ...] --out DIR [--episodes 20] [--density 4]

RUN: a `certify train curad` folder (its stage_log.json and stage_NN.safetensors), or a
`certify train curad --seeds` folder (one seed_k/ per seed). Writes DIR/stage_time.png (each
stage's wall time, one box over the runs; from the stage logs: what the training took on the
machine that ran it) and DIR/stage_steps.png (the steps of N evaluation episodes of each stage's
policy under PGD at that stage's ε, the nominal DDPG attacking, pooled over the runs), and
DIR/stage_figures.json with the numbers. The steps are of evaluation episodes (the same seeds for
every stage), not of the training episodes, whose lengths the stage log does not keep.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def runs_of(paths: list[str]) -> list[Path]:
    """Every curriculum run folder named, a --seeds folder expanded to its seeds."""
    out = []
    for p in map(Path, paths):
        seeds = sorted(p.glob("seed_*/stage_log.json"))
        out += [s.parent for s in seeds] if seeds else [p]
    for r in out:
        if not (r / "stage_log.json").is_file():
            raise SystemExit(f"{r}: no stage_log.json (not a certify train curad folder)")
    return out


def main() -> int:
    from agents.checkpoint import load_policy
    from certify.attacks.threats import Threat, ThreatContext
    from certify.runner.collect import collect
    from common.torch_threads import single_threaded
    from envs import EnvConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--density", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    runs = runs_of(a.runs)
    nominal = load_policy(ROOT / "policies" / "ddpg")
    times: dict[int, list[float]] = {}
    steps: dict[int, list[int]] = {}
    eps_of: dict[int, float] = {}
    with single_threaded():
        for r in runs:
            log = json.loads((r / "stage_log.json").read_text())
            for s in log["stages"]:
                k = int(s["stage"])
                times.setdefault(k, []).append(float(s["wall_s"]))
                eps_of[k] = float(s["eps"])
                pol = load_policy(r / f"stage_{k:02d}.safetensors")
                cfg = EnvConfig.from_dict({**pol.env_config.to_dict(), "num_obstacles": a.density, "spoof_planner": True})
                ep = collect(pol.actor, cfg, Threat("pgd", float(s["eps"])), a.episodes, seed=a.seed,
                             context=ThreatContext(nominal=nominal), keep_trajectories=False)
                steps.setdefault(k, []).extend(len(x) for x in ep.rew)
            print(f"{r}: {len(log['stages'])} stages", flush=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    ks = sorted(times)
    labels = [f"{k}\nε={eps_of[k]:g}" for k in ks]
    for name, data, ylabel, title in (
        ("stage_time.png", [times[k] for k in ks], "wall time of the stage (s)",
         f"Computational time per curriculum stage ({len(runs)} runs)"),
        ("stage_steps.png", [steps[k] for k in ks], "steps per episode",
         f"Episode steps per curriculum stage ({a.episodes} evaluation episodes x {len(runs)} runs, PGD at the "
         f"stage's ε, density {a.density})"),
    ):  # fmt: skip
        fig, ax = plt.subplots(figsize=(8, 4.5))
        ax.boxplot(data, tick_labels=labels)
        ax.set_xlabel("curriculum stage")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
    doc = {"runs": [str(r) for r in runs], "episodes": a.episodes, "density": a.density, "seed": a.seed,
           "stages": {k: {"eps": eps_of[k], "wall_s": times[k], "steps_median": float(np.median(steps[k])),
                          "steps_mean": float(np.mean(steps[k]))} for k in ks}}  # fmt: skip
    (out / "stage_figures.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}/stage_time.png, stage_steps.png, stage_figures.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
