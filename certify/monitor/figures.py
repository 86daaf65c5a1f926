"""`certify monitor`'s figures: the detectors' statistics over time and their ROC."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .evaluation import DETECTORS


def monitor_figures(tmp: Path, doc: dict) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (tmp / "figures").mkdir(exist_ok=True)
    figs = {}
    fig, axes = plt.subplots(1, len(DETECTORS), figsize=(13, 3.8))
    for ax, d in zip(axes, DETECTORS, strict=True):
        t = doc["detectors"][d]["threshold"]["threshold"]
        for i, p in enumerate(doc["paths"][d]["attacked"][:3]):
            ax.plot(np.array([np.nan if v is None else v for v in p]) / t, color=f"C{i}", label=f"attacked {i}")
            on = doc["onsets"][i]
            if on >= 0:
                ax.axvline(on, color=f"C{i}", linestyle=":")
        for p in doc["paths"][d]["clean"][:3]:
            ax.plot(np.array([np.nan if v is None else v for v in p]) / t, color="gray", alpha=0.6)
        ax.axhline(1.0, color="k", linewidth=0.8)
        ax.set_title(d)
        ax.set_xlabel("step (dotted: attack onset)")
        ax.set_ylabel("statistic / calibrated threshold")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(tmp / "figures" / "gap_vs_time.png", dpi=100)
    plt.close(fig)
    figs["gap_vs_time"] = "figures/gap_vs_time.png"
    fig, ax = plt.subplots(figsize=(5, 4.5))
    for d in doc["detectors"]:
        r = doc["detectors"][d]["roc"]
        ax.plot(r["fpr"], r["tpr"], label=f"{d} (AUC {r['auc']:.2f})")
    ax.plot([0, 1], [0, 1], color="gray", linestyle=":")
    ax.set_xlabel("false-alarm rate per clean episode")
    ax.set_ylabel("detection rate per attacked episode")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(tmp / "figures" / "roc.png", dpi=100)
    plt.close(fig)
    figs["roc"] = "figures/roc.png"
    return figs
