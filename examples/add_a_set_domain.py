"""Add a set representation to the verifier from Python and run `verify` with it.

A domain (certify.reach.domain.Domain) is the strategy a representation gives the closed-loop
step: how it lifts the start set, bounds the actor, joins a pieced step, moves remainders and
reduces. Inside the toolkit it is one file in certify/reach/domains/ (registered on import); from a
script the same `register` call adds it for that process. Here: intervals whose step is also
bounded on m³ pieces of the perceived box and joined by their hull (each element then keeps the
tighter of the two enclosures: both contain the true step, so their intersection does).
tests/test_reach_domains.py runs it and checks its boxes against sampled attacked trajectories.

    python examples/add_a_set_domain.py --horizon 12
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from certify.reach.domains.boxes import IntervalDomain
from certify.reach.interval import Interval
from certify.reach.pieces import piece_boxes

ROOT = Path(__file__).resolve().parents[1]


class PiecedIntervals(IntervalDomain):
    name = "interval-pieces"
    summary = "intervals, each step also bounded on m³ pieces of the perceived box (their hull)"

    def joined(self, on_pieces, perceived: Interval, prev: Interval | None, pieces: int, prev_pieces: int):
        """The hull over the pieces of each row's perceived box of the step on (piece, prev): the
        pieces cover the box (piece_boxes), so the hull holds every step from it. O(B·m³) steps."""
        if pieces <= 1:
            return None
        B, M = perceived.lo.shape[0], pieces**3
        rows = np.repeat(np.arange(B), M)
        step = on_pieces(piece_boxes(perceived.interval(), pieces), None if prev is None else prev[rows])
        return Interval(step.lo.reshape(B, M, 3).min(axis=1), step.hi.reshape(B, M, 3).max(axis=1))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--horizon", type=int, default=12)
    p.add_argument("--bias", type=float, default=0.05)
    a = p.parse_args(argv)

    from agents.checkpoint import load_policy
    from certify.reach.actor_bounds import ActorBounds
    from certify.reach.domain import as_domain, names, register
    from certify.reach.scenario import Scenario
    from certify.reach.verifier import verify
    from envs import EnvConfig

    if "interval-pieces" not in names():
        register(PiecedIntervals())
    policy = load_policy(ROOT / "policies" / "ddpg")
    cfg = EnvConfig.from_dict({**policy.env_config.to_dict(), "patterns": (1,), "spoof_planner": True})
    sc = Scenario(cfg, 1, (0.5, 2.5, 5.5), 0.05, a.bias, a.horizon)
    bounds = ActorBounds(policy.actor, cfg.goal)
    for name in ("interval", "interval-pieces", "affine"):
        res = verify(sc, bounds, max_splits=0, domain=name)
        width = np.nanmax(res.run.pos[res.certified_steps].width)
        print(f"{name:<16} certified {res.certified_steps:3d} of {a.horizon} steps, widest box there {width:.4f} m, "
              f"{res.seconds:.2f} s  ({as_domain(name).summary})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
