"""Per-step cost of the TD-gap monitor against one policy forward pass (target: far below it).

Window 200, reference of 1000 quantiles; the forward pass is the shipped actor on one observation.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from agents.checkpoint import load_policy
from certify.monitor import TDGapMonitor


def main() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    mon = TDGapMonitor(rng.normal(size=20000), threshold=1.0, window=200, ref_points=1000)
    stream = rng.normal(size=20000)
    for x in stream[:500]:
        mon.update(x)
    t0 = time.perf_counter()
    for x in stream:
        mon.update(x)
    t_mon = (time.perf_counter() - t0) / len(stream)
    actor = load_policy("policies/ar_alpha0.1").actor
    obs = torch.randn(1, 9)
    with torch.no_grad():
        for _ in range(200):
            actor(obs)
        t0 = time.perf_counter()
        for _ in range(5000):
            actor(obs)
    t_fwd = (time.perf_counter() - t0) / 5000
    print(f"monitor update {t_mon * 1e6:.1f} us/step; policy forward {t_fwd * 1e6:.1f} us; ratio {t_mon / t_fwd:.2f}")


if __name__ == "__main__":
    main()
