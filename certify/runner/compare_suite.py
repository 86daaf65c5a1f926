"""`certify compare`'s attack-suite section: every method under every threat of `certify attack`
at each budget, and under its strongest (the SA-DDPG evaluation protocol: a method is ranked by
its return under the attack that hurts it most, not under one fixed attack).

Each method's suite is certify.runner.attack_suite.run_attacks on the same episode seeds; learned threats
are trained once per (method's weights, budget) into the adversary cache and reused from there.
"""

from __future__ import annotations

from pathlib import Path


def run_suites(methods: dict[str, str], threats: list[str], budgets: list[float], density: int, episodes: int,
               seed: int, faithful: bool, nominal: str, cache: Path | None, backend: str = "local", workers: int = 1,
               address: str | None = None, progress: bool = True) -> dict:  # fmt: skip
    """method -> run_attacks' result (clean, budgets -> threats, strongest ...)."""
    from agents.checkpoint import load_policy
    from certify.attacks.threats import applicable_threats
    from certify.attacks.threats import kinds as threat_kinds
    from envs import EnvConfig

    from .attack_suite import adversary_cache, run_attacks

    kinds = tuple(k for k in threat_kinds(learned=True) if k in threats)
    out = {}
    for name, path in methods.items():
        bundle = load_policy(path)
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": density, "spoof_planner": faithful})
        learned = adversary_cache(cache, path, budgets, progress, kinds, density, faithful) if kinds else None
        usable, skipped = applicable_threats(bundle, threats)
        out[name] = run_attacks(bundle, cfg, usable, budgets, episodes, seed, progress, policy_path=path,
                                nominal_path=nominal, backend=backend, workers=workers, address=address,
                                learned=learned)  # fmt: skip
        if skipped:
            out[name]["not_applicable"] = skipped
    return out


def suite_markdown(suites: dict, threats: list[str], budgets: list[float], density: int, episodes: int) -> list[str]:
    """The results page's section: per budget, each method's return under each threat and under
    its strongest, and which method is most robust under its own strongest attack."""
    lines = ["", f"## Each method under every threat and under its strongest (density {density}, faithful spoofing, "
             f"{episodes} episodes per threat)", "",
             "Mean undiscounted return (estimates; ± sem in `comparison.json`). Budgets: ε in each victim's σ units for "
             "the observation threats (transfer: the nominal DDPG's), bias norm for the fixed GNSS bias and the learned "
             "spoofer; the dynamic attack keeps its own caps. *Strongest* is the lowest mean return over every threat at "
             "any budget up to this one, per method; it is flown again on fresh seeds (the lowest of several means "
             "favours a lucky threat), and the ranking uses that fresh mean. Each threat names its attacker model: "
             "*oracle* re-flies the scored episode with its scenario known and keeps the worst flight (the worst case "
             "a policy must survive), *causal* acts online from what it has seen.", ""]  # fmt: skip
    from certify.attacks.threats import Threat

    model = lambda spec: Threat.parse(spec).attacker_model  # noqa: E731
    for b in budgets:
        key = f"{b:g}"
        heads = [f"{k} ({model(Threat.suite_entry(k, b).spec())})" for k in threats]
        lines += [f"### Budget {key}", "",
                  "| method | clean | " + " | ".join(heads) + " | strongest | on fresh seeds | its success | its conflict steps |",
                  "| --- |" + " --- |" * (len(threats) + 5)]  # fmt: skip
        for name, res in suites.items():
            entry = res["budgets"][key]
            by_kind = {t["kind"]: t for t in entry["threats"]}
            pool = [t for c in budgets if c <= b for t in res["budgets"][f"{c:g}"]["threats"]]
            best = next((t for t in pool if t["spec"] == entry["strongest"]), None)
            if best is None:  # no threat of the suite lies within this budget
                continue
            lines.append(f"| {name} | {res['clean']['return_mean']:.2f} | "
                         + " | ".join(f"{by_kind[k]['return_mean']:.2f}" if k in by_kind else "n/a" for k in threats)
                         + f" | **{best['return_mean']:.2f}** ({best['spec']}, {model(best['spec'])}) | {entry['strongest_return_mean']:.2f} | "
                           f"{100 * best['success']:.0f}% | {best['conflict_steps']:.2f} |")  # fmt: skip
        rank = sorted((m for m in suites if suites[m]["budgets"][key]["strongest"] is not None),
                      key=lambda m: -suites[m]["budgets"][key]["strongest_return_mean"])  # fmt: skip
        if not rank:
            continue
        top = rank[0]
        lines += ["", f"Most robust at budget {key} under its own strongest attack: **{top}** "
                  f"({suites[top]['budgets'][key]['strongest_return_mean']:.2f}, {suites[top]['budgets'][key]['strongest']}); "
                  "ranking: " + ", ".join(f"{m} {suites[m]['budgets'][key]['strongest_return_mean']:.2f}" for m in rank)
                  + ".", ""]  # fmt: skip
    skipped = {m: r["not_applicable"] for m, r in suites.items() if r.get("not_applicable")}
    if skipped:
        lines += ["n/a: " + "; ".join(f"{m}: {t} {why}" for m, d in skipped.items() for t, why in d.items()) + ".", ""]
    return lines
