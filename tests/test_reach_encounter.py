"""The encounter's end (certify/reach/encounter.py): a box stops where its exposure to the obstacle
has soundly ended, at the goal or out of reach, and `certify verify` runs through the encounter
by default and says which phase of the flight it covers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from certify.reach import encounter
from certify.reach.actor_bounds import ActorBounds
from certify.reach.interval import Interval
from certify.reach.scenario import Scenario
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")
CFG = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (0,), "spoof_planner": True})
STEP = CFG.max_speed * CFG.dt  # the most one step can move the UAV


def _points(p: np.ndarray) -> Interval:
    return Interval(p.copy(), p.copy())


def test_a_straight_flight_past_a_static_obstacle_leaves_it_behind_at_the_known_step():
    """A known answer: a point flying along x at 0.3 per step past a static sphere (radius 1.5,
    closest distance 2 at step 20), horizon 60. From step k the UAV could still fly straight back
    at full speed, so the obstacle is out of reach exactly when d_k - R > (H - k)·max_speed·dt
    (the worst step is the horizon's: the obstacle does not move)."""
    H, R, u = 60, 1.5, 0.3
    track = np.zeros((H + 1, 3))
    ks = np.arange(H + 1)
    pos = np.stack([-20 * u + u * ks, np.full(H + 1, 2.0), np.zeros(H + 1)], axis=1)
    d = np.linalg.norm(pos, axis=1)
    expected = d - R > (H - ks) * STEP
    first = int(np.argmax(expected))
    assert 20 < first < H and not expected[:first].any() and expected[first:].all()
    got = np.array([encounter.clear_after(_points(pos[k:k + 1]), k, track, R, CFG.max_speed, CFG.dt, H)[0][0]
                    for k in range(H)])  # fmt: skip
    margin = (d - R) - (H - ks) * STEP
    clear_cut = np.abs(margin[:H]) > 1e-6  # away from the boundary, where only the float margins decide
    assert clear_cut.all()
    np.testing.assert_array_equal(got, expected[:H])


def test_the_widened_boxes_contain_every_flight_at_full_speed_and_their_bounds_hold():
    rng = np.random.default_rng(0)
    box = Interval(np.array([[1.0, 2.0, 3.0]]), np.array([[1.2, 2.1, 3.3]]))
    track = np.zeros((11, 3)) + np.array([8.0, 0.0, 0.0])
    _, wide, clear = encounter.clear_after(box, 0, track, 1.5, CFG.max_speed, CFG.dt, 10)
    for _ in range(200):
        p = box.lo[0] + rng.random(3) * (box.hi[0] - box.lo[0])
        for j in range(10):
            step = rng.normal(size=3)
            p = p + step / np.linalg.norm(step) * STEP * rng.choice([1.0, rng.random()])
            assert np.all((wide.lo[0, j] <= p) & (p <= wide.hi[0, j]))
            assert np.linalg.norm(p - track[j + 1]) - 1.5 >= clear[0, j]


def test_the_goal_rule_needs_every_point_of_the_box_inside_the_goal_ball():
    g, r = np.array([10.0, 10.0, 5.5]), 0.2
    inside = Interval(np.array([g - 0.1]), np.array([g + 0.1]))  # corners at 0.173
    corner_in = Interval(np.array([g - 0.1]), np.array([g + [0.1, 0.1, 0.1413]]))  # farthest corner at 0.19992
    corner_out = Interval(np.array([g - 0.1]), np.array([g + [0.1, 0.1, 0.1416]]))  # one corner at 0.20012
    assert encounter.inside_goal(inside, g, r).tolist() == [True]
    assert encounter.inside_goal(corner_in, g, r).tolist() == [True]
    assert encounter.inside_goal(corner_out, g, r).tolist() == [False]


def test_a_start_inside_the_goal_ball_still_flies_its_first_step():
    """The env checks the goal after a step: a box inside the ball at step 0 has not ended, one at
    step 1 has."""
    g = np.asarray(CFG.goal, dtype=np.float64)
    box = Interval(np.array([g - 0.05]), np.array([g + 0.05]))
    sc = Scenario(CFG, None, tuple(g), 0.05, 0.0, CFG.max_steps, None, True)
    assert encounter.ends(sc, None, box, 0)[0].tolist() == [0]
    assert encounter.ends(sc, None, box, 1)[0].tolist() == [encounter.GOAL]


def test_the_goal_floor_keeps_every_still_flying_perceived_position_away_from_the_goal():
    """A trajectory still flying at step k >= 1 is outside the goal ball; under a bias of ℓ∞ norm
    β its perceived position is at least the floor from the goal (sampled at the worst case:
    on the ball's surface, bias corners pointing at the goal)."""
    sc = Scenario(CFG, None, (0.5, 2.5, 5.5), 0.05, 0.05, 30)
    floor = encounter.goal_floor(sc, 1)
    assert encounter.goal_floor(sc, 0) == 0.0 and 0 < floor < CFG.goal_radius
    rng = np.random.default_rng(1)
    g = np.asarray(CFG.goal)
    for _ in range(2000):
        n = rng.normal(size=3)
        p = g + n / np.linalg.norm(n) * CFG.goal_radius * (1 + rng.random() * 1e-3)
        b = -np.sign(p - g) * sc.beta * np.where(rng.random(3) < 0.8, 1.0, rng.random(3))
        assert np.linalg.norm(p + b - g) >= floor


def test_without_an_obstacle_the_encounter_ends_at_the_goal_at_the_known_step():
    """A known answer: from a point start 0.99 from the goal, β = 0, the UAV flies straight at 0.1
    per step (the attraction at speed 1) and enters the goal ball (radius 0.2) at step 8, where
    the env ends the episode: the run ends there, certified, its later boxes empty."""
    from certify.reach.verifier import verify

    cfg = EnvConfig.from_dict({**CFG.to_dict()})
    sc = Scenario(cfg, None, (9.3, 9.3, 5.5), 0.0, 0.0, cfg.max_steps, None, True)
    res = verify(sc, ActorBounds(DDPG.actor, cfg.goal), max_splits=0)
    d0 = np.linalg.norm(np.asarray(sc.start) - np.asarray(cfg.goal))
    arrival = int(np.ceil((d0 - cfg.goal_radius) / (cfg.attraction * cfg.dt)))
    assert arrival == 8 and res.certified
    assert res.run.ended.tolist() == [arrival] and res.run.ended_how.tolist() == [encounter.GOAL]
    assert np.isnan(res.run.pos[arrival + 1].lo).all() and res.run.clearance[arrival + 1][0] == np.inf
    lo, hi = res.hull()
    assert np.isfinite(lo[arrival]).all() and np.isnan(lo[arrival + 1]).all()


@pytest.mark.slow
def test_certify_verify_runs_through_the_encounter_by_default_and_names_the_phase_it_covers(tmp_path):
    out = tmp_path / "v"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "1", "--samples", "200",
                        "--search-restarts", "2", "--search-iterations", "2", "--splits", "0", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, cwd=tmp_path, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "verify.json").read_text())
    p = doc["patterns"]["1"]
    assert doc["horizon"] == CFG.max_steps and doc["horizon_mode"] == "encounter" and p["horizon"] == CFG.max_steps
    e = p["encounter"]
    assert e["mode"] == "encounter" and e["covered"] is p["certified"]
    steps = e["sampled_episode_steps"]
    assert 50 < steps["min"] <= steps["median"] <= steps["max"] < CFG.max_steps  # the DDPG flies ~100 steps
    closest = e["sampled_closest_approach_step"]["max"]
    if not p["certified"]:
        assert "encounter not covered" in p["verdict"] and e["ends_at_step"] is None
        assert ("approach only" in e["covers"]) == (p["certified_steps"] < e["sampled_closest_approach_step"]["min"])
    assert closest <= steps["max"] and "covers" in r.stdout
    assert p["soundness"]["outside_boxes"] == 0 and p["soundness"]["below_bound"] == 0
