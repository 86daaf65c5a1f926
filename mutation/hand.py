"""Hand-planted semantic bugs: each one a slip a person could make in a soundness-critical module
(mutation/hand_bugs.json: the module, the exact text, its replacement, what the bug would break),
applied one at a time in a private copy of the checkout and run against the module's own fast
tests (mutation/run.py's list), as an outside review's hand-mutation run does. Prints, per module
and in all, how many were caught, and each survivor; writes mutation/last_hand.json.

    python mutation/hand.py [--modules certify/reach/flow_sets.py,...] [--jobs 2]

A bug whose text no longer occurs in its module (the code changed since it was written) is
reported as stale, not run: rewrite it against today's code. A bug that is caught counts only if
the unmutated module passes the same tests in the same copy first.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from run import MODULES as TESTS  # noqa: E402
from run import _copy, run_tests  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BUGS = ROOT / "mutation" / "hand_bugs.json"


def _passes(copy: Path, tests: list[str]) -> tuple[bool, str]:
    r = run_tests(copy, tests)
    return r.returncode == 0, (r.stdout.strip().splitlines() or [""])[-1]


def run_module(module: str, bugs: list[dict]) -> dict:
    """Every bug of `module`, one at a time, in one private copy (restored after each, removed at
    the end)."""
    tests = TESTS[module]
    copy = _copy()
    try:
        target = copy / module
        original = target.read_text()
        t0 = time.perf_counter()
        ok, tail = _passes(copy, tests)
        if not ok:
            return {"module": module, "error": f"the unmutated module fails its tests: {tail}"}
        out = []
        for b in bugs:
            n = original.count(b["old"])
            if n != 1:
                out.append({**b, "result": "stale" if n == 0 else "ambiguous"})
                continue
            target.write_text(original.replace(b["old"], b["new"]))
            passed, tail = _passes(copy, tests)
            out.append({**b, "result": "survived" if passed else "caught", "tests": tail})
            target.write_text(original)
        return {"module": module, "bugs": out, "seconds": round(time.perf_counter() - t0, 1)}
    finally:
        shutil.rmtree(copy, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modules", default=None, help="comma-separated; default every module with bugs listed")
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args()
    bugs = json.loads(BUGS.read_text())
    by_module: dict[str, list[dict]] = {}
    for b in bugs:
        by_module.setdefault(b["module"], []).append(b)
    modules = a.modules.split(",") if a.modules else sorted(by_module)
    unknown = [m for m in modules if m not in TESTS or m not in by_module]
    if unknown:
        raise SystemExit(f"no tests listed in mutation/run.py or no bugs in {BUGS.name} for: {', '.join(unknown)}")
    with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as pool:
        results = list(pool.map(lambda m: run_module(m, by_module[m]), modules))
    caught = ran = 0
    for r in results:
        if "error" in r:
            print(f"{r['module']}: {r['error']}")
            continue
        done = [b for b in r["bugs"] if b["result"] in ("caught", "survived")]
        k = sum(b["result"] == "caught" for b in done)
        caught, ran = caught + k, ran + len(done)
        print(f"{r['module']}: caught {k} of {len(done)} ({r['seconds']:.0f} s)")
        for b in r["bugs"]:
            if b["result"] != "caught":
                print(f"    {b['result']}: {b['why']}")
    print(f"hand-planted bugs caught: {caught} of {ran}")
    (ROOT / "mutation" / "last_hand.json").write_text(json.dumps(
        {"date": time.strftime("%Y-%m-%d"), "caught": caught, "ran": ran, "modules": results}, indent=1,
        ensure_ascii=False) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
