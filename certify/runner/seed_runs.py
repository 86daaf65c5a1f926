"""Methods trained over several seeds: a `certify train --seeds` folder (seed_<s>/ runs) named as
one method expands into one sweep method per training seed, `NAME#<s>`; `across_seeds` then
aggregates a sweep's summary over those seeds with the multi-seed statistics of
certify.stats.multiseed (a score matrix per method: training seeds × tasks, a task being one
(threat, density) condition, an entry the seed's mean over its episodes)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from certify.stats.multiseed import iqm, mean, poi_ci, stratified_bootstrap_ci

SEED_DIR = re.compile(r"^seed_(\d{1,9})$")


def seed_folders(path: str | Path) -> dict[int, Path]:
    """{seed: run folder} of a multi-seed training folder; {} when `path` is one policy."""
    p = Path(path)
    if not p.is_dir() or (p / "policy.safetensors").is_file():
        return {}
    out = {}
    for child in p.iterdir():
        m = SEED_DIR.match(child.name)
        if m and (child / "policy.safetensors").is_file() and not child.is_symlink():
            out[int(m.group(1))] = child
    return dict(sorted(out.items()))


def expand_seed_folders(methods: dict[str, str]) -> dict[str, str]:
    """name -> path, where a multi-seed folder becomes NAME#<s> -> its seed_<s> run."""
    out: dict[str, str] = {}
    for name, path in methods.items():
        seeds = seed_folders(path)
        if seeds:
            out.update({f"{name}#{s}": str(p) for s, p in seeds.items()})
        else:
            out[name] = path
    return out


def split_method(name: str) -> tuple[str, int | None]:
    """('DDPG', 3) of 'DDPG#3'; (name, None) of a single-seed method."""
    base, sep, seed = name.rpartition("#")
    return (base, int(seed)) if sep and seed.isdigit() else (name, None)


def score_matrices(groups: dict, metric: str = "reward") -> tuple[dict[str, np.ndarray], list[tuple[str, int]], dict]:
    """Per base method with at least two training seeds: its (seeds, tasks) matrix of `metric`
    means, over the tasks every seed of every such method has; and the seeds of each method."""
    per: dict[str, dict[int, dict[tuple[str, int], float]]] = {}
    for g in groups.values():
        base, seed = split_method(g["method"])
        if seed is None:
            continue
        per.setdefault(base, {}).setdefault(seed, {})[(g["threat"], g["density"])] = g[metric]["mean"]
    per = {m: s for m, s in per.items() if len(s) >= 2}
    if not per:
        return {}, [], {}
    tasks = sorted(set.intersection(*(set(t) for s in per.values() for t in s.values())))
    mats = {m: np.array([[s[seed][t] for t in tasks] for seed in sorted(s)]) for m, s in per.items()}
    return mats, tasks, {m: sorted(s) for m, s in per.items()}


def across_seeds(groups: dict, reference: str | None = None, reps: int = 2_000, seed: int = 0) -> dict:
    """The multi-seed aggregate of a sweep summary's groups: per method IQM and mean of the
    return with 95% stratified-bootstrap intervals, the IQM per threat, and the probability of
    improvement over `reference` (default: DDPG if present, else the first method)."""
    mats, tasks, seeds = score_matrices(groups, "reward")
    if not mats:
        return {}
    succ, _, _ = score_matrices(groups, "success")
    ref = reference if reference in mats else ("DDPG" if "DDPG" in mats else next(iter(mats)))
    threats = sorted({t for t, _ in tasks})
    out = {"tasks": [list(t) for t in tasks], "reference": ref, "reps": reps, "confidence": 0.95,
           "guarantee": "estimate: percentile stratified bootstrap over training seeds (Agarwal et al. 2021)",
           "methods": {}}  # fmt: skip
    for m, s in mats.items():
        point, lo, hi = stratified_bootstrap_ci(s, iqm, reps, seed=seed)
        mp, mlo, mhi = stratified_bootstrap_ci(s, mean, reps, seed=seed)
        per_threat = {}
        for t in threats:
            cols = [i for i, (tt, _) in enumerate(tasks) if tt == t]
            per_threat[t] = list(stratified_bootstrap_ci(s[:, cols], iqm, reps, seed=seed))
        row = {"seeds": seeds[m], "iqm": [point, lo, hi], "mean": [mp, mlo, mhi], "iqm_by_threat": per_threat,
               "seed_means": s.mean(axis=1).tolist(), "success_mean": float(succ[m].mean())}  # fmt: skip
        if m != ref:
            row["poi_over_reference"] = list(poi_ci(s, mats[ref], reps, seed=seed))
        out["methods"][m] = row
    return out


def _seed_diagnostics(methods: dict[str, str]) -> dict[str, list[str]]:
    """Per base method, the action-spread verdict of each training seed: its train_summary.json's,
    or for a curriculum stage's checkpoint (no summary) the diagnostics its sidecar's stage log
    recorded at that stage."""
    out: dict[str, list[str]] = {}
    for name, path in methods.items():
        base, seed = split_method(name)
        if seed is None:
            continue
        out.setdefault(base, []).append(_verdict(Path(path)))
    return out


def _verdict(folder: Path) -> str:
    import json

    try:
        doc = json.loads((folder / "train_summary.json").read_text())
        return (doc.get("action_diagnostics") or {}).get("verdict") or "not recorded"
    except (OSError, ValueError):
        pass
    try:
        log = json.loads((folder / "policy.json").read_text()).get("stage_log")
        last = log[-1] if isinstance(log, list) and log and isinstance(log[-1], dict) else {}
        verdict = (last.get("policy") or {}).get("verdict")
        return f"{verdict} (stage {last.get('stage')})" if isinstance(verdict, str) else "not recorded"
    except (OSError, ValueError, AttributeError):
        return "not recorded"


def seeds_markdown(agg: dict, groups: dict, methods: dict[str, str], args, merged: dict | None = None) -> str:
    """The multi-seed results page of a sweep (`certify sweep --results`); `merged`: method -> the
    text of its actions cell, for methods folded in from an earlier summary (`--merge`)."""
    import shlex
    import time

    argv = list(getattr(args, "argv", None) or [])
    cmd = " ".join(shlex.quote(a) for a in argv) if argv[:1] == ["sweep"] else "sweep"
    lines = ["# Results over training seeds", "",
             f"`certify {cmd}`, {time.strftime('%Y-%m-%d')}. Every number comes from the sweep's `summary.json`.", ""]
    if not agg:
        return "\n".join(lines + ["No method was given with at least two training seeds.", ""])
    tasks = ", ".join(f"{t} N={n}" for t, n in agg["tasks"])
    lines += [f"Tasks (threat, density): {tasks}; an entry of a method's score matrix is one training seed's mean "
              "undiscounted return over its episodes of one task. IQM: interquartile mean over seeds x tasks; "
              f"intervals: 95% percentile stratified bootstrap ({agg['reps']} resamples; estimates, approximate "
              f"coverage: with 5 seeds they under-cover); P(>{agg['reference']}): probability that a seed of the "
              f"method beats a seed of {agg['reference']} on a task, averaged over tasks (Agarwal et al. 2021).", "",
              f"| method | seeds | IQM return [95% CI] | mean return [95% CI] | P(>{agg['reference']}) [95% CI] | "
              "success | per-seed mean return | actions (per seed) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    verdicts = {**{m: [text] for m, text in (merged or {}).items()}, **_seed_diagnostics(methods)}

    def ci(v):
        return f"{v[0]:.2f} [{v[1]:.2f}, {v[2]:.2f}]"

    for m, row in agg["methods"].items():
        poi = ci(row["poi_over_reference"]) if "poi_over_reference" in row else "(reference)"
        lines.append(f"| {m} | {len(row['seeds'])} | {ci(row['iqm'])} | {ci(row['mean'])} | {poi} | "
                     f"{100 * row['success_mean']:.0f}% | {', '.join(f'{x:.1f}' for x in row['seed_means'])} | "
                     f"{', '.join(verdicts.get(m, []))} |")  # fmt: skip
    threats = sorted({t for t, _ in agg["tasks"]})
    lines += ["", "## IQM return per threat [95% CI]", "", "| method | " + " | ".join(threats) + " |",
              "| --- |" + " --- |" * len(threats)]  # fmt: skip
    for m, row in agg["methods"].items():
        lines.append(f"| {m} | " + " | ".join(ci(row["iqm_by_threat"][t]) for t in threats) + " |")
    succ, tasks, _ = score_matrices(groups, "success")
    conf, _, _ = score_matrices(groups, "conflict_steps")
    lines += ["", "## Mission success and conflict steps per threat (mean over seeds and densities; range of the "
              "seeds' means)", "", "| method | " + " | ".join(f"{t} success | {t} conflict steps" for t in threats) + " |",
              "| --- |" + " --- | --- |" * len(threats)]  # fmt: skip
    for m in agg["methods"]:
        cells = []
        for t in threats:
            cols = [i for i, (tt, _) in enumerate(tasks) if tt == t]
            sm, cm = succ[m][:, cols].mean(axis=1), conf[m][:, cols].mean(axis=1)
            cells += [f"{100 * sm.mean():.0f}% ({100 * sm.min():.0f}-{100 * sm.max():.0f})",
                      f"{cm.mean():.2f} ({cm.min():.2f}-{cm.max():.2f})"]  # fmt: skip
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
