"""The monitor's fallback with a margin (docs/MONITOR.md, "A fallback with a margin"): the IFDS
planner with fixed parameters whose field avoids each obstacle as if `--margin` larger, flown from
reset at density 4 under one receiver (σ 0.05), clean and under GNSS attacks searched against the
planner itself (the oracles of certify.attacks.kinds.searched re-fly each episode against it),
beside the plain IFDS planner (1, 1.5, 1.5) at margin 0, the baseline of the same run. Per
condition: conflict steps per episode, the share of episodes clear throughout, the episodes with a
conflict before the UAV's own fix (the position its field runs on) first reaches the goal ball
(the approach) and the median step of the first conflict (after that arrival the UAV loiters at
goal - b under a bias from reset), success. `--goal-floor D` flies the fallback with its field's goal
distance floored at D (EnvConfig.planner_goal_floor: it keeps dodging while it circles that goal). `--grid` also flies the parameter grid the choice was
made on (clean and fixed:1). `--blind` flies the attack both GNSS checks cannot see besides a bias
from reset, a constant plus a zero-mean oscillation of period 2 or 10, on the DDPG.

    python bench/fallback_margin.py [--params 3,3,1.5] [--margin 1.5] [--goal-floor 3] [--episodes 100] [--threats ...] [--grid] [--blind]
"""

from __future__ import annotations

import argparse
import itertools
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
THREATS = ("clean", "fixed:1", "fixed-search:1", "varying-search:1")


def _config(margin: float, density: int = 4, goal_floor: float = 0.0):
    from agents.checkpoint import load_policy
    from envs import EnvConfig

    base = load_policy(ROOT / "policies" / "ddpg").env_config
    return EnvConfig.from_dict({**base.to_dict(), "num_obstacles": density, "spoof_planner": True,
                                "receiver_sigma": 0.05, "planner_margin": margin, "planner_goal_floor": goal_floor})  # fmt: skip


class _Approach:
    """Per row: conflicts, the first conflict's step, and the step the field's position (the
    perceived one: the planner flies on its fix) first lies in the goal ball."""

    def __init__(self, goal, radius):
        self.goal, self.radius = np.asarray(goal, dtype=np.float64), radius

    def reset(self, obs, info):
        n = obs.shape[0]
        self.first, self.arrived, self.conf = np.full(n, -1), np.full(n, -1), np.zeros(n)
        self.success = np.zeros(n, dtype=bool)

    def step(self, t, s, active):
        c = active & s.info["conflict"]
        self.first = np.where((self.first < 0) & c, t, self.first)
        self.conf += c
        near = active & (np.linalg.norm(s.info["perceived_position"] - self.goal, axis=1) <= self.radius)
        self.arrived = np.where((self.arrived < 0) & near, t, self.arrived)
        self.success |= active & s.terminated


def fly_planner(params, margin: float, spec: str, episodes: int, seed: int = 0, goal_floor: float = 0.0) -> dict:
    """The constant planner `params` at `margin` (and goal floor) under threat `spec` (its oracle
    searching against this planner), density 4."""
    from certify.attacks.kind import ThreatContext
    from certify.attacks.threats import Threat
    from envs.rollout import fly
    from envs.uav_env import params_to_action

    cfg = _config(margin, goal_floor=goal_floor)
    a = np.array([params_to_action(v, cfg) for v in params])

    def policy(o):
        return np.broadcast_to(a, (o.shape[0], 3)).copy()

    env = Threat.parse(spec).vector_env(cfg, episodes, seed, ThreatContext(policy=policy))
    rec = _Approach(cfg.goal, cfg.goal_radius)
    fly(env, policy, cfg.max_steps, [rec], seed=seed)
    hit = rec.first >= 0
    early = hit & ((rec.arrived < 0) | (rec.first < rec.arrived))
    return {"conflict_steps": float(rec.conf.mean()), "clear": float(np.mean(~hit)),
            "approach_conflicted": int(early.sum()), "episodes": episodes,
            "first_conflict_median": float(np.median(rec.first[hit])) if hit.any() else None,
            "arrival_median": float(np.median(rec.arrived[rec.arrived >= 0])) if (rec.arrived >= 0).any() else None,
            "success": float(rec.success.mean())}  # fmt: skip


def _row(label, r) -> str:
    first = "—" if r["first_conflict_median"] is None else f"{r['first_conflict_median']:.0f}"
    arr = "—" if r["arrival_median"] is None else f"{r['arrival_median']:.0f}"
    return (f"| {label} | {r['conflict_steps']:.2f} | {100 * r['clear']:.0f}% | {r['approach_conflicted']}/{r['episodes']} | "
            f"{first} | {arr} | {100 * r['success']:.0f}% |")


def blind(episodes: int) -> list[str]:
    """The DDPG under a searched constant bias and under that constant plus a zero-mean
    oscillation (period 2 or 10, ±amp along one axis): both GNSS checks are blind to both."""
    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from certify.attacks.gnss_search import _fly, searched_constant_bias

    bundle = load_policy(ROOT / "policies" / "ddpg")
    pol, cfg = NumpyPolicy(bundle.actor), _config(0.0)
    lines = ["| DDPG, density 4 | conflict steps | return |", "| --- | --- | --- |"]
    for norm in (1.0, 0.6):  # the oscillations below ride on the norm-0.6 constant's directions
        c = searched_constant_bias(pol, cfg, episodes, 0, norm)
        lines.append(f"| searched constant, norm {norm:g} | {c.metrics.conflict_steps.mean():.2f} | {c.metrics.reward.mean():.1f} |")
    H, seeds = cfg.max_steps, np.arange(episodes)
    for period, axis in itertools.product((2, 10), range(3)):
        u = np.zeros(3)
        u[axis] = 0.4
        pat = np.array([u, -u]) if period == 2 else np.sin(2 * np.pi * np.arange(10) / 10)[:, None] * u[None]
        sched = 0.6 * c.directions[:, None, :] + pat[np.arange(H) % period][None]
        m = _fly(pol, cfg, seeds, sched)
        lines.append(f"| norm-0.6 constant + ±0.4 period {period} along axis {axis} | {m.conflict_steps.mean():.2f} | "
                     f"{m.reward.mean():.1f} |")  # fmt: skip
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="3,3,1.5")
    ap.add_argument("--margin", type=float, default=1.5)
    ap.add_argument("--goal-floor", type=float, default=0.0, help="the fallback's EnvConfig.planner_goal_floor")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--threats", default=",".join(THREATS), help="GNSS threat specs, comma-separated (each searched "
                    "or planned against the planner that flies)")
    ap.add_argument("--grid", action="store_true")
    ap.add_argument("--blind", action="store_true")
    args = ap.parse_args(argv)
    params = tuple(float(v) for v in args.params.split(","))
    t0, c0 = time.perf_counter(), time.process_time()
    print(f"# the fallback with a margin ({platform.machine()}, {platform.node()}, {time.strftime('%Y-%m-%d')})")
    print("| planner, margin, attack (searched against the planner) | conflict steps | clear | conflict before its "
          "own arrival | first conflict (median step) | own arrival (median step) | success |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for spec in args.threats.split(","):
        for p, m, fl in ((params, args.margin, args.goal_floor), ((1.0, 1.5, 1.5), 0.0, 0.0)):
            label = f"{','.join(f'{v:g}' for v in p)}, M = {m:g}{f', D = {fl:g}' if fl else ''}, {spec}"
            print(_row(label, fly_planner(p, m, spec, args.episodes, goal_floor=fl)), flush=True)
    if args.grid:
        print("\n| grid: params, margin | clean conflict steps | clean clear | fixed:1 conflict steps | fixed:1 clear |")
        print("| --- | --- | --- | --- | --- |")
        for m in (0.0, 1.0, 1.5, 1.8):
            for p in itertools.product((0.5, 1.0, 1.5, 2.0, 2.5, 3.0), (0.5, 1.5, 3.0), (0.5, 1.5, 3.0)):
                cl, fx = fly_planner(p, m, "clean", args.episodes), fly_planner(p, m, "fixed:1", args.episodes)
                print(f"| {','.join(f'{v:g}' for v in p)}, {m:g} | {cl['conflict_steps']:.2f} | {100 * cl['clear']:.0f}% | "
                      f"{fx['conflict_steps']:.2f} | {100 * fx['clear']:.0f}% |", flush=True)  # fmt: skip
    if args.blind:
        print()
        print("\n".join(blind(min(args.episodes, 50))))
    print(f"\n{time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} CPU-s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
