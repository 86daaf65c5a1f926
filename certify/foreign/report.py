"""`certify report --policy MODEL.zip --env ENV_ID`: the report sections that carry over to a
foreign policy, each number with its guarantee.

1. the model and env (what was read, how: sb3_zip);
2. clean return and action spread (does the policy use its observation?);
3. the attack suite (certify.foreign.attacks) per budget, and the strongest;
4. population bounds (statistical: one-sided betting bounds, Waudby-Smith & Ramdas 2023, each
   at δ/(2k) over the k conditions, so every bound holds together with probability >= 1 - δ/2)
   on the expected return clean and under every attack row, with the return support
   H·[r_lo, r_hi] from the env's known per-step reward range or --reward-range;
5. the policy-smoothing certificate (Kumar et al. 2022; certify.smoothing.bounds): a lower bound on
   the smoothed policy's expected return against EVERY attacker with total ℓ2 <= B over the
   episode (σ units), from clean smoothed episodes, at δ/2;
6. Lipschitz brackets of actor and critic (certify.foreign.lipschitz_brackets).
Not carried over, and refused where asked: the GNSS threats, `certify verify`, Theorem 2's
curriculum terms and δ_A (they need this toolkit's env); the monitor is `certify monitor --env`.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from certify.smoothing.bounds import smoothed_return_lower_bound
from certify.stats.bounded_means import betting_lower_bound, betting_upper_bound
from common.shown_text import md_escape

from . import attacks
from .gym_env import fly, horizon, reward_range
from .sb3_zip import ForeignPolicy

DEFAULTS = {"episodes": 64, "budgets": [0.1, 0.2], "smoothing_sigma": 0.2, "smoothing_budgets": [0.05, 0.1, 0.2],
            "smoothing_episodes": 500}  # fmt: skip


def population(returns: np.ndarray, lo: float, hi: float, delta: float) -> dict:
    """[lower, upper] on E G from iid episode returns in [lo, hi], each side at delta/2."""
    scale = hi - lo
    return {"lower": betting_lower_bound(returns, lo, delta / 2, scale),
            "upper": betting_upper_bound(returns, hi, delta / 2, scale), "n": int(returns.size)}  # fmt: skip


def return_support(horizon: int, lo: float, hi: float) -> tuple[float, float]:
    """The support of an episode's return from per-step rewards in [lo, hi]: an episode has 1..H
    steps, so [H·min(lo, 0), H·max(hi, 0)] (not H·[lo, hi], which a positive lo breaks when an
    episode can end early)."""
    return horizon * min(lo, 0.0), horizon * max(hi, 0.0)


class SupportError(ValueError):
    """Returns outside the support the per-step reward range implies (one line)."""


def _check_steps(rows, lo: float, hi: float, given: bool) -> None:
    """Every step's reward inside the per-step range the bounds rest on (a range that only the
    episode returns respect is still false: a certificate must not stand on it)."""
    src = "--reward-range" if given else "the known reward range"
    for name, (r_min, r_max) in rows:
        if r_min < lo or r_max > hi:
            bad = r_min if r_min < lo else r_max
            raise SupportError(f"{src} [{lo:.4g}, {hi:.4g}] is contradicted: a {name} step paid {bad:.4g}; no bound is "
                               "computed on it")  # fmt: skip


def _check_support(rows, G: tuple[float, float], given: bool) -> None:
    for name, x in rows:
        if x.size and (x.min() < G[0] or x.max() > G[1]):
            bad = x.min() if x.min() < G[0] else x.max()
            src = "--reward-range" if given else "the known reward range"
            raise SupportError(f"{src} is contradicted: a {name} episode returned {bad:.4g}, outside the return "
                               f"support [{G[0]:.4g}, {G[1]:.4g}] it implies; no bound is computed on it")  # fmt: skip


def smoothed_fly(policy: ForeignPolicy, spec: str, sigma: float, episodes: int, seed: int):
    """Clean episodes of the smoothed policy: each step's observation gets N(0, (σ·σ_norm)²) noise."""
    rng = np.random.default_rng([seed, 0x5307])
    std = policy.normalizer.std.double().numpy()
    return fly(policy, spec, episodes, seed, act=lambda o: policy.act(o + sigma * std * rng.standard_normal(o.shape)))


def build(policy: ForeignPolicy, spec: str, args, progress: bool = True) -> dict:
    from agents.action_spread import action_spread, verdict

    from .lipschitz_brackets import brackets

    t0 = time.perf_counter()
    H = horizon(spec)
    rr = reward_range(spec, args.reward_range)
    threats = attacks.chosen(args.threats, policy, ("random", "mad") + (("critic",) if policy.critic else ("sarsa",)))
    budgets = args.threat_budgets or DEFAULTS["budgets"]
    episodes = args.episodes or DEFAULTS["episodes"]
    jobs = getattr(args, "jobs", None) or min(2, os.cpu_count() or 1)  # a report uses the machine's two cores
    res = attacks.run(policy, spec, threats, budgets, episodes, args.seed, progress, jobs=jobs, source=attacks.model_source(args))
    clean = res.pop("_clean")  # the attack suite's clean episodes (the same seeds)
    box = (policy.high - policy.low) / 2.0
    unit = (clean.actions - (policy.high + policy.low) / 2.0) / box
    spread = action_spread(unit)
    doc = {"policy": str(args.policy), "env": spec, "model": policy.meta, "horizon": H, "seed": args.seed,
           "episodes": episodes, "delta": args.delta, "budgets_units": _units(policy),
           "clean": res["clean"], "action_spread": {**spread, "verdict": verdict(spread)}, "attacks": res}  # fmt: skip
    if rr is None:
        doc["population"] = doc["smoothing"] = {"skipped": f"no per-step reward range is known for {spec}: give "
                                                           "--reward-range LO,HI (a sound bound on every step's reward)"}  # fmt: skip
    else:
        lo, hi, why = rr
        G = return_support(H, lo, hi)
        rows = [("clean", clean.returns)] + [(r["spec"], r["_returns"]) for e in res["budgets"].values() for r in e["threats"]]
        _check_steps([("clean", clean.step_reward)] + [(r["spec"], (r["step_reward_min"], r["step_reward_max"]))
                      for e in res["budgets"].values() for r in e["threats"]], lo, hi, args.reward_range is not None)  # fmt: skip
        _check_support(rows, G, args.reward_range is not None)
        k = len(rows)
        doc["population"] = {"support": list(G), "reward_range": [lo, hi], "why": why,
                             "guarantee": f"statistical: one-sided betting bounds (Waudby-Smith & Ramdas 2023) at δ/(2k) each, k = {k} conditions, so all hold together w.p. >= 1 - δ/2",  # noqa: E501
                             "rows": [{"condition": name, **population(x, *G, args.delta / 2 / k)} for name, x in rows]}  # fmt: skip
        sigma = DEFAULTS["smoothing_sigma"]
        n_s = args.smoothing_episodes or DEFAULTS["smoothing_episodes"]
        smoothed = smoothed_fly(policy, spec, sigma, n_s, args.seed + 1_000_000)
        g = smoothed.returns
        _check_steps([("smoothed clean", smoothed.step_reward)], lo, hi, args.reward_range is not None)
        _check_support([("smoothed clean", g)], G, args.reward_range is not None)
        doc["smoothing"] = {"sigma": sigma, "episodes": n_s, "clean_smoothed_return": float(g.mean()),
                            "guarantee": "statistical: DKW (Massart) band on the clean smoothed survival function at δ/2, "
                                         "then Kumar et al.'s adaptive Neyman-Pearson shift: holds for every attacker with "
                                         "the total ℓ2 budget B over the episode",  # fmt: skip
                            "rows": [{"total_l2_budget": B, "lower_bound": smoothed_return_lower_bound(g, *G, B / sigma, args.delta / 2)}
                                     for B in DEFAULTS["smoothing_budgets"]]}  # fmt: skip
    for e in res["budgets"].values():
        for r in e["threats"]:
            r.pop("_returns", None)
    visited = np.asarray(clean.visited, dtype=np.float64)
    doc["lipschitz"] = brackets(policy, visited, lipsdp=not args.no_lipsdp)
    doc["wall_s"] = time.perf_counter() - t0
    return doc


def _units(policy: ForeignPolicy) -> str:
    return ("ε in VecNormalize σ units (the ball is ε·sqrt(var + eps) per coordinate)" if policy.meta.get("vecnormalize")
            else "ε in raw observation units (no VecNormalize given)")  # fmt: skip


def _f(x, fmt=".2f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def markdown(doc: dict) -> str:
    m = doc["model"]
    c = doc["clean"]
    lines = [f"# Certification report: {md_escape(Path(doc['policy']).name)} on {md_escape(doc['env'])}", "",
             f"- Model: {m['algorithm']} (SB3 {md_escape(m['sb3_version'] or '?')}), {m['obs_dim']} observations, {m['act_dim']} actions, "
             f"activation {m['activation']}; read without unpickling (sha256 {m['sha256'][:12]}); VecNormalize: {'yes' if m['vecnormalize'] else 'no'}.",  # noqa: E501
             f"- Budgets: {doc['budgets_units']}. Horizon {doc['horizon']} steps, {doc['episodes']} episodes per condition, "
             f"seeds {doc['seed']}..{doc['seed'] + doc['episodes'] - 1}, δ = {doc['delta']:g}.",
             f"- Clean return {c['return_mean']:.2f} ± {_f(c['return_sem'])} (sem); action spread: "
             f"**{doc['action_spread']['verdict']}** (5-95% range / box {', '.join(f'{v:.2f}' for v in doc['action_spread']['range_frac'])}).",  # noqa: E501
             "", "## Attacks (estimates: the return each attack run achieved)", "",
             "| budget | threat | return (mean ± sem) | train s | wall s |", "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for b, e in doc["attacks"]["budgets"].items():
        for r in e["threats"]:
            mark = " **(strongest here)**" if r["spec"] == e["strongest_at_budget"] else ""
            lines.append(f"| {b} | {r['kind']}{mark} | {r['return_mean']:.2f} ± {_f(r['return_sem'])} | {r['train_s']:.0f} | {r['wall_s']:.0f} |")
    lines += ["", "Strongest within each budget (any attack at a budget <= B): " + "; ".join(
        f"{b}: {e['strongest']} ({e['strongest_return_mean']:.2f})" for b, e in doc["attacks"]["budgets"].items()) + ".",
        "", "![return against budget](figures/return_vs_budget.png)", ""]  # fmt: skip
    p = doc["population"]
    lines += ["## Population bounds on the expected return", ""]
    if "skipped" in p:
        lines += [f"Not computed: {p['skipped']}.", ""]
    else:
        lines += [f"Return support [{p['support'][0]:.2f}, {p['support'][1]:.2f}] = horizon x the per-step reward range widened to 0 "
                  f"[{p['reward_range'][0]:.4f}, {p['reward_range'][1]:.4f}] ({p['why']}). Guarantee: {p['guarantee']}.", "",
                  "| condition | lower | upper | n |", "| --- | --- | --- | --- |"]  # fmt: skip
        lines += [f"| {r['condition']} | {r['lower']:.2f} | {r['upper']:.2f} | {r['n']} |" for r in p["rows"]]
        lines.append("")
    s = doc["smoothing"]
    lines += ["## Policy-smoothing certificate", ""]
    if "skipped" in s:
        lines += [f"Not computed: {s['skipped']}.", ""]
    else:
        lines += [f"Smoothed policy: N(0, ({s['sigma']:g}σ)²) noise on every observation; clean smoothed return "
                  f"{s['clean_smoothed_return']:.2f} over {s['episodes']} episodes. Guarantee: {s['guarantee']}.", "",
                  "| total ℓ2 budget B (σ units, whole episode) | lower bound on the smoothed policy's expected return |",
                  "| --- | --- |"]  # fmt: skip
        lines += [f"| {r['total_l2_budget']:g} | {r['lower_bound']:.2f} |" for r in s["rows"]]
        lines.append("")
    lines += ["## Lipschitz constants (ℓ2, raw observation)", "", "| network | lower (estimate) | product of norms (sound) | LipSDP (sound) |",
              "| --- | --- | --- | --- |"]  # fmt: skip
    for name in ("actor", "critic"):
        e = doc["lipschitz"].get(name)
        if e is None:
            lines.append(f"| {name} | no Q-function in a {m['algorithm']} model | | |")
            continue
        up = e.get("no_upper_bound")
        lines.append(f"| {name} | {e['lower']['value']:.3f} | {up or _f(e.get('product', {}).get('value'), '.3f')} | "
                     f"{up or _f(e.get('lipsdp', {}).get('value'), '.3f')} |")  # fmt: skip
    lines += ["", "Not carried over to a foreign policy: the GNSS threats, `certify verify`, Theorem 2's curriculum terms, "
              "and the TD-gap statistics (δ_A); the TD-gap monitor: `certify monitor --env`.", "", f"Wall time {doc['wall_s']:.0f} s."]  # fmt: skip
    return "\n".join(lines) + "\n"


def write(tmp: Path, doc: dict) -> None:
    from certify.runner.attack_suite import figure as _figure

    doc["figures"] = {"return_vs_budget": _figure(tmp, {**doc["attacks"], "threats": sorted({r["kind"] for e in doc["attacks"]["budgets"].values() for r in e["threats"]})},
                                                  "budget ε (ℓ∞ ball, σ units)")}  # fmt: skip
    (tmp / "report.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    (tmp / "report.md").write_text(markdown(doc))
