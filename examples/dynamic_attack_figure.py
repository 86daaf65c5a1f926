"""The paper's trajectory figure under dynamic GNSS spoofing, for today's shipped policies: per
policy one episode (the same seed for every policy) flown clean and under the dynamic (luring)
attack in the faithful mode (the flow field on the spoofed position), drawn from above (x-y) and
from the side (x-z): the true path, the path the UAV perceives, the clean path, the goal ball,
and the obstacles at the attacked flight's closest approach with their paths.

    python examples/dynamic_attack_figure.py [--policies DDPG=policies/ddpg,CurAd=policies/curad]
        [--seed 7] [--density 1] --out docs/figures/dynamic_attack.png

Writes the PNG and, beside it, a JSON with each flight's success, steps, conflict steps and least
true clearance (the numbers the figure shows). Descriptive: one episode per policy, not a statistic.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def flight(bundle, density: int, seed: int, attack: str) -> dict:
    """One episode of `bundle`'s actor at `density`, faithful mode, under `attack` (none | dynamic):
    per step the true and perceived positions and the obstacles' centres, and its outcome."""
    from agents.networks import NumpyPolicy
    from envs import EnvConfig
    from envs.rollout import InfoRecorder, MetricsRecorder, fly, make_attacked_vector_env

    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": density, "spoof_planner": True})
    env = make_attacked_vector_env(cfg, 1, attack)
    paths, rec = InfoRecorder(["true_position", "perceived_position", "obstacle_positions"]), MetricsRecorder()
    fly(env, NumpyPolicy(bundle.actor), cfg.max_steps, [paths, rec], seed=seed)
    p, m = paths.paths[0], rec.metrics()
    return {"true": np.array(p["true_position"]), "perceived": np.array(p["perceived_position"]),
            "obstacles": np.array(p["obstacle_positions"]), "goal": np.asarray(cfg.goal), "radius": cfg.goal_radius,
            "axes": np.asarray(cfg.obstacle_axes), "success": bool(m.success[0]), "steps": int(m.steps[0]),
            "conflict_steps": int(m.conflict_steps[0]), "min_clearance_true": float(m.min_clearance_true[0])}  # fmt: skip


def draw(ax, clean: dict, att: dict, dims: tuple[int, int]) -> None:
    i, j = dims
    from matplotlib.patches import Circle

    ax.plot(clean["true"][:, i], clean["true"][:, j], color="0.6", lw=1.2, label="clean flight")
    ax.plot(att["true"][:, i], att["true"][:, j], color="tab:red", lw=1.6, label="true path, dynamic spoofing")
    ax.plot(att["perceived"][:, i], att["perceived"][:, j], color="tab:blue", lw=1.0, ls="--", label="perceived path")
    k = int(np.argmin(np.linalg.norm(att["true"][:, None] - att["obstacles"], axis=2).min(axis=1)))
    for n in range(att["obstacles"].shape[1]):
        ax.plot(att["obstacles"][:, n, i], att["obstacles"][:, n, j], color="tab:green", lw=0.6, alpha=0.5)
        ax.add_patch(Circle((att["obstacles"][k, n, i], att["obstacles"][k, n, j]), float(att["axes"][i]), color="tab:green",
                            alpha=0.25))  # fmt: skip
    ax.plot(*att["true"][k, [i, j]], "o", color="tab:red", ms=4)
    ax.add_patch(Circle((att["goal"][i], att["goal"][j]), att["radius"], color="k", fill=False))
    ax.plot(*att["goal"][[i, j]], "k*", ms=9, label="goal")
    ax.set_xlabel("xyz"[i])
    ax.set_ylabel("xyz"[j])
    ax.set_aspect("equal", adjustable="datalim")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="DDPG=policies/ddpg,CurAd=policies/curad")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--density", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.checkpoint import load_policy

    specs = [s.split("=", 1) for s in a.policies.split(",")]
    fig, axes = plt.subplots(len(specs), 2, figsize=(11, 4.6 * len(specs)), squeeze=False)
    numbers = {}
    for row, (name, path) in enumerate(specs):
        bundle = load_policy(ROOT / path if not Path(path).is_absolute() else path)
        clean, att = (flight(bundle, a.density, a.seed, k) for k in ("none", "dynamic"))
        for col, dims in enumerate(((0, 1), (0, 2))):
            draw(axes[row, col], clean, att, dims)
        axes[row, 0].set_title(f"{name}: dynamic spoofing, {'reached the goal' if att['success'] else 'missed the goal'} "
                               f"in {att['steps']} steps, {att['conflict_steps']} conflict steps (from above)",
                               fontsize=9)  # fmt: skip
        axes[row, 1].set_title(f"{name}: from the side; clean {clean['steps']} steps", fontsize=9)
        numbers[name] = {k: {f: v[f] for f in ("success", "steps", "conflict_steps", "min_clearance_true")}
                         for k, v in (("clean", clean), ("dynamic", att))}  # fmt: skip
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"Dynamic GNSS spoofing, faithful mode, density {a.density}, episode seed {a.seed}", fontsize=11)
    fig.tight_layout()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, out)  # atomic: a reader never sees half a figure
    side = out.with_suffix(".json")
    side_tmp = side.with_suffix(".tmp")
    side_tmp.write_text(json.dumps({"seed": a.seed, "density": a.density, "policies": numbers}, indent=1) + "\n")
    os.replace(side_tmp, side)
    print(json.dumps(numbers))
    print(f"wrote {out} and {side}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
