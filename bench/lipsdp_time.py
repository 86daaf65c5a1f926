"""LipSDP-Neuron on the shipped 2x128 critic (and actor): wall time, the sound bound, and how much
tighter it is than the product of spectral norms, beside the empirical lower bound.

Target (issue 6): the critic in at most 15 s.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from agents.checkpoint import load_policy
from certify.bounds import lipschitz as lip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ar_alpha0.1")
    ap.add_argument("--eps", type=float, default=1e-4, help="SCS tolerance (the bound is made sound whatever it is)")
    args = ap.parse_args()
    bundle = load_policy(args.policy)
    rows = {}
    for name, layers in (("critic", lip.critic_state_layers(bundle.critic)), ("actor", lip.actor_layers(bundle.actor))):
        t0 = time.perf_counter()
        sdp = lip.lipsdp_neuron(layers, eps=args.eps)
        t = time.perf_counter() - t0
        prod = lip.product_of_norms(layers).value
        low = lip.empirical_lower_bound(layers, np.zeros((0, 9)), -15 * np.ones(9), 15 * np.ones(9)).value
        rows[name] = {"seconds": t, "lipsdp": sdp.value, "product": prod, "lower": low, "tighter_x": prod / sdp.value}
        print(f"{name}: LipSDP {sdp.value:.3f} in {t:.1f} s (solver {sdp.detail['solve_s']:.1f} s, {sdp.detail['eig_checks']} "
              f"eigen-checks); product of norms {prod:.3f} ({prod / sdp.value:.2f}x looser); empirical lower bound {low:.3f}")  # fmt: skip
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
