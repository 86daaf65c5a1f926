"""Sweep throughput: the same evaluation grid serially (one process) and on the local process pool
(every core), the ratio (target >= 1.7x on this 2-core machine) and jobs per minute, with the two
runs' numbers checked equal. `--ray` adds the Ray backend on a local Ray instance.

    python bench/sweep_throughput.py [--episodes 200] [--block 100] [--ray]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from certify.runner.sweep import MemoryStore, grid, run_sweep


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--block", type=int, default=100)
    ap.add_argument("--ray", action="store_true")
    a = ap.parse_args()
    methods = {"DDPG": "policies/ddpg", "CurAd": "policies/curad"}
    jobs = grid(methods, ["none", "fixed:1", "dynamic"], [1, 4], [0, 1], a.episodes, a.block, True)
    cores = os.cpu_count() or 1
    print(f"{platform.machine()}, Python {platform.python_version()}, {cores} cores; {len(jobs)} jobs of {a.block} episodes")
    run_sweep(jobs[:2], MemoryStore(), workers=1, progress=False)  # warm the policy cache and imports
    timings = {}
    results = {}
    for name, kw in [("serial", {"workers": 1}), ("local", {"workers": cores})] + (
            [("ray", {"backend": "ray", "workers": cores})] if a.ray else []):  # fmt: skip
        t = time.perf_counter()
        results[name] = run_sweep(jobs, MemoryStore(), progress=False, **kw)
        timings[name] = time.perf_counter() - t
        print(f"{name:6}: {timings[name]:6.1f} s, {60 * len(jobs) / timings[name]:6.1f} jobs/min "
              f"({60 * len(jobs) * a.block / timings[name]:,.0f} episodes/min)")  # fmt: skip
    for name in results:
        assert results[name] == results["serial"], f"{name} differs from serial"
    for name in timings:
        if name != "serial":
            print(f"ratio {name} / serial: {timings['serial'] / timings[name]:.2f}x (target >= 1.7x); numbers equal")


if __name__ == "__main__":
    main()
