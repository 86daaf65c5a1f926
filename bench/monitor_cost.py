"""Per-update cost of the TD-gap monitor at window 4096 (targets: <= 30 us one at a time, <= 5 us
amortized in batches of 64), against the previous implementation (a sorted Python list and a
full O(window + reference) recomputation per update) measured in the same run, and against one
policy forward pass. Also checks the incremental value against a from-scratch W1.
"""

from __future__ import annotations

import bisect
import time

import numpy as np
import torch

from agents.checkpoint import load_policy
from certify.monitor.runtime import TDGapMonitor
from certify.stats.wasserstein import w1


class PreviousMonitor:
    """The algorithm this project shipped before: insort into a list, numpy recompute per step."""

    def __init__(self, ref: np.ndarray, window: int) -> None:
        m, w = ref.size, window
        cuts = np.union1d(np.arange(m + 1) / m, np.arange(w + 1) / w)
        mids = 0.5 * (cuts[:-1] + cuts[1:])
        self._len = np.diff(cuts)
        self._ref_val = ref[np.minimum((mids * m).astype(np.int64), m - 1)]
        self._win_idx = np.minimum((mids * w).astype(np.int64), w - 1)
        self.window, self.fifo, self.sorted = window, [], []

    def update(self, x: float) -> float | None:
        self.fifo.append(x)
        bisect.insort(self.sorted, x)
        if len(self.fifo) > self.window:
            del self.sorted[bisect.bisect_left(self.sorted, self.fifo.pop(0))]
        if len(self.sorted) < self.window:
            return None  # (the previous monitor used a from-scratch W1 while filling; not timed here)
        return float(np.dot(self._len, np.abs(np.asarray(self.sorted)[self._win_idx] - self._ref_val)))


def main(window: int = 4096) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    mon = TDGapMonitor(rng.normal(size=20000), threshold=1e9, window=window, ref_points=1000)
    stream = rng.normal(0.2, 1.3, size=60000)
    mon.update_many(stream[:window])  # fill the window
    n1 = 20000
    t0 = time.perf_counter()
    for x in stream[window : window + n1]:
        mon.update(x)
    t_one = (time.perf_counter() - t0) / n1
    rest = stream[window + n1 :]
    t0 = time.perf_counter()
    for k in range(0, rest.size - 63, 64):
        mon.update_many(rest[k : k + 64])
    t_batch = (time.perf_counter() - t0) / (rest.size // 64 * 64)
    used = stream[: window + n1 + rest.size // 64 * 64]
    err = abs(mon.current_w1() - w1(used[-window:], mon.reference))
    prev = PreviousMonitor(mon.reference, window)
    for x in stream[:window]:
        prev.update(x)
    t0 = time.perf_counter()
    for x in stream[window : window + 2000]:
        prev.update(x)
    t_prev = (time.perf_counter() - t0) / 2000
    actor = load_policy("policies/ar_alpha0.1").actor
    obs = torch.randn(1, 9)
    with torch.no_grad():
        for _ in range(200):
            actor(obs)
        t0 = time.perf_counter()
        for _ in range(5000):
            actor(obs)
    t_fwd = (time.perf_counter() - t0) / 5000
    print(f"window {window}: monitor update {t_one * 1e6:.1f} us one at a time (target <= 30), "
          f"{t_batch * 1e6:.2f} us amortized in batches of 64 (target <= 5); previous implementation "
          f"{t_prev * 1e6:.1f} us ({t_prev / t_one:.1f}x slower); policy forward {t_fwd * 1e6:.1f} us "
          f"(ratio monitor/forward {t_one / t_fwd:.2f}); |incremental - from-scratch W1| = {err:.1e}")  # fmt: skip


if __name__ == "__main__":
    main()
