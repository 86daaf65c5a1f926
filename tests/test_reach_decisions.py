"""The verifiers' own decisions (certify/reach/verifier.py `verify`, certify/reach/tree.py
`verify_tree`), with the clearance bound scripted step by step, so each rule is tested at its
boundary: a bound a hair below 0 fails the box at that step (at the start too), a bound above 0
keeps it; a row is propagated through the horizon's own step before it counts as certified; the
certified horizon is that of the worst leaf; and the bound is the nearest obstacle's. The set
propagation itself runs for real (no obstacle in the field: a few ms a step)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from certify.reach import tree as T
from certify.reach import verifier as V
from certify.reach.actor_bounds import ActorBounds
from certify.reach.interval import Interval
from certify.reach.scenario import Scenario
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")
CFG = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (0,), "spoof_planner": True})
BOUNDS = ActorBounds(DDPG.actor, CFG.goal)
RUNS = {"verify": V.verify, "verify_tree": T.verify_tree}


def _scripted(monkeypatch, script: list[float]):
    """clearance_lower(sc, box, k) -> script[k] for every box (both verifiers' name for it)."""

    def fake(sc, box, k):
        return np.full(box.lo.shape[0], script[k])

    monkeypatch.setattr(V, "clearance_lower", fake)
    monkeypatch.setattr(T, "clearance_lower", fake)


def _run(which: str, H: int):
    return RUNS[which](Scenario(CFG, None, (0.5, 2.5, 5.5), 0.05, 0.05, H), BOUNDS, max_splits=0)


@pytest.mark.parametrize("which", RUNS)
@pytest.mark.parametrize("at", [1, 2, 3])
def test_a_clearance_bound_just_below_zero_fails_the_box_at_that_step(monkeypatch, which, at):
    script = [1.0, 0.9, 0.8, 0.7]
    script[at] = -1e-9
    _scripted(monkeypatch, script)
    v = _run(which, 3)
    assert not v.certified and v.certified_steps == at - 1 and int(v.run.fail.min()) == at
    assert all(v.run.clearance[k].min() > 0 for k in range(at))  # what is claimed before it holds


@pytest.mark.parametrize("which", RUNS)
def test_a_start_box_whose_bound_is_just_below_zero_fails_at_step_zero(monkeypatch, which):
    _scripted(monkeypatch, [-1e-9, 1.0, 1.0, 1.0])
    v = _run(which, 3)
    assert not v.certified and v.certified_steps == -1 and int(v.run.fail.min()) == 0


@pytest.mark.parametrize("which", RUNS)
def test_a_certified_box_is_propagated_through_the_horizons_own_step(monkeypatch, which):
    script = [1.0, 0.9, 0.8, 0.7]
    _scripted(monkeypatch, script)
    v = _run(which, 3)
    assert v.certified and v.certified_steps == 3
    for k in range(4):  # every step's box is there, with its own bound, the last one included
        assert np.all(np.isfinite(v.run.pos[k].lo)) and np.all(np.isfinite(v.run.pos[k].hi)), k
        assert v.run.clearance[k].min() == script[k], k


def test_the_trees_certified_horizon_is_its_worst_leafs():
    """verify_tree's result from its leaves: certified through the step before the earliest
    failure among them, whatever the order of the leaves."""
    sc = Scenario(CFG, None, (0.5, 2.5, 5.5), 0.05, 0.05, 10)
    box = (np.zeros(3), np.ones(3), 1.0)

    def leaf(fail: int):
        steps = min(fail, sc.horizon + 1)
        return T._Row(steps - 1, [box] * steps, [None] * steps), fail, "" if fail > sc.horizon else "scripted"

    for fails in ([11, 6, 11], [6, 11], [11, 11, 3, 8]):
        v = T._result([leaf(f) for f in fails], sc.horizon, 0, 0.0, sc, None)
        assert v.certified_steps == min(fails) - 1 and not v.certified
    v = T._result([leaf(11), leaf(11)], sc.horizon, 0, 0.0, sc, None)
    assert v.certified and v.certified_steps == sc.horizon


def test_the_clearance_bound_is_the_nearest_obstacles():
    cfg = EnvConfig.from_dict({**CFG.to_dict(), "patterns": (0, 6), "num_obstacles": 2})
    sc = Scenario(cfg, 0, (0.5, 2.5, 5.5), 0.05, 0.05, 10, others=(6,))
    rng = np.random.default_rng(0)
    for k in (0, 4, 9):
        centres, _ = sc.obstacles(k)
        lo = rng.uniform(0, 10, (20, 3))
        box = Interval(lo, lo + 0.1)
        got = V.clearance_lower(sc, box, k)
        nearest = [
            np.linalg.norm(np.maximum(np.maximum(box.lo - c, c - box.hi), 0.0), axis=1) - sc.radius for c in centres
        ]  # fmt: skip  (the exact least distance from a box to a point)
        assert np.all(got <= np.min(nearest, axis=0) + 1e-12)
        assert np.all(got >= np.min(nearest, axis=0) - 1e-9)


def test_an_out_of_reach_rows_later_boxes_and_bounds_are_the_rules_own_step_by_step():
    """A row whose exposure ends out of reach keeps, for each later step, the widened box of that
    step and its own clearance bound (they shrink as the obstacle comes nearer), not one step's."""
    from certify.reach import encounter

    H, k = 12, 7
    sc = Scenario(CFG, 0, (0.5, 2.5, 5.5), 0.05, 0.05, H)
    track = np.zeros((H + 1, 1, 3))
    track[:, 0, 0] = 40.0 - 2.0 * np.arange(H + 1)  # coming nearer, out of reach to the end
    box = (np.zeros(3), np.full(3, 0.1), 1.0)
    row = T._Row(k, [box] * (k + 1), [None] * (k + 1))
    assert T._ended(sc, track, row) and row.how == encounter.OUT_OF_REACH
    ok, wide, clear = encounter.clear_after(Interval(box[0][None], box[1][None]), k, track, sc.radius, CFG.max_speed,
                                            CFG.dt, H)  # fmt: skip
    assert ok[0] and len(row.later) == H - k
    for j, (lo, hi, c) in enumerate(row.later):
        np.testing.assert_array_equal(lo, wide.lo[0, j])
        np.testing.assert_array_equal(hi, wide.hi[0, j])
        assert c == clear[0, j] > 0
    assert row.later[-1][2] < row.later[0][2]  # the bounds differ from step to step
