"""Print the encounter-coverage table of one or more `certify verify` runs as markdown.

    python examples/verify_table.py CurAd=runs/v_curad/verify.json DDPG=runs/v_ddpg/verify.json

One row per run and pattern: the obstacles of the scene, the steps certified, the sampled attacked
flights' closest approach and episode length (estimates), the worst clearance any attack flew,
how many of the 27 unattacked flights from the start box's grid reach an obstacle (exact replays),
the verifier's first reason where the tube ends, what the certificate covers, and the run's seconds (verification + search). Reads the JSON only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

COLUMNS = ("policy", "density", "pattern (obstacles)", "verdict", "certified steps", "sampled closest approach (steps)",
           "sampled episodes (steps)", "worst clearance found", "unattacked flights that collide", "what ends the tube", "covers", "s")  # fmt: skip


def rows(label: str, doc: dict) -> list[list[str]]:
    out = []
    for r in doc["patterns"].values():
        enc = r["encounter"]
        ca, ep = enc["sampled_closest_approach_step"], enc["sampled_episode_steps"]
        covers = enc["covers"].split(":")[0]
        clean = r.get("clean")  # absent from runs before the clean flights were flown
        hits = "—" if clean is None else f"{clean['reach_an_obstacle']} of {clean['starts']}"
        ends = r["reasons"][0].split(": ", 1)[-1] if r.get("reasons") else "—"
        out.append([label, str(doc.get("density", 1)), f"{r['pattern']} ({','.join(map(str, r['obstacles']))})",
                    r["verdict"].split(":")[0].split(" (")[0], str(r["certified_steps"]), f"{ca['min']}-{ca['max']}",
                    f"{ep['min']}-{ep['max']}", f"{r['worst_clearance_found']:.3f}", hits, ends, covers,
                    f"{r['verify_s'] + r['search_s']:.0f}"])  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=verify.json")
    args = ap.parse_args(argv)
    table = []
    for spec in args.runs:
        label, sep, path = spec.partition("=")
        if not sep:
            label, path = Path(spec).parent.name, spec
        try:
            doc = json.loads(Path(path).read_text())
            table += rows(label, doc)
        except (OSError, ValueError, KeyError, TypeError) as e:
            print(f"error: {path}: not a readable certify verify result ({type(e).__name__}: {e})", file=sys.stderr)
            return 2
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + " --- |" * len(COLUMNS))
    for row in table:
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
