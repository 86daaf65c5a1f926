"""The actor's bound that `certify verify` needs, per policy: the width of the verifier's own
action bound (certify.reach.actor_bounds, CROWN in float64 plus the float32 evaluation margin)
over the perceived-position box P̃ ± r at the states of clean flights, one per obstacle pattern
from the middle of the start region. The baseline is the first policy, measured in the same run.

    python bench/verifiable_width.py [--policies policies/ddpg,policies/verifiable] [--radii 0.05,0.1,0.3]

Printed per policy and radius: the mean and the 90th percentile over the states of Σ_j (u_j - l_j)
(the action in [-1, 1]^3), and the mean's ratio to the baseline's; per policy, the steps of each
flight where the kinematic limits change the displacement (the regime the verifier's enclosure of
the limits loses the tube in, docs/VERIFY.md), counted by wrapping the single env's limit_step.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date

import numpy as np

import envs.uav_env as uav_env
from certify.reach.actor_bounds import for_policy
from certify.reach.interval import Interval
from envs import UAVDeconflictionEnv

_BINDING = [0]
_LIMIT_STEP = uav_env.limit_step


def _counted_limit_step(step, prev, *limits):
    out = _LIMIT_STEP(step, prev, *limits)
    if prev is not None and max(abs(a - b) for a, b in zip(out, step, strict=True)) > 1e-12:
        _BINDING[0] += 1
    return out


def flight_states(env_cfg, bundle, pattern: int):
    """(perceived positions, nearest obstacle centres, their velocities), (T, 3) each, of one clean
    flight, and (steps where the limits bind, steps)."""
    from dataclasses import replace

    from agents.networks import NumpyPolicy

    cfg = replace(env_cfg, patterns=(pattern,), start_jitter=0.0)
    env = UAVDeconflictionEnv(cfg)
    policy = NumpyPolicy(bundle.actor)
    obs, info = env.reset(seed=0)
    _BINDING[0] = 0
    rows = []
    done = False
    while not done:
        c, v = info["obstacle_positions"], info["obstacle_velocities"]
        k = int(np.argmin(info["clearances_perceived"]))
        rows.append((info["perceived_position"], c[k], v[k]))
        obs, _, term, trunc, info = env.step(policy(obs[None])[0])
        done = term or trunc
    return [np.array(x) for x in zip(*rows, strict=True)], (_BINDING[0], len(rows))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policies", default="policies/ddpg,policies/verifiable")
    ap.add_argument("--radii", default="0.05,0.1,0.3")
    a = ap.parse_args()
    radii = [float(r) for r in a.radii.split(",")]
    print(
        f"# {date.today()}, {platform.machine()}, {platform.processor() or 'cpu'}; widths of Σ_j (u_j - l_j), action in [-1, 1]^3"
    )
    base = {}
    uav_env.limit_step = _counted_limit_step
    for path in a.policies.split(","):
        t0 = time.process_time()
        bundle, env_cfg, bounds = for_policy(path)
        flights = [flight_states(env_cfg, bundle, p) for p in range(8)]
        states = [f[0] for f in flights]
        pos = np.concatenate([s[0] for s in states])
        cen = np.concatenate([s[1] for s in states])
        vel = np.concatenate([s[2] for s in states])
        for r in radii:
            act = bounds.bounds(Interval(pos - r, pos + r), cen, vel)
            w = (act.hi - act.lo).sum(axis=1)
            base.setdefault(r, w.mean())
            print(f"{path:32s} r={r:<5g} states {len(w):5d}  mean {w.mean():.4f}  p90 {np.quantile(w, 0.9):.4f}  "
                  f"x baseline {w.mean() / base[r]:.3f}")  # fmt: skip
        binding = ", ".join(f"{b}/{n}" for b, (b, n) in ((f[1][0], f[1]) for f in flights))
        print(f"{path:32s} limits bind on (steps/flight, patterns 0-7): {binding}")
        print(f"{path:32s} {time.process_time() - t0:.1f} CPU-s")


if __name__ == "__main__":
    main()
