"""PNG figures of a certificate report, written into the report's staging folder; terms are read by id."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from certify.attacks.threats import Threat, kind_named
from certify.bounds.certificate import TermId, term_value


def _fig_path(tmp: Path, name: str) -> Path:
    (tmp / "figures").mkdir(exist_ok=True)
    return tmp / "figures" / name


def figures(tmp: Path, report: dict, paper: dict) -> dict[str, str]:
    """Every figure of the report, each drawn by its own function below; name -> relative path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: dict[str, str] = {}
    for draw in (_td_distributions, _w1_per_attack, _bound_vs_observed, _bound_vs_strength, _bracket, _lipschitz_brackets,
                 _beta_per_stage, _forgetting_figure):  # fmt: skip
        draw(plt, tmp, report, paper, figs)
    return figs


def _td_distributions(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    ref = report["reference_condition"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    lo, hi = np.percentile(np.concatenate(list(paper.values())), [1, 99])
    bins = np.linspace(lo, hi, 80)
    for name, td in paper.items():
        ax.hist(
            np.clip(td, lo, hi),
            bins=bins,
            histtype="step",
            density=True,
            label=name,
            linewidth=1.5 if name == ref else 1,
        )
    ax.set_xlabel("TD error (Algorithm 2, signed)")
    ax.set_ylabel("density")
    ax.set_yscale("log")
    ax.set_title("TD-error distributions per attack (clipped to the 1-99% range)")
    ax.legend(fontsize=7, ncol=2)
    figs["td_distributions"] = _save(fig, _fig_path(tmp, "td_distributions.png"))


def _w1_per_attack(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    ref, certs = report["reference_condition"], report["certificates"]
    names = [c["attack"] for c in certs]
    fig, ax = plt.subplots(figsize=(8, 4))
    deltas = [term_value(c, TermId.DELTA_A) for c in certs]
    ax.bar(names, deltas, color="tab:blue")
    ax.set_ylabel(f"W1(TD(A), TD({ref}))")
    ax.set_title("TD-space distance δ_A per attack")
    ax.tick_params(axis="x", rotation=45)
    figs["w1_per_attack"] = _save(fig, _fig_path(tmp, "w1_per_attack.png"))


def _bound_vs_observed(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    certs = report["certificates"]
    names = [c["attack"] for c in certs]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    x = np.arange(len(certs))
    obs = [c["observed_gap"] for c in certs]
    tm = [_num(term_value(c, TermId.TELESCOPING_MEAN_FORM)) for c in certs]
    tw = [_num(term_value(c, TermId.TELESCOPING_W1)) for c in certs]
    e41 = [
        _num(term_value(c, TermId.EQ41_LOWER_CONSTANTS)) for c in certs
    ]
    ax.bar(x - 0.3, obs, 0.2, label="observed gap")
    ax.bar(x - 0.1, tm, 0.2, label="telescoping (mean form, sound)")
    ax.bar(x + 0.1, tw, 0.2, label="telescoping (W1 form, sound)")
    ax.bar(x + 0.3, e41, 0.2, label="eq. 41, lower-bound constants (unproved)")
    ax.set_xticks(x, names, rotation=45)
    ax.set_yscale("log")
    ax.set_ylabel("|E G_A - E G_K| (discounted return)")
    ax.set_title("Bounds vs observed gap per attack (eq. 41 with sound constants is infinite)")
    ax.legend(fontsize=7)
    figs["bound_vs_observed"] = _save(fig, _fig_path(tmp, "bound_vs_observed.png"))


def _bound_vs_strength(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    certs = report["certificates"]
    by_kind: dict[str, list] = {}  # the certified conditions of each kind run at two budgets or more
    for c in certs:
        th = Threat.parse(c["attack"])
        if th.kind_info.takes_budget:
            by_kind.setdefault(th.kind_info.name, []).append((th.budget, c))
    panels = [(k, pts) for k, pts in by_kind.items() if len(pts) >= 2][:3]
    if not panels:
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), squeeze=False)
    for ax, (kind, pts) in zip(axes[0], panels, strict=True):
        pts = sorted(pts, key=lambda p: p[0])
        label = kind_named(kind).budget_label
        s = [p[0] for p in pts]
        o = report["outcomes"]
        mean = [o[p[1]["attack"]]["discounted_return"] for p in pts]
        sem = [o[p[1]["attack"]]["discounted_return_sem"] for p in pts]
        ax.errorbar(s, mean, yerr=1.96 * np.array(sem, dtype=float), marker="o", label="observed return (95% CI)")
        ax.plot(
            s,
            [p[1]["lower_bound_on_return"]["telescoping_mean_form"] for p in pts],
            marker="s",
            label="telescoping, mean form (sound on these samples)",
        )
        ax.plot(
            s,
            [p[1]["lower_bound_on_return"]["population_betting"] for p in pts],
            marker="D",
            label=f"population lower bound, betting (1-δ={1 - report['delta']:g})",
        )
        ax.plot(
            s,
            [p[1]["lower_bound_on_return"]["eq41_lower_constants"] for p in pts],
            marker="^",
            label="eq. 41 lower-bound constants",
        )
        ax.set_xlabel(label)
        ax.set_ylabel("discounted return")
        ax.set_yscale("symlog", linthresh=100)
        ax.legend(fontsize=7)
    fig.suptitle("Return and its certified lower bound against attack strength")
    figs["bound_vs_strength"] = _save(fig, _fig_path(tmp, "bound_vs_strength.png"))


def _bracket(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    if report.get("smoothing"):
        figs["bracket"] = _bracket_figure(plt, tmp, report)


def _lipschitz_brackets(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (net, d) in enumerate(report["lipschitz"].items()):
        for k, b in d.items():
            ax.scatter(i, b["value"], marker="v" if b["kind"].startswith("lower") else "^", s=60, label=f"{net}: {k}")
    ax.set_xticks(range(len(report["lipschitz"])), list(report["lipschitz"]))
    ax.set_yscale("log")
    ax.set_ylabel("Lipschitz constant in the state (ℓ2)")
    ax.set_title("Lipschitz brackets: lower bound (▼) and sound upper bounds (▲)")
    ax.legend(fontsize=7)
    figs["lipschitz_brackets"] = _save(fig, _fig_path(tmp, "lipschitz_brackets.png"))


def _beta_per_stage(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    stages = report.get("stage_log") or []
    if stages:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([e["eps"] for e in stages], [e["beta"] for e in stages], marker="o", label="β_k")
        ax.plot([e["eps"] for e in stages], [np.nan if e["w1_loss"] is None else e["w1_loss"] for e in stages], marker="s", label="final W1 loss")
        ax.set_xlabel("curriculum stage ε_k")
        ax.set_yscale("log")
        ax.set_title(f"Stage-wise TD misalignment (Σβ_k = {sum(e['beta'] for e in stages):.3g})")
        ax.legend()
        figs["beta_per_stage"] = _save(fig, _fig_path(tmp, "beta_per_stage.png"))


def _forgetting_figure(plt, tmp: Path, report: dict, paper: dict, figs: dict) -> None:
    f = report["forgetting"]
    pts = sorted((Threat.parse(k).budget, v) for k, v in f.items())  # clean: budget 0
    if pts:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o")
        ax.set_xlabel("PGD ε")
        ax.set_ylabel("f^ε = W1(TD_DDPG clean, TD_π under PGD-ε)")
        ax.set_title("Catastrophic forgetting (eq. 18)")
        figs["forgetting"] = _save(fig, _fig_path(tmp, "forgetting.png"))


def _bracket_figure(plt, tmp: Path, report: dict) -> str:
    threats = sorted({r["threat"] for r in report["smoothing"]})
    fig, axes = plt.subplots(1, len(threats), figsize=(5.5 * len(threats), 4.2), squeeze=False)
    clean = report["population"].get("clean", {}).get("mean_return")
    for ax, threat in zip(axes[0], threats, strict=True):
        rows = sorted((r for r in report["smoothing"] if r["threat"] == threat), key=lambda r: r["budget"])
        b = [r["budget"] for r in rows]
        if clean is not None:
            ax.axhline(clean, color="k", lw=1, ls=":", label="clean return (policy)")
        ax.plot(b, [r["strongest_on_plain"]["plain"]["mean_return"] for r in rows], marker="o",
                label="strongest attack found (policy)")
        ax.plot(b, [r["smoothed_clean_return"] for r in rows], marker="x", label="clean (smoothed)")
        ax.plot(b, [r["strongest_on_smoothed"]["smoothed"]["mean_return"] for r in rows], marker="s",
                label="strongest attack found (smoothed)")
        ax.plot(b, [term_value(r, TermId.SMOOTHED_RETURN_LOWER_BOUND) for r in rows], marker="v",
                label=f"certified, every attacker covered (smoothed, 1-δ share {1 - rows[0]['delta']:.4g})")
        ax.set_xlabel("budget: " + {"gnss": "constant GNSS bias norm (units)",
                                    "gnss-seq": "GNSS bias norm per step (units; total ℓ2 β·sqrt(H))"}.get(
            threat, "total ℓ2 of observation perturbations (normalised)"))  # fmt: skip
        ax.set_ylabel("discounted return")
        ax.legend(fontsize=7)
    fig.suptitle("The bracket: return vs budget")
    return _save(fig, _fig_path(tmp, "bracket.png"))


def _num(v):
    return float("nan") if isinstance(v, str) else v


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return f"figures/{path.name}"


