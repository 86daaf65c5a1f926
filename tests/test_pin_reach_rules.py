"""Pins of the rules that end or cap a reachable set, at their boundary steps and where they bind on
part of a box, and of the float margins, by what removing them would let through:
- the out-of-reach rule checks every step through the horizon's own (a conflict at step H only
  keeps the box exposed);
- a box that fails at step H is neither certified nor left unsplit (verify and verify_tree);
- the speed clip over a box whose speed range straddles max_speed holds the env's clipped field;
- the float32 evaluation margin covers what the env's float32 actor computes on a point box,
  where CROWN's bound is tight and only the margin separates the two."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.reach import encounter
from certify.reach import flow_sets as F
from certify.reach.actor_bounds import ActorBounds
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval, Unbounded
from certify.reach.scenario import Scenario
from envs import EnvConfig
from envs.flow_field import flow_velocity

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")
CFG = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (0,), "spoof_planner": True})
STEP = CFG.max_speed * CFG.dt
R = 1.5


def _point(p) -> Interval:
    p = np.asarray(p, dtype=np.float64)[None]
    return Interval(p.copy(), p.copy())


# ---- the out-of-reach rule at its last step ---------------------------------------------------------


@pytest.mark.parametrize("k", [0, 3, 9])
def test_a_conflict_reachable_only_at_the_horizon_step_keeps_the_box_exposed(k):
    """The obstacle is far at every step but the horizon's, where it comes within reach of a UAV at
    the origin by 0.05: out of reach must be False, and only the last clearance bound negative."""
    H = 10
    track = np.tile([100.0, 0.0, 0.0], (H + 1, 1))
    reach_H = (H - k) * STEP
    track[H] = [R + reach_H - 0.05, 0.0, 0.0]
    ok, wide, clear = encounter.clear_after(_point([0.0, 0.0, 0.0]), k, track, R, CFG.max_speed, CFG.dt, H)
    assert not ok[0]
    assert clear.shape == (1, H - k) and clear[0, -1] < 0 and np.all(clear[0, :-1] > 0)
    assert wide.lo.shape == (1, H - k, 3)
    track[H] = [R + reach_H + 0.05, 0.0, 0.0]  # just out of reach at the horizon too: now it has ended
    assert encounter.clear_after(_point([0.0, 0.0, 0.0]), k, track, R, CFG.max_speed, CFG.dt, H)[0][0]


def test_a_conflict_reachable_only_at_the_first_step_keeps_the_box_exposed():
    H, k = 10, 4
    track = np.tile([100.0, 0.0, 0.0], (H + 1, 1))
    track[k + 1] = [R + STEP - 0.01, 0.0, 0.0]
    ok, _, clear = encounter.clear_after(_point([0.0, 0.0, 0.0]), k, track, R, CFG.max_speed, CFG.dt, H)
    assert not ok[0] and clear[0, 0] < 0 and np.all(clear[0, 1:] > 0)


def test_an_ended_box_fills_every_later_step_through_the_horizon():
    sc = Scenario(CFG, 0, (0.5, 2.5, 5.5), 0.05, 0.05, CFG.max_steps, None, True)
    H = sc.horizon
    ends = encounter.Ends(sc, 2)
    far = Interval(np.array([[1000.0, 1000.0, 1000.0], [0.4, 2.4, 5.4]]), np.array([[1000.1, 1000.1, 1000.1], [0.6, 2.6, 5.6]]))
    k = 5
    ends.check(far, np.array([True, False]), k)
    assert ends.how.tolist() == [encounter.OUT_OF_REACH, 0] and ends.ended.tolist() == [k, -1]
    out_pos = [Interval(np.full((2, 3), np.nan), np.full((2, 3), np.nan)) for _ in range(H + 1)]
    out_clear = [np.full(2, -np.inf) for _ in range(H + 1)]
    ends.fill(out_pos, out_clear)
    for j in range(k + 1, H + 1):  # the horizon's step included
        assert np.isfinite(out_pos[j].lo[0]).all() and out_clear[j][0] > 0
        assert np.all(out_pos[j].lo[0] <= far.lo[0] - (j - k) * STEP + 1e-9)
    assert np.isnan(out_pos[H].lo[1]).all()


def test_a_start_box_inside_the_goal_ball_is_not_ended_by_the_goal_rule_at_the_start():
    # the env checks the goal after each step, never at reset: a start inside the ball still flies
    # its first step, so the verifier may not end the box there (verifier.py passes step 0)
    from certify.reach.verifier import verify

    bounds = ActorBounds(DDPG.actor, CFG.goal)
    v = verify(Scenario(CFG, 0, tuple(CFG.goal), 0.05, 0.05, 5), bounds, max_splits=0)
    assert not v.certified
    assert v.run.ended_how[0] != encounter.GOAL or v.run.ended[0] >= 1


# ---- a box failing at the last step -------------------------------------------------------------------


@pytest.fixture(scope="module")
def fails_at_13():
    """DDPG, pattern 0, β = 0.05, ±0.05: the one unsplit box fails at step 13 (measured)."""
    bounds = ActorBounds(DDPG.actor, CFG.goal)
    from certify.reach.verifier import verify

    probe = verify(Scenario(CFG, 0, (0.5, 2.5, 5.5), 0.05, 0.05, 20), bounds, max_splits=0)
    H = int(probe.run.fail[0])
    assert 2 <= H <= 20
    return Scenario(CFG, 0, (0.5, 2.5, 5.5), 0.05, 0.05, H), bounds


@pytest.mark.parametrize("which", ["verify", pytest.param("verify_tree", marks=pytest.mark.slow)])  # tree: 12 s
def test_a_box_failing_at_the_horizon_step_is_not_certified_and_is_split(fails_at_13, which):
    from certify.reach.tree import verify_tree
    from certify.reach.verifier import verify

    sc, bounds = fails_at_13
    run = verify if which == "verify" else verify_tree
    H = sc.horizon
    unsplit = run(sc, bounds, max_splits=0)
    assert not unsplit.certified and unsplit.certified_steps == H - 1
    assert int(unsplit.run.fail.min()) == H and unsplit.reasons
    split = run(sc, bounds, max_splits=1)
    assert split.splits == 1  # the failing box was split, not kept
    assert split.certified == bool(np.all(split.run.fail > H)) and split.boxes_lo.shape[0] >= 2
    if which == "verify":  # one step shorter, the same box is certified for every step
        shorter = run(dataclasses.replace(sc, horizon=H - 1), bounds, max_splits=0)
        assert shorter.certified and shorter.certified_steps == H - 1


# ---- the speed clip where it binds on part of a box -----------------------------------------------------


@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_the_speed_clip_holds_the_envs_field_where_the_cap_straddles_the_box(kind):
    """max_speed set between the least and the largest unclipped speed over each box: the env clips
    some of the box's points and not others, and the bounds hold every clipped point."""
    rng = np.random.default_rng(7)
    goal = np.asarray(CFG.goal)
    checked = 0
    for _ in range(30):
        p = rng.uniform(1, 8, 3)
        centre = p + rng.normal(size=3) * 2.5
        w = 0.05 + 0.3 * rng.random()
        if np.linalg.norm(centre - p) < R + 0.3 + 2 * w:  # the box's corners stay off the sphere
            continue
        vel = rng.normal(size=3)
        lo, hi = p - w, p + w
        pts = lo + rng.random((600, 3)) * (hi - lo)
        params = np.array([1.0, 1.5, 0.5])
        raw = flow_velocity(pts, goal, np.broadcast_to(centre, (600, 1, 3)), np.broadcast_to(vel, (600, 1, 3)),
                            np.full(600, params[0]), np.full(600, params[1]), np.full(600, params[2]), np.full(3, R), 1.0,
                            CFG.attraction, CFG.upsilon, np.inf)  # fmt: skip
        speed = np.linalg.norm(raw, axis=1)
        cap = float(np.median(speed))
        if not speed.min() < cap < speed.max():
            continue
        cfg = dataclasses.replace(CFG, max_speed=cap)
        sym = Symbols()
        box = Interval(lo[None], hi[None]) if kind == "interval" else Aff.from_interval(Interval(lo[None], hi[None]), sym)
        par = [Interval(np.array([v]), np.array([v])) for v in params]
        if kind == "affine":
            par = [Aff.from_interval(q, sym) for q in par]
        try:
            b = F.flow_velocity(box, goal, centre, vel, *par, R, cfg)
        except Unbounded:
            continue
        clipped = flow_velocity(pts, goal, np.broadcast_to(centre, (600, 1, 3)), np.broadcast_to(vel, (600, 1, 3)),
                                np.full(600, params[0]), np.full(600, params[1]), np.full(600, params[2]), np.full(3, R), 1.0,
                                CFG.attraction, CFG.upsilon, cap)  # fmt: skip
        assert np.all((b.lo <= clipped) & (clipped <= b.hi))
        assert np.any(np.abs(clipped - raw) > 1e-9)  # the clip did bind on part of the box
        checked += 1
    assert checked >= 10


# ---- the float32 evaluation margin ----------------------------------------------------------------------


def _pre_tanh(actor, obs: np.ndarray, dtype) -> np.ndarray:
    """The actor's pre-tanh output as NumpyPolicy's float32 forward pass computes it (dtype
    float32) or in float64 (a float64 copy of the weights)."""
    import copy

    import torch

    net = actor if dtype == torch.float32 else copy.deepcopy(actor).double()
    with torch.no_grad():
        x = torch.as_tensor(obs, dtype=dtype)
        z = (x - net.normalizer.mean.to(dtype)) / net.normalizer.std.to(dtype)
        for m in list(net.body.children())[:-1]:
            z = m(z)
    return z.double().numpy()


def _point_cases(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        p = rng.uniform(0, 10, 3)
        centre, vel = rng.uniform(0, 10, 3), rng.normal(size=3)
        obs = np.concatenate([np.asarray(CFG.goal) - p, centre - p, vel])[None]
        yield p, centre, vel, obs


def test_the_actor_bounds_on_point_boxes_hold_the_envs_float32_action_and_need_the_margin_to(monkeypatch):
    """On a point box CROWN is exact up to float64 rounding, so only the float32 margin separates
    the certified action from the env's float32 one (NumpyPolicy): with it every action is inside;
    with it removed some fall outside (the margin is what the containment rests on)."""
    import torch

    bounds = ActorBounds(DDPG.actor, CFG.goal)
    policy = NumpyPolicy(DDPG.actor)
    cases = list(_point_cases(60, 3))
    for p, centre, vel, obs in cases:
        a = bounds.affine(Aff.from_interval(_point(p), Symbols()), centre, vel)
        act = policy(obs)[0]
        assert np.all((a.lo[0] <= act) & (act <= a.hi[0])), (a.lo, act, a.hi)
    monkeypatch.setattr(bounds, "float32_margin", lambda pos, c, v: np.zeros((pos.lo.shape[0], 3)))
    monkeypatch.setattr(bounds, "tanh_margin", 0.0)
    escaped = 0
    for p, centre, vel, obs in cases:
        a = bounds.affine(Aff.from_interval(_point(p), Symbols()), centre, vel)
        pre32 = _pre_tanh(DDPG.actor, obs, torch.float32)[0]
        escaped += int(np.any((np.tanh(pre32) < a.lo[0]) | (np.tanh(pre32) > a.hi[0])))
    assert escaped > 0


def test_the_float32_margin_bounds_the_float32_pre_tanh_error_over_a_box():
    """|pre-tanh in float32 - in float64| at points of a box <= the margin over that box."""
    import torch

    bounds = ActorBounds(DDPG.actor, CFG.goal)
    rng = np.random.default_rng(5)
    for p, centre, vel, _ in _point_cases(30, 6):
        w = rng.uniform(0, 0.05)
        margin = bounds.float32_margin(Interval((p - w)[None], (p + w)[None]), centre, vel)[0]
        pts = p + (rng.random((200, 3)) * 2 - 1) * w
        obs = np.concatenate([np.asarray(CFG.goal) - pts, centre - pts, np.broadcast_to(vel, pts.shape)], axis=1)
        err = np.abs(_pre_tanh(DDPG.actor, obs, torch.float32) - _pre_tanh(DDPG.actor, obs, torch.float64)).max(axis=0)
        assert np.all(err <= margin) and np.all(margin > 0)
