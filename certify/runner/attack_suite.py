"""The attack suite: every threat of the suite at each budget against a policy, and the strongest.

Metrics per threat (over `--episodes` episodes, seeds seed..seed+N-1, the same for every threat):
mean undiscounted return ± sem, mission success, conflict steps, minimum true clearance. At each
budget B: `strongest_at_budget`, the threat run at B with the lowest mean return (and the one with
the most conflict steps); `strongest`, the lowest over every threat run at any budget b <= B (an
attacker allowed B may use any smaller ball), so it is monotone in B by construction, while a
single attack need not be (they are myopic: each step's worst case, not the episode's). Observation budgets are ε in the victim's σ units; the fixed GNSS bias has
norm β = budget (units), as does the learned spoofer's bias (under the dynamic attack's rate and
acceleration caps); the dynamic attack keeps its own caps at every budget.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from certify.user_input import UserError

CACHE_KIND = "adversaries"


def adversary_cache(folder: Path, policy: str, budgets: list[float], progress: bool,
                    kinds: tuple[str, ...] = ("sarsa",), density: int = 4,
                    faithful: bool = True) -> dict[str, dict[float, dict]]:  # fmt: skip
    """The learned attacks (sarsa: Robust Sarsa's Q^π; adversary: the learned optimal adversary;
    spoofer: the learned GNSS spoofer; each trained at `density` in the given spoofing mode, the
    suite's, on rows seeded from agents.learned_cache.TRAIN_SEED, never an evaluation seed) per budget,
    trained once per (policy weights, budget, config) into `folder` (a certify output of kind
    "adversaries": never a user's folder) and reused from there. A spoofer at budget 0 is no
    spoofer (nothing to train). Returns kind -> budget -> {"path", "reused", "train_s"}."""
    from common.atomic_io import atomic_write_json
    from common.outputs import OUTPUT_MARKER, OutputError, check_output_dir

    try:
        check_output_dir(folder, CACHE_KIND, inputs=[policy], flag="--adversary-cache")
    except OutputError as e:
        raise UserError(str(e)) from None
    from agents.checkpoint import load_policy
    from certify.attacks.threats import kind_named
    from certify.attacks.threats import kinds as learned_kinds

    victim = load_policy(policy)
    out: dict[str, dict[float, dict]] = {}
    for name in kinds:
        kind = kind_named(name)
        out[name] = {}
        for b in budgets:
            if not kind.trains_at(b):
                continue
            t0 = time.perf_counter()
            before = {p.name for p in folder.glob("*")} if folder.is_dir() else set()
            side = kind.train_cached(policy, b, folder, density, faithful, progress)
            try:  # a cached model is checked whole here, before any job uses it
                kind.load_learned(side, victim)
            except ValueError as e:
                raise UserError(f"--adversary-cache: {e}; delete that file to train it again") from None
            out[name][b] = {"path": str(side), "reused": side.name in before, "train_s": time.perf_counter() - t0}
            prefixes = tuple(kind_named(k).cache_prefix for k in learned_kinds(learned=True))  # every kind's files
            names = sorted(p.name for p in folder.glob("*") if p.name.startswith(prefixes))
            atomic_write_json(folder / OUTPUT_MARKER, {"format": "certify-rl/output", "kind": CACHE_KIND,
                                                       "files": names})  # fmt: skip
    return out


def cache_folder(given: str | None, out: str | Path) -> Path:
    """--adversary-cache, by default certify-adversaries/ beside --out; never inside --out nor
    holding it (the output's swap would take the cache along)."""
    cache = Path(given) if given else Path(out).resolve().parent / "certify-adversaries"
    c, o = cache.resolve(), Path(out).resolve()
    if c == o or c.is_relative_to(o) or o.is_relative_to(c):
        raise UserError(f"--adversary-cache {cache} must lie outside --out {out} (and not contain it)")
    return cache


def chosen_threats(given: list[str] | None, default: tuple[str, ...], need_one: bool = False) -> list[str]:
    """--threats as the command runs it: `default` when not given, none for 'none' (refused where
    the command has nothing to do without a threat: `need_one`); unknown names refused with one line."""
    from certify.attacks.threats import Threat, kinds

    attacks = kinds(attack=True)
    threats = list(default if given is None else [] if given == ["none"] else given)
    if need_one and not threats:
        raise UserError(f"--threats none leaves no attack to run; choose from {', '.join(attacks)}")
    unknown = [t for t in threats if t.partition(":")[0] not in attacks]
    if unknown:
        raise UserError(f"unknown threat(s) {', '.join(unknown)}; choose from {', '.join(attacks)} "
                        "(a searched one may name its caps: varying-search:rate=1.2:acc=0.85)")  # fmt: skip
    out = []
    for t in threats:  # caps checked (and spelled one way) before any work
        try:
            th = Threat.suite_entry(t, 1.0)
        except ValueError as e:
            raise UserError(f"--threats: {e}") from None
        out.append(th.kind + th.caps())
    if len(set(out)) != len(out):
        raise UserError(f"--threats names a threat twice: {', '.join(threats)}")
    return out


def _metrics(m) -> dict:
    from envs.rollout import spread

    return {"return_mean": float(m.reward.mean()), "return_sem": spread(m.reward)["sem"],
            "success": float(m.success.mean()), "conflict_steps": float(m.conflict_steps.mean()),
            "min_clearance_true": float(m.min_clearance_true.mean())}  # fmt: skip


FRESH_SEED_OFFSET = 8_000_009  # the strongest threats' re-evaluation: seeds no selection flew


def run_attacks(bundle, env_cfg, threats: list[str], budgets: list[float], episodes: int, seed: int,
                progress: bool = True, policy_path: str = "", nominal_path: str = "", backend: str = "local",
                workers: int = 1, address: str | None = None, learned: dict | None = None,
                fresh: bool = True) -> dict:  # fmt: skip
    """Every (budget, threat) is one job of the sweep runner (certify.runner.sweep), all on the same
    episode seeds; then the strongest per budget and its monotone envelope. The strongest is the
    minimum of several means on the same episodes, which favours a lucky threat (a winner's
    curse): with `fresh`, each budget's strongest threat is flown again on `episodes` fresh seeds
    (seed + FRESH_SEED_OFFSET, ...), and that is its `strongest_return_mean` (the selection's own
    mean stays as `strongest_selection_return_mean`)."""
    from agents.learned_cache import read_sidecar
    from certify.attacks.threats import Threat

    from .sweep import EvalJob, MemoryStore, cached_policy, metrics_from, run_sweep

    specs = [(b, kind, Threat.suite_entry(kind, b)) for b in budgets for kind in threats]

    needs_nominal = any(th.needs_nominal for _, _, th in specs)
    nominal_weights = cached_policy(nominal_path)[0].meta["weights_sha256"] if needs_nominal else ""

    # one receiver for every condition: the run's env's (None when it is the policy's own)
    receiver = None if env_cfg.receiver_sigma == bundle.env_config.receiver_sigma else env_cfg.receiver_sigma

    def job(threat: str, first_seed: int = seed) -> EvalJob:
        th = Threat.parse(threat)
        extra = nominal_path if th.needs_nominal else (learned or {}).get(th.kind, {}).get(th.budget, {}).get(
            "path", "")  # fmt: skip
        if th.needs_nominal:
            extra_weights = nominal_weights
        else:  # a learned model: named by its weights' digest, as the policy is (EvalJob.key)
            extra_weights = str(read_sidecar(Path(extra)).get("weights_sha256", "")) if extra else ""
        return EvalJob(policy_path, str(bundle.meta.get("algorithm")), threat, env_cfg.num_obstacles, first_seed, 0, episodes,
                       env_cfg.spoof_planner, extra, bundle.meta["weights_sha256"], extra_weights, receiver)  # fmt: skip

    jobs = [job("clean")] + [job(th.spec()) for _, _, th in specs]
    store = MemoryStore()
    raw = run_sweep(jobs, store, backend=backend, workers=workers, address=address, progress=progress,
                    desc="certify attack")  # fmt: skip
    out = {"clean": _metrics(metrics_from(raw[0])), "budgets": {}}
    rows_at: dict[float, list] = {}
    for (b, kind, th), j, r in zip(specs, jobs[1:], raw[1:], strict=True):
        rows_at.setdefault(b, []).append({"spec": th.spec(), "kind": kind, "budget": b, **_metrics(metrics_from(r)),
                                          "wall_s": store.seconds[j.key()]})  # fmt: skip
    for b in budgets:
        rows = rows_at[b]
        within = [r for r in rows if Threat.parse(r["spec"]).counts_within(b)] or rows
        here = min(within, key=lambda r: r["return_mean"])
        most = max(rows, key=lambda r: r["conflict_steps"])
        out["budgets"][f"{b:g}"] = {"threats": rows, "strongest_at_budget": here["spec"], "most_conflicts": most["spec"]}
    for b in budgets:  # the envelope: any threat within budget b (Threat.counts_within), run at a budget <= b
        pool = [r for c in budgets if c <= b for r in out["budgets"][f"{c:g}"]["threats"]
                if Threat.parse(r["spec"]).counts_within(b)]  # fmt: skip
        if not pool:  # only threats beyond this budget ran (the dynamic attack alone)
            out["budgets"][f"{b:g}"]["strongest"] = None
            out["budgets"][f"{b:g}"]["strongest_return_mean"] = None
            continue
        best = min(pool, key=lambda r: r["return_mean"])
        out["budgets"][f"{b:g}"]["strongest"] = best["spec"]
        out["budgets"][f"{b:g}"]["strongest_return_mean"] = best["return_mean"]
        out["budgets"][f"{b:g}"]["strongest_selection_return_mean"] = best["return_mean"]
    chosen = sorted({e["strongest"] for e in out["budgets"].values() if e["strongest"] is not None})
    if fresh and chosen:
        first = seed + FRESH_SEED_OFFSET
        fjobs = [job(spec, first) for spec in chosen]
        again = dict(zip(chosen, run_sweep(fjobs, store, backend=backend, workers=workers, address=address,
                                           progress=progress, desc="certify attack (fresh seeds)"), strict=True))  # fmt: skip
        out["fresh_seeds"] = [first, first + episodes - 1]
        for e in out["budgets"].values():
            if e["strongest"] is not None:
                m = _metrics(metrics_from(again[e["strongest"]]))
                e["strongest_return_mean"], e["strongest_return_sem"] = m["return_mean"], m["return_sem"]
    return out


def figure(tmp: Path, doc: dict, xlabel: str = "budget (ε in σ units; fixed: bias norm; dynamic: its own caps)") -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (tmp / "figures").mkdir(exist_ok=True)
    budgets = sorted(doc["budgets"], key=float)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for kind in doc["threats"]:
        ys = [next(r["return_mean"] for r in doc["budgets"][b]["threats"] if r["kind"] == kind) for b in budgets]
        es = [next(r["return_sem"] for r in doc["budgets"][b]["threats"] if r["kind"] == kind) for b in budgets]
        ax.errorbar([float(b) for b in budgets], ys, yerr=1.96 * np.array(es, dtype=float), marker="o", label=kind, capsize=2)
    ax.plot([float(b) for b in budgets], [np.nan if doc["budgets"][b]["strongest_return_mean"] is None else
                                           doc["budgets"][b]["strongest_return_mean"] for b in budgets], color="k",
            linewidth=2.5, alpha=0.4, label="strongest within the budget")  # fmt: skip
    ax.axhline(doc["clean"]["return_mean"], color="k", linestyle=":", label="clean")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean episode return (95% CI)")
    ax.set_title("Return under each threat against budget")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(tmp / "figures" / "return_vs_budget.png", dpi=100)
    plt.close(fig)
    return "figures/return_vs_budget.png"
