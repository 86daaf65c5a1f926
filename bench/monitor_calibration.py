"""Does a threshold's false-alarm guarantee hold for the calibration a user draws? For each detector
of `certify monitor` (DDPG, density 4, the monitor's receiver noise σ 0.05): `draws` calibrations of `n` fresh clean
episodes each, a threshold from each by the PAC rule (training-conditional, δ) and by the
conformal rule (marginal), and each threshold's false-alarm rate on `fresh` further clean
episodes. Printed: the share of calibrations whose rate is <= α (target, issue 47: >= 95% for the
PAC rule at 200 draws), the rates' mean and 95th percentile; the conformal rule is the baseline.

    python bench/monitor_calibration.py [--policy policies/ddpg] [--draws 200] [--n 200] [--alpha 0.05]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=str(ROOT / "policies" / "ddpg"))
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--fresh", type=int, default=5000)
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--density", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    from agents.checkpoint import load_policy
    from certify.bounds.telescoping import td_form
    from certify.monitor.calibration import conformal_threshold, pac_threshold
    from certify.monitor.evaluation import (
        CLEAN,
        DETECTORS,
        MonitorConfig,
        _episodes,
        _max,
        _paths,
        _per_episode_td,
        monitor_env,
    )
    from common.progress import progress

    t0 = time.process_time()
    bundle = load_policy(a.policy)
    cfg = MonitorConfig(policy=Path(a.policy), density=a.density)
    env_cfg = monitor_env(bundle, cfg)
    _, gamma = td_form(bundle)
    noise = CLEAN  # with the monitor's receiver noise, as certify monitor's clean condition
    ref_ep = _episodes(bundle, env_cfg, noise, cfg.episodes, a.seed + 100_000)  # as certify monitor's reference
    ref = np.concatenate(_per_episode_td(ref_ep, bundle, gamma))
    ref = np.quantile(ref, (np.arange(1000) + 0.5) / 1000, method="inverted_cdf") if ref.size > 1000 else ref

    def maxima(n: int, seed: int) -> dict[str, np.ndarray]:
        out = {d: [] for d in DETECTORS}
        for at in range(0, n, 2000):
            ep = _episodes(bundle, env_cfg, noise, min(2000, n - at), seed + at)
            paths = _paths(ep, _per_episode_td(ep, bundle, gamma), ref, cfg)
            for d in DETECTORS:
                out[d] += [_max(p) for p in paths[d]]
        return {d: np.array(v) for d, v in out.items()}

    bar = progress(total=2, desc="clean episodes", unit="set")
    fresh = maxima(a.fresh, a.seed + 9_000_000)
    bar.update()
    pool = maxima(a.draws * a.n, a.seed + 20_000_000)  # disjoint seeds: the draws are independent
    bar.update()
    bar.close()
    print(f"{Path(a.policy).name}, density {a.density}: {a.draws} calibrations of {a.n} clean episodes, false-alarm rates "
          f"on {a.fresh} fresh ones, α = {a.alpha:g}, PAC δ = {a.delta:g}; {platform.machine()}, Python "
          f"{platform.python_version()}; {time.process_time() - t0:.0f} CPU-s")  # fmt: skip
    print("| detector | rule | calibrations with rate <= α | mean rate | 95th percentile rate |")
    print("| --- | --- | --- | --- | --- |")
    for d in DETECTORS:
        cal = pool[d].reshape(a.draws, a.n)
        for rule, f in (("pac", lambda m: pac_threshold(m, a.alpha, a.delta)), ("conformal (baseline)",
                                                                                  lambda m: conformal_threshold(m, a.alpha))):  # fmt: skip
            rates = np.array([np.mean(fresh[d] > f(m)["threshold"]) for m in cal])
            print(f"| {d} | {rule} | {100 * np.mean(rates <= a.alpha):.1f}% | {100 * rates.mean():.2f}% | "
                  f"{100 * np.quantile(rates, 0.95):.2f}% |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
