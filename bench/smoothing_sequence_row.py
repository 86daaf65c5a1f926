"""One `gnss-seq:β` smoothing row (certify/smoothing/certificate.certify_budget, as `certify report
--smoothing gnss-seq:β` computes it) for a shipped policy: the certified lower bound on the
smoothed policy's expected discounted return against every bias sequence with ||b_t|| <= β,
adaptive ones included, beside every attack of the row flown on the smoothed and the plain
pipeline: the seven constant biases and the causal MPC spoofer, which changes the bias every step
from what it has seen, planning with the plain policy and (noise-aware) against the smoothed
pipeline's expectation. `--searched E` adds the searched oracle on the smoothed pipeline
(certify.attacks.smoothed_sequence: the worst open-loop sequence per episode for E episodes,
scored over noise draws, estimated on draws it never saw). The smoothed clean return is the
baseline of the same run; an attack whose smoothed mean fell below the certified bound by more
than its sampling error would be evidence against the certificate.

    python bench/smoothing_sequence_row.py [--policy policies/curad] [--beta 0.05] [--density 4]
        [--searched 100 --draws 4 --rounds 8] [--json ROW.json]
"""

from __future__ import annotations

import argparse
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="policies/curad")
    ap.add_argument("--beta", type=float, default=0.05)
    ap.add_argument("--density", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=4000)
    ap.add_argument("--attack-episodes", type=int, default=300)
    ap.add_argument("--searched", type=int, default=0, help="episodes of the searched oracle on the smoothed pipeline (0: none)")
    ap.add_argument("--draws", type=int, default=4, help="the searched oracle's noise draws per candidate and round")
    ap.add_argument("--rounds", type=int, default=8, help="the searched oracle's rounds")
    ap.add_argument("--json", default=None, help="also write the row (certify_budget's dict) here")
    a = ap.parse_args()
    from agents.checkpoint import load_policy
    from certify.bounds.telescoping import td_form
    from certify.smoothing.certificate import SmoothingSetup, certify_budget
    from certify.stats.return_support import return_support
    from common.torch_threads import single_threaded
    from envs import EnvConfig

    bundle = load_policy(a.policy)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": a.density, "spoof_planner": True})
    _, gamma = td_form(bundle)
    s = SmoothingSetup(bundle.actor, bundle.normalizer.std.numpy(), cfg, gamma, return_support(cfg, gamma), None,
                       episodes=a.episodes, pilot_episodes=min(500, max(50, a.episodes // 8)),
                       attack_episodes=a.attack_episodes, delta=0.05, seed=0, critic=bundle.critic)  # fmt: skip
    t0 = time.process_time()
    with single_threaded():
        row = certify_budget(s, "gnss-seq", a.beta)
    print(f"{a.policy}, density {a.density}, gnss-seq:{a.beta:g} (total l2 {row['total_l2']:.3f}), sigma "
          f"{row['sigma']:.3g}, {row['episodes']} episodes, delta {row['delta']:g}: smoothed clean "
          f"{row['smoothed_clean_return']:.2f}, certified >= {row['smoothed_return_lower_bound']:.2f}; "
          f"{time.process_time() - t0:.0f} CPU-s")  # fmt: skip
    for r in row["attacks"]:
        sm, pl = r["smoothed"], r["plain"]
        print(f"  {r['attack']:70} smoothed {sm['mean_return']:8.2f} ± {sm['sem']:.2f} (goal {100 * sm['goal']:3.0f}%)"
              f"   plain {pl['mean_return']:8.2f} ± {pl['sem']:.2f} (goal {100 * pl['goal']:3.0f}%)")  # fmt: skip
    print(f"strongest on the smoothed pipeline: {row['strongest_on_smoothed']['attack']}; "
          f"on the plain one: {row['strongest_on_plain']['attack']}")
    if a.searched:
        import numpy as np

        from agents.networks import NumpyPolicy
        from certify.attacks.smoothed_sequence import searched_smoothed_sequence

        t1 = time.process_time()
        with single_threaded():
            res = searched_smoothed_sequence(NumpyPolicy(bundle.actor), cfg, a.searched, 1, a.beta, row["sigma"], gamma,
                                             draws=a.draws, rounds=a.rounds)  # fmt: skip
        per_ep = res.returns.mean(axis=1)
        sem = float(per_ep.std(ddof=1) / np.sqrt(per_ep.size))
        row["searched_on_smoothed"] = {"episodes": a.searched, "draws": a.draws, "rounds": a.rounds,
                                       "mean_return": float(res.returns.mean()), "sem": sem,
                                       "goal": float(res.goal.mean()), "conflict_free": float(res.conflict_free.mean()),
                                       "search_mean": float(res.search_mean.mean()), "trace": res.trace,
                                       "flights": res.flown, "cpu_s": time.process_time() - t1}  # fmt: skip
        loss = (res.clean_returns - res.returns).mean(axis=1)
        row["searched_on_smoothed"].update(clean_same_draws=float(res.clean_returns.mean()), loss=float(loss.mean()),
                                           loss_sem=float(loss.std(ddof=1) / np.sqrt(loss.size)))  # fmt: skip
        print(f"  searched oracle's loss against no bias on the same episodes and draws: {loss.mean():.3f} ± "
              f"{row['searched_on_smoothed']['loss_sem']:.3f}")
        below = res.returns.mean() + 2 * sem < row["smoothed_return_lower_bound"]
        print(f"  searched oracle on the smoothed pipeline ({a.searched} episodes, {a.draws} draws x {a.rounds} rounds, "
              f"estimated on {res.returns.shape[1]} fresh draws each): {res.returns.mean():8.2f} ± {sem:.2f} (goal "
              f"{100 * res.goal.mean():3.0f}%; on its own search draws {res.search_mean.mean():.2f}); "
              f"{'BELOW the certified bound' if below else 'above the certified bound'}; "
              f"{time.process_time() - t1:.0f} CPU-s")  # fmt: skip
    if a.json:
        import json
        from pathlib import Path

        Path(a.json).write_text(json.dumps(row, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
