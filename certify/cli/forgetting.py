"""`certify forgetting`: the paper's forgetting value f^ε_π (eq. 18) against PGD strength.

f^ε_π = W1(TD of the nominal DDPG on clean data, TD of π under PGD-ε), TD errors of Algorithm 2
(signed, online networks), PGD against the nominal DDPG actor-critic (the paper's transfer
attack). Mean and spread over `--repeats` independent batches of episodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from certify.spread_text import plus_minus
from certify.user_input import load_checked, nominal_ddpg
from common.outputs import StagedOutput
from common.torch_threads import single_threaded
from envs.rollout import spread


@single_threaded()
def run_forgetting(args: argparse.Namespace) -> int:
    from certify.bounds.forgetting import forgetting_value

    eps_list = args.eps
    nominal_path = args.attacker or nominal_ddpg()
    staged = StagedOutput(args.out, "forgetting", inputs=[args.policy, nominal_path]) if args.out else None
    policy = load_checked(args.policy, "--policy")
    nominal = load_checked(nominal_path, "--attacker")
    rows = []
    for eps in eps_list:
        vals = [forgetting_value(policy, nominal, eps, args.episodes, args.seed + 1000 * r) for r in range(args.repeats)]
        rows.append(
            {
                "eps": eps,
                "mean": float(np.mean(vals)),
                "std": spread(vals)["std"],
                "values": vals,
            }
        )
        print(f"eps {eps:5.2f}  f = {rows[-1]['mean']:.4f} {plus_minus(rows[-1]['std'], '.4f', kind='std')}")
    if staged is not None:
        with staged as tmp:
            _write(tmp, args, policy, rows)
        print(f"wrote {Path(args.out) / 'forgetting.json'} and {Path(args.out) / 'forgetting.png'}")
    return 0


def _write(tmp: Path, args, policy, rows) -> None:
    from common.atomic_io import atomic_write_json

    atomic_write_json(tmp / "forgetting.json", {"policy": str(args.policy), "nominal": str(args.attacker or "policies/ddpg"),
                                                "episodes": args.episodes, "repeats": args.repeats, "rows": rows})  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.errorbar([r["eps"] for r in rows], [r["mean"] for r in rows], yerr=np.array([r["std"] for r in rows], dtype=float), marker="o")
    ax.set_xlabel("PGD ε (standardized units)")
    ax.set_ylabel("f^ε (eq. 18)")
    ax.set_title(f"Forgetting of {policy.meta.get('algorithm')}")
    fig.tight_layout()
    fig.savefig(tmp / "forgetting.png", format="png", dpi=110)
    plt.close(fig)
