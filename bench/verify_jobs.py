"""`certify verify --jobs N`: the wall time of a run over the eight patterns with N worker
processes against one process (the baseline, measured in the same run, same arguments), and a
check that both wrote the same verify.json (times aside).

    python bench/verify_jobs.py [--policy policies/curad] [--jobs 2] [--samples 2000] [--splits 16]

The speed-up is bounded by the slowest pattern (the runner gives each worker whole patterns).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(out: Path, jobs: int, a) -> tuple[float, dict]:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "certify", "verify", "--policy", a.policy, "--patterns", a.patterns,
                    "--samples", str(a.samples), "--splits", str(a.splits), "--jobs", str(jobs), "--quiet",
                    "--out", str(out)], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)  # fmt: skip
    wall = time.perf_counter() - t
    doc = json.loads((out / "verify.json").read_text())
    doc.pop("wall_s")
    per = {p: r.pop("verify_s") + r.pop("search_s") for p, r in doc["patterns"].items()}
    return wall, {"doc": doc, "per_pattern_s": per}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/curad")
    ap.add_argument("--patterns", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--splits", type=int, default=16)
    a = ap.parse_args()
    print(f"{a.policy}, patterns {a.patterns}, {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        base, one = _run(Path(tmp) / "one", 1, a)
        wall, many = _run(Path(tmp) / "many", a.jobs, a)
    slowest = max(one["per_pattern_s"].values())
    print(f"1 process: {base:.1f} s wall; {a.jobs} workers: {wall:.1f} s wall; speed-up {base / wall:.2f}x "
          f"(the slowest pattern alone: {slowest:.1f} s, so at most {base / max(slowest, 1e-9):.2f}x)")  # fmt: skip
    same = one["doc"] == many["doc"]
    print(f"verify.json the same with 1 and {a.jobs} workers (times aside): {same}")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
