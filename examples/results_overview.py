"""One overview of several `certify sweep` results over training seeds: per method and sweep, the
IQM of the return over seeds x tasks with its 95% stratified-bootstrap interval and the
probability of improvement over the reference, and per threat the IQM; the ranking under a chosen
threat with ties shown as ties (intervals that overlap the best one's). Reads each sweep's
`summary.json` (its `across_seeds` block); prints markdown.

    python examples/results_overview.py faithful=docs/seeds/faithful.summary.json \\
        searched=docs/seeds/varying.summary.json --threats clean,fixed:1,varying-search:1 --rank varying-search:1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _ci(x) -> str:
    return f"{x[0]:.1f} [{x[1]:.1f}, {x[2]:.1f}]"


def _load(spec: str, order: list[str] | None = None) -> tuple[str, dict]:
    """One sweep's aggregate; its methods in `order` first (the rest after, as stored)."""
    name, _, path = spec.partition("=")
    doc = json.loads(Path(path).read_text())
    agg = doc["across_seeds"]
    methods = agg["methods"]
    keys = [m for m in (order or []) if m in methods] + [m for m in methods if m not in (order or [])]
    return name, {**agg, "methods": {m: methods[m] for m in keys}, "groups": doc["groups"]}


FIELDS = (("success", "success %", 100.0), ("steps", "steps", 1.0), ("divergence", "divergence", 1.0),
          ("conflict_steps", "conflict steps", 1.0))  # fmt: skip


def episode_metrics(sweeps: list[tuple[str, dict]], spec: str) -> list[str]:
    """Per method under `threat@sweep`: each metric's mean over seeds and densities, and the range
    of the seeds' means (descriptive statistics of the episodes flown)."""
    threat, _, name = spec.partition("@")
    s = next((s for n, s in sweeps if not name or n == name), None)
    if s is None:
        return [f"(no sweep {name!r})"]
    out = [f"| method ({spec}) | " + " | ".join(f"{label} (seeds' range)" for _, label, _ in FIELDS) + " |",
           "| " + " | ".join(["---"] * (1 + len(FIELDS))) + " |"]  # fmt: skip
    for m in s["methods"]:
        cells = []
        for key, _, scale in FIELDS:
            per_seed = {}
            for g in s["groups"].values():
                base, _, seed = g["method"].partition("#")
                if base == m and g["threat"] == threat:
                    per_seed.setdefault(seed, []).append(g[key]["mean"] * scale)
            means = [sum(v) / len(v) for v in per_seed.values()]
            cells.append("—" if not means else f"{sum(means) / len(means):.1f} ({min(means):.1f}-{max(means):.1f})")
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    return out


SHORT = {"uses its observation": "uses it", "flies as well without its observation": "as well without",
         "flies better without its observation": "better without"}  # fmt: skip


def observation_use(path: str | None) -> dict[str, str]:
    """Per method, a short cell from `certify diagnose --json`'s rows: per density, each verdict
    (agents/observation_use.py) with its count of seeds, e.g. `N=1: uses it 5/5; N=4: better without 1/1`."""
    if not path:
        return {}
    rows = [r for one in path.split(",") for r in json.loads(Path(one).read_text())["rows"]]  # several: their rows together
    per: dict[str, dict[int, list[str]]] = {}
    for r in rows:
        per.setdefault(r["method"], {}).setdefault(int(r["density"]), []).append(SHORT.get(r["verdict"], r["verdict"]))
    return {m: "; ".join(f"N={n}: " + ", ".join(f"{v} {vs.count(v)}/{len(vs)}" for v in dict.fromkeys(vs))
                         for n, vs in sorted(d.items())) for m, d in per.items()}  # fmt: skip


def _use_cols(use: dict[str, str]) -> tuple[str, str]:
    return (" | uses its observation? (seeds)", " --- |") if use else ("", "")


def overview(sweeps: list[tuple[str, dict]], use: dict[str, str] | None = None) -> list[str]:
    use = use or {}
    methods = list(dict.fromkeys(m for _, s in sweeps for m in s["methods"]))
    head_use, sep_use = _use_cols(use)
    head = "| method | seeds | " + " | ".join(f"{n}: IQM [95% CI] | {n}: P(>ref)" for n, _ in sweeps) + head_use + " |"
    out = [head, "| " + " | ".join(["---"] * (2 + 2 * len(sweeps))) + " |" + sep_use]
    for m in methods:
        cells = []
        seeds = "—"
        for _, s in sweeps:
            e = s["methods"].get(m)
            if e is None:
                cells += ["—", "—"]
                continue
            seeds = str(len(e["seeds"]))
            poi = e.get("poi_over_reference")
            cells += [_ci(e["iqm"]), "(reference)" if poi is None else f"{poi[0]:.2f} [{poi[1]:.2f}, {poi[2]:.2f}]"]
        tail = f" | {use.get(m, 'not checked')}" if use else ""
        out.append(f"| {m} | {seeds} | " + " | ".join(cells) + tail + " |")
    return out


def _where(sweeps: list[tuple[str, dict]], spec: str) -> tuple[str, str, dict] | None:
    """(threat, sweep name, sweep) of `threat` or `threat@sweep`: the named sweep, or the first that has it."""
    threat, _, name = spec.partition("@")
    for n, s in sweeps:
        if (not name or n == name) and any(threat in e["iqm_by_threat"] for e in s["methods"].values()):
            return threat, n, s
    return None


def per_threat(sweeps: list[tuple[str, dict]], threats: list[str], use: dict[str, str] | None = None) -> list[str]:
    use = use or {}
    cols = [w for w in (_where(sweeps, t) for t in threats) if w is not None]
    methods = list(dict.fromkeys(m for _, s in sweeps for m in s["methods"]))
    head_use, sep_use = _use_cols(use)
    out = ["| method | " + " | ".join(f"{t} ({n})" for t, n, _ in cols) + head_use + " |",
           "| " + " | ".join(["---"] * (1 + len(cols))) + " |" + sep_use]  # fmt: skip
    for m in methods:
        row = []
        for t, _, s in cols:
            e = s["methods"].get(m)
            row.append(_ci(e["iqm_by_threat"][t]) if e and t in e["iqm_by_threat"] else "—")
        if use:
            row.append(use.get(m, "not checked"))
        out.append(f"| {m} | " + " | ".join(row) + " |")
    return out


def ranking(sweeps: list[tuple[str, dict]], spec: str) -> str:
    """Methods by IQM under `threat` (or `threat@sweep`), best first, each with its interval: the
    best, the methods tied with it (their interval overlaps the best one's), and the rest, of
    which those whose interval lies wholly below every other method's are marked apart."""
    found = _where(sweeps, spec)
    if found is None:
        return "(no sweep has it)"
    threat, _, s = found
    rows = [(m, e["iqm_by_threat"][threat]) for m, e in s["methods"].items() if threat in e["iqm_by_threat"]]
    rows.sort(key=lambda r: -r[1][0])
    b, rest = rows[0][1], rows[1:]
    tied = [r for r in rest if r[1][2] >= b[1]]
    below = [r for r in rest if r not in tied]
    apart = [r for r in below if all(r[1][2] < o[1][1] for o in rows if o is not r)]

    def show(r):
        return f"{r[0]} {r[1][0]:.1f}"

    text = f"best {show(rows[0])}; tied with it: {', '.join(map(show, tied)) or 'none'}"
    if below:
        text += f"; below its interval: {', '.join(show(r) + (' (apart: below every other)' if r in apart else '') for r in below)}"
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="+", help="name=path/to/summary.json")
    ap.add_argument("--threats", default="", help="threats (or threat@sweep) for the per-threat table, comma-separated")
    ap.add_argument("--rank", action="append", default=[], help="a threat (or threat@sweep) to rank the methods under (repeatable)")
    ap.add_argument("--metrics", action="append", default=[], help="threat@sweep: success, steps, divergence, conflicts (repeatable)")
    ap.add_argument("--observation-use", default=None, help="`certify diagnose --json` output (several: comma-separated): a column per method")
    ap.add_argument("--order", default="", help="methods in this order first, comma-separated")
    a = ap.parse_args()
    sweeps = [_load(s, [m for m in a.order.split(",") if m]) for s in a.sweeps]
    use = observation_use(a.observation_use)
    print("\n".join(overview(sweeps, use)))
    if a.threats:
        print()
        print("\n".join(per_threat(sweeps, a.threats.split(","), use)))
    for t in a.rank:
        print(f"\nRanking under {t} (IQM, best first): {ranking(sweeps, t)}")
    for t in a.metrics:
        print()
        print("\n".join(episode_metrics(sweeps, t)))


if __name__ == "__main__":
    main()
