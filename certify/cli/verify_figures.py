"""`certify verify`'s figures: per pattern, the reachable tube in 3-D with sampled attacked
trajectories and the worst attack found, and the clearance bound against the sampled and searched
minima per step (PNG files verify.json links)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def verify_figures(tmp: Path, sc_env, results: list[dict]) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from envs.traffic import obstacle_states, pattern_table

    (tmp / "figures").mkdir(exist_ok=True)
    figs = {}
    for r in results:
        p = r["pattern"]
        lo, hi = np.array(r["hull_lo"], dtype=float), np.array(r["hull_hi"], dtype=float)
        P = r["_samples"]["positions"]
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
        for traj in P[:: max(1, len(P) // 60)]:
            ax.plot(traj[:, 0], traj[:, 1], traj[:, 2], color="tab:blue", alpha=0.15, linewidth=0.6)
        ok = ~np.isnan(lo).any(axis=1)
        for k in np.flatnonzero(ok)[::2]:
            _box(ax, lo[k], hi[k])
        t = np.arange(len(lo)) * sc_env.dt
        c, _ = obstacle_states(pattern_table(np.tile(np.asarray(r["obstacles"]), (len(t), 1))), t)
        for n in range(c.shape[1]):
            ax.plot(c[:, n, 0], c[:, n, 1], c[:, n, 2], color="k", linestyle=":", label="obstacle centres" if n == 0 else None)
        f = r["_worst"]["positions"]
        ax.plot(f[:, 0], f[:, 1], f[:, 2], color="tab:red", label=f"worst attack found ({r['_worst']['source']})")
        ax.set_title(f"pattern {p}: reachable boxes (every 2nd step), sampled attacked trajectories")
        ax.legend(fontsize=7)
        name = f"tube_pattern{p}.png"
        fig.savefig(tmp / "figures" / name, dpi=90)
        plt.close(fig)
        figs[name] = f"figures/{name}"
        fig, ax = plt.subplots(figsize=(7, 4))
        steps = np.arange(len(r["clearance_bound"]))
        ax.plot(steps, np.array(r["clearance_bound"], dtype=float), label="certified lower bound", color="k")
        ax.plot(steps, np.array(r["sampled_min_clearance"], dtype=float), label=f"sampled minimum ({len(P)} trajectories)")
        ax.plot(steps, np.array(r["search_clearance"], dtype=float), label="worst attack found (search)", color="tab:red")
        ax.axhline(0, color="gray", linewidth=0.8)
        ax.set_xlabel("step")
        ax.set_ylabel("true clearance")
        ax.set_title(f"pattern {p}: {r['verdict']}")
        ax.legend(fontsize=7)
        fig.tight_layout()
        name = f"clearance_pattern{p}.png"
        fig.savefig(tmp / "figures" / name, dpi=90)
        plt.close(fig)
        figs[name] = f"figures/{name}"
    return figs


def _box(ax, lo, hi) -> None:
    xs = [(lo[0], hi[0])[i] for i in (0, 1, 1, 0, 0)]
    ys = [(lo[1], hi[1])[i] for i in (0, 0, 1, 1, 0)]
    for z in (lo[2], hi[2]):
        ax.plot(xs, ys, [z] * 5, color="tab:green", linewidth=0.5, alpha=0.6)
