"""`certify forgetting`: the paper's forgetting value f^ε_π (eq. 18) against PGD strength.

f^ε_π = W1(TD of the nominal DDPG on clean data, TD of π under PGD-ε), TD errors of Algorithm 2
(signed, online networks), PGD against the nominal DDPG actor-critic (the paper's transfer
attack). Mean and spread over `--repeats` independent batches of episodes.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

from .cli import NOMINAL_DDPG, UserError, load_checked

_RANGE = re.compile(r"^([0-9.]+):([0-9.]+):([0-9.]+)$")


def parse_eps(text: str) -> list[float]:
    m = _RANGE.match(text.strip())
    if m:
        lo, hi, step = (float(g) for g in m.groups())
        if step <= 0 or hi < lo:
            raise UserError(f"--eps range needs lo <= hi and step > 0, got {text!r}")
        return [round(lo + k * step, 10) for k in range(int(np.floor((hi - lo) / step + 1e-9)) + 1)]
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"--eps must be lo:hi:step or a comma-separated list, got {text!r}") from None
    if not vals or any(v < 0 or not np.isfinite(v) for v in vals):
        raise UserError(f"--eps values must be finite and >= 0, got {text!r}")
    return vals


def run_forgetting(args: argparse.Namespace) -> int:
    import torch

    from agents.atomic_io import atomic_write_json

    from .collect import Condition, collect
    from .telescoping import paper_td
    from .wasserstein import w1

    torch.set_num_threads(1)
    eps_list = parse_eps(args.eps)
    if args.episodes < 1 or args.repeats < 1:
        raise UserError("--episodes and --repeats must be >= 1")
    policy = load_checked(args.policy)
    nominal = load_checked(args.attacker or NOMINAL_DDPG)
    gamma = float(policy.meta.get("algo_config", {}).get("gamma", 0.99))
    sigma = nominal.normalizer.std.numpy()
    rows = []
    for eps in eps_list:
        vals = []
        for r in range(args.repeats):
            seed = args.seed + 1000 * r
            ref = paper_td(
                collect(nominal.actor, nominal.env_config, Condition("clean"), args.episodes, seed=seed), nominal, gamma
            )
            ep = collect(policy.actor, policy.env_config, Condition("pgd", eps), args.episodes, seed=seed,
                         attacker=(nominal.actor, nominal.critic), attacker_sigma=sigma)  # fmt: skip
            vals.append(w1(ref, paper_td(ep, policy, gamma)))
        rows.append(
            {
                "eps": eps,
                "mean": float(np.mean(vals)),
                "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0,
                "values": vals,
            }
        )
        print(f"eps {eps:5.2f}  f = {rows[-1]['mean']:.4f} ± {rows[-1]['std']:.4f}")
    if args.out:
        out = Path(args.out)
        atomic_write_json(out / "forgetting.json", {"policy": str(args.policy), "nominal": str(args.attacker or "policies/ddpg"),
                                                    "episodes": args.episodes, "repeats": args.repeats, "rows": rows})  # fmt: skip
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        ax.errorbar([r["eps"] for r in rows], [r["mean"] for r in rows], yerr=[r["std"] for r in rows], marker="o")
        ax.set_xlabel("PGD ε (standardized units)")
        ax.set_ylabel("f^ε (eq. 18)")
        ax.set_title(f"Forgetting of {policy.meta.get('algorithm')}")
        fig.tight_layout()
        tmp = out / ".forgetting.png.tmp"
        fig.savefig(tmp, format="png", dpi=110)
        tmp.replace(out / "forgetting.png")
        print(f"wrote {out / 'forgetting.json'} and {out / 'forgetting.png'}")
    return 0
