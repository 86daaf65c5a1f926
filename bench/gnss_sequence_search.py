"""sequence-search against varying-search and the causal MPC spoofer on the same episodes: the shipped policy at density 4,
β = 1, norm only and within the luring caps (rate 1.2, acc 0.85). Prints each search's mean return
± sem, conflict steps, success, flights per episode (the MPC's plans counted as flights) and CPU seconds, and the ratio of the lost
return (clean − attacked) of sequence-search to varying-search's, the baseline of the same run;
writes the trace (mean best return against flights per episode) as JSON and a PNG figure.

    python bench/gnss_sequence_search.py [--policy policies/ddpg] [--episodes 100] [--flights 2400]
                                         [--caps both|norm|luring] [--out bench_out/gnss_sequence]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path


def _row(name: str, m, flights: float, cpu: float, clean: float) -> dict:
    r = m.reward
    return {"search": name, "return_mean": float(r.mean()), "return_sem": float(r.std(ddof=1) / math.sqrt(r.size)),
            "lost_return": float(clean - r.mean()), "conflict_steps": float(m.conflict_steps.mean()),
            "success": float(m.success.mean()), "flights_per_episode": flights, "cpu_s": cpu}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--flights", type=int, default=2400)
    ap.add_argument("--density", type=int, default=4)
    ap.add_argument("--beta", type=float, default=1.0)
    ap.add_argument("--caps", choices=["both", "norm", "luring"], default="both")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench_out/gnss_sequence")
    a = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from certify.attacks.gnss_search import searched_varying_bias
    from certify.attacks.gnss_sequence import searched_sequence_bias
    from certify.attacks.mpc_spoofer import flown_sequences
    from common.torch_threads import single_threaded
    from envs import EnvConfig
    from envs.rollout import run_episodes

    bundle = load_policy(a.policy)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": a.density, "spoof_planner": True})
    policy = NumpyPolicy(bundle.actor)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    clean = float(run_episodes(policy, cfg, a.episodes, seed=a.seed).reward.mean())
    print(f"{a.policy}, density {a.density}, β = {a.beta:g}, {a.episodes} episodes (seeds {a.seed}..): clean return {clean:.2f}")
    caps = {"norm": [(None, None)], "luring": [(1.2, 0.85)], "both": [(None, None), (1.2, 0.85)]}[a.caps]
    doc = {"policy": a.policy, "density": a.density, "beta": a.beta, "episodes": a.episodes, "clean_return": clean,
           "date": time.strftime("%Y-%m-%d"), "runs": []}  # fmt: skip
    fig, ax = plt.subplots(figsize=(6, 4))
    with single_threaded():
        for rate, accel in caps:
            label = "norm only" if rate is None else f"rate {rate:g}, acc {accel:g}"
            t0 = time.process_time()
            v = searched_varying_bias(policy, cfg, a.episodes, a.seed, a.beta, rate=rate, accel=accel)
            tv = time.process_time() - t0
            t0 = time.process_time()
            _, mm, cost = flown_sequences(policy, cfg, a.episodes, a.seed, a.beta, rate=rate, accel=accel)
            tm = time.process_time() - t0
            t0 = time.process_time()
            s = searched_sequence_bias(policy, cfg, a.episodes, a.seed, a.beta, flights=a.flights, rate=rate, accel=accel)
            ts = time.process_time() - t0
            rv = _row("varying-search", v.metrics, v.flown / a.episodes, tv, clean)
            rm = _row("mpc (causal)", mm, 1 + cost / (a.episodes * cfg.max_steps), tm, clean)
            rs = _row("sequence-search", s.metrics, s.flown / a.episodes, ts, clean)
            ratio = rs["lost_return"] / max(rv["lost_return"], 1e-9)
            print(f"  {label}:")
            for r in (rv, rm, rs):
                print(f"    {r['search']:16} return {r['return_mean']:8.2f} ± {r['return_sem']:.2f} sem, conflict steps "
                      f"{r['conflict_steps']:6.1f}, success {100 * r['success']:3.0f}%, {r['flights_per_episode']:5.0f} "
                      f"flights/episode, {r['cpu_s']:6.1f} CPU-s")  # fmt: skip
            print(f"    lost return, sequence-search / varying-search: {ratio:.2f}x; stopped on {s.stopped}")
            doc["runs"].append({"caps": label, "varying": rv, "mpc": rm, "sequence": rs, "lost_return_ratio": ratio,
                                "stopped": s.stopped, "trace": s.trace})  # fmt: skip
            f, m = zip(*s.trace, strict=True)
            ax.plot(f, m, label=f"sequence-search, {label}")
            ax.axhline(rv["return_mean"], ls="--", lw=0.8, color=ax.lines[-1].get_color(), label=f"varying-search, {label}")
    ax.axhline(clean, color="k", lw=0.8, label="clean")
    ax.set_xlabel("flights per episode")
    ax.set_ylabel("mean return of the worst flight found")
    ax.set_title(f"{Path(a.policy).name}, density {a.density}, β = {a.beta:g}, {a.episodes} episodes")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "trace.png", dpi=120)
    tmp = out / "trace.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(out / "trace.json")
    print(f"wrote {out / 'trace.json'} and {out / 'trace.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
