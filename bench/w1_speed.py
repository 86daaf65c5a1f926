"""W1 of 10^6 against 10^6 samples: certify.stats.wasserstein.w1 vs numpy sorting the 2·10^6 values and
vs scipy.stats.wasserstein_distance, side by side (best of --repeats).

Targets (issue 6): at most 1.5x the numpy sort, at least 4x faster than scipy.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.stats as ss

from certify.stats.wasserstein import w1


def best(fn, repeats):
    t = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        t = min(t, time.perf_counter() - t0)
    return t, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10**6)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=args.n), rng.standard_t(3, size=args.n)
    both = np.concatenate([x, y])
    t_ours, v_ours = best(lambda: w1(x, y), args.repeats)
    t_sort, _ = best(lambda: np.sort(both), args.repeats)
    t_scipy, v_scipy = best(lambda: ss.wasserstein_distance(x, y), max(1, args.repeats // 2))
    # unequal sizes take the merged-support path
    y2 = y[: args.n // 2 + 1]
    t_uneq, v_uneq = best(lambda: w1(x, y2), args.repeats)
    t_scipy_uneq, v_scipy_uneq = best(lambda: ss.wasserstein_distance(x, y2), max(1, args.repeats // 2))
    print(
        f"n = m = {args.n}: ours {t_ours * 1e3:.1f} ms | numpy sort of 2n {t_sort * 1e3:.1f} ms | scipy {t_scipy * 1e3:.1f} ms"
    )
    print(
        f"  ratio ours / sort = {t_ours / t_sort:.2f} (target <= 1.5); scipy / ours = {t_scipy / t_ours:.1f}x (target >= 4)"
    )
    print(f"  values agree: {abs(v_ours - v_scipy):.2e}")
    print(f"n = {args.n}, m = {y2.size}: ours {t_uneq * 1e3:.1f} ms | scipy {t_scipy_uneq * 1e3:.1f} ms "
          f"({t_scipy_uneq / t_uneq:.1f}x); values agree: {abs(v_uneq - v_scipy_uneq):.2e}")  # fmt: skip
    print(json.dumps({"ours_s": t_ours, "sort_s": t_sort, "scipy_s": t_scipy, "ratio_sort": t_ours / t_sort,
                      "speedup_scipy": t_scipy / t_ours, "unequal_ours_s": t_uneq, "unequal_scipy_s": t_scipy_uneq}))  # fmt: skip


if __name__ == "__main__":
    main()
