"""`certify verify` among several obstacles: the normalised disturbance weights and the flow field
over sets contain the env's at sampled points (zero tolerance), a planted wrong weight turns that
red, the observed obstacle over a set covers the env's pick, the torch port equals the env at
density 3, the out-of-reach rule needs every obstacle out of reach, and a short run at density 2
holds every sampled attacked flight."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from reach_port_check import assert_port_follows_env

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.reach import encounter
from certify.reach import flow_sets as F
from certify.reach.actor_bounds import ActorBounds
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval, Unbounded
from certify.reach.observed import nearest_candidates, observed_action
from certify.reach.scenario import Scenario
from envs import EnvConfig, UAVDeconflictionVectorEnv
from envs.flow_field import disturbance_weights, flow_velocity

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")
CFG = EnvConfig()
R = 1.5


def _as(kind: str, iv: Interval, sym: Symbols):
    return Aff.from_interval(iv, sym) if kind == "affine" else iv


def _scene(rng, n: int):
    """n obstacle centres within a few radii of a point outside all of them, their velocities,
    and that point: each obstacle's weight is far from 0 and 1 there."""
    while True:
        p = rng.uniform(2, 8, 3)
        centres = p + rng.normal(size=(n, 3)) * 2.5
        if np.all(np.linalg.norm(centres - p, axis=1) > R + 0.3):
            return centres, rng.normal(size=(n, 3)), p


@pytest.mark.parametrize("kind", ["interval", "affine"])
@pytest.mark.parametrize("n", [2, 3, 4])
def test_weights_contain_the_env_weights_at_sampled_points(kind, n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        lo = 1.0 + np.exp(rng.uniform(-6, 5, n))
        hi = lo * (1.0 + rng.uniform(0, 0.5, n))
        pts = lo + rng.random((500, n)) * (hi - lo)
        sym = Symbols()
        got = F.disturbance_weights([_as(kind, Interval(lo[i:i + 1], hi[i:i + 1]), sym) for i in range(n)])
        exact = disturbance_weights(pts)
        for i in range(n):
            assert np.all((got[i].lo <= exact[:, i]) & (exact[:, i] <= got[i].hi))
            assert got[i].lo >= -1e-12 and got[i].hi <= 1.0 + 1e-12  # within [0, 1], up to the outward rounding


def test_weights_hold_where_one_obstacle_is_touched_and_one_is_far():
    """Γ - 1 at the env's floor against Γ = 1e300: the exponent reaches about 718, past the cap."""
    lo, hi = np.array([1.0, 1e300]), np.array([1.0 + 1e-13, 1e300])
    got = F.disturbance_weights([Interval(lo[i:i + 1], hi[i:i + 1]) for i in range(2)])
    exact = disturbance_weights(np.array([[1.0 + 5e-14, 1e300]]))[0]
    assert all(got[i].lo[0] <= exact[i] <= got[i].hi[0] for i in range(2))
    assert got[0].lo[0] > 1 - 1e-12  # the touched obstacle takes all the weight


def _flow_trials(rng, n: int, kind: str, trials: int = 15):
    """(bounds, the env's flow at sampled points) on boxes among n obstacles."""
    goal = np.asarray(CFG.goal)
    for _ in range(trials):
        centres, vels, p = _scene(rng, n)
        w = 0.02 + 0.1 * rng.random()
        lo, hi = p - w * rng.random(3), p + w * rng.random(3)
        pts = lo + rng.random((400, 3)) * (hi - lo)
        plo = rng.uniform(0.1, 2.5, 3)
        phi = np.minimum(plo + rng.uniform(0, 0.5, 3), 3.0)
        params = plo + rng.random((len(pts), 3)) * (phi - plo)
        sym = Symbols()
        box = _as(kind, Interval(lo[None], hi[None]), sym)
        par = [_as(kind, Interval(plo[i:i + 1], phi[i:i + 1]), sym) for i in range(3)]
        try:
            b = F.flow_velocity(box, goal, centres, vels, *par, R, CFG)
        except Unbounded:
            continue
        exact = flow_velocity(pts, goal, np.broadcast_to(centres, (len(pts), n, 3)), np.broadcast_to(vels, (len(pts), n, 3)),
                              params[:, 0], params[:, 1], params[:, 2], np.full(3, R), 1.0, CFG.attraction,
                              CFG.upsilon, CFG.max_speed)  # fmt: skip
        yield b, exact


@pytest.mark.parametrize("kind", ["interval", "affine"])
@pytest.mark.parametrize("n", [2, 3, 4])
def test_flow_bounds_contain_the_env_field_among_several_obstacles(kind, n):
    checked = 0
    for b, exact in _flow_trials(np.random.default_rng(10 + n), n, kind):
        assert np.all((b.lo <= exact) & (exact <= b.hi))
        checked += 1
    assert checked >= 10


def test_a_planted_wrong_weight_turns_the_containment_red(monkeypatch):
    """The weights of the two-obstacle formula used for three (the third obstacle's pair factors
    dropped): a relaxation that is not a bound; the containment check must catch it."""
    real = F.disturbance_weights

    def planted(gammas):
        if len(gammas) < 3:
            return real(gammas)
        g = [(gm - 1.0).maximum(1e-12) for gm in gammas]
        return [(g[(n + 1) % 3] / (g[n] + g[(n + 1) % 3])).clip(0, 1) for n in range(3)]  # pairs only, unnormalised

    monkeypatch.setattr(F, "disturbance_weights", planted)
    escaped = sum(int(np.any((exact < b.lo) | (exact > b.hi))) for b, exact in _flow_trials(np.random.default_rng(13), 3, "interval"))
    assert escaped > 0


def test_the_observed_obstacle_over_a_set_covers_the_env_pick():
    rng = np.random.default_rng(3)
    for _ in range(40):
        centres = rng.uniform(0, 10, (3, 3))
        lo = rng.uniform(0, 10, (8, 3))
        hi = lo + rng.uniform(0, 2, (8, 3))
        cand = nearest_candidates(Interval(lo, hi), centres)
        pts = lo[:, None] + rng.random((8, 200, 3)) * (hi - lo)[:, None]
        pick = np.argmin(np.linalg.norm(pts[:, :, None] - centres, axis=-1), axis=-1)  # (8, 200)
        assert np.all(np.take_along_axis(cand, pick, axis=1))
    near = Interval(np.array([[0.0, 0.0, 0.0]]), np.array([[0.1, 0.1, 0.1]]))
    assert nearest_candidates(near, np.array([[0.0, 0.0, 1.0], [5.0, 5.0, 5.0]])).tolist() == [[True, False]]


def test_the_action_over_a_set_holds_the_policy_wherever_the_nearest_obstacle_switches():
    """Boxes straddling the plane equidistant from two obstacles: the env's actor sees one or the
    other; the bound must hold both (in interval and affine arithmetic)."""
    rng = np.random.default_rng(4)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    policy = NumpyPolicy(DDPG.actor)
    centres = np.array([[3.0, 3.0, 5.0], [3.0, 7.0, 5.0]])
    vels = np.array([[0.5, 0.0, 0.0], [-0.5, 0.2, 0.0]])
    lo = np.array([[2.9, 4.95, 4.9], [1.0, 1.0, 1.0], [6.0, 4.9, 5.0]])
    hi = lo + np.array([[0.1, 0.1, 0.1], [0.05, 0.05, 0.05], [0.08, 0.2, 0.08]])
    assert nearest_candidates(Interval(lo, hi), centres).sum(axis=1).tolist() == [2, 1, 2]
    goal = np.asarray(DDPG.env_config.goal)
    for kind in ("interval", "affine"):
        sym = Symbols()
        a = observed_action(bounds, _as(kind, Interval(lo, hi), sym), centres, vels, splits=1, domain=kind)
        for b in range(len(lo)):
            pts = lo[b] + rng.random((300, 3)) * (hi[b] - lo[b])
            j = np.argmin(np.linalg.norm(pts[:, None] - centres, axis=-1), axis=1)
            obs = np.concatenate([goal - pts, centres[j] - pts, vels[j]], axis=1)
            act = policy(obs)
            assert np.all((a.lo[b] <= act) & (act <= a.hi[b])), (kind, b)


def _scenario(patterns, horizon=40, beta=0.05, encounter_=False):
    cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": tuple(patterns), "num_obstacles": len(patterns),
                               "nearest_k": 1, "spoof_planner": True})  # fmt: skip
    H = cfg.max_steps if encounter_ else horizon
    return Scenario(cfg, patterns[0], (0.5, 2.5, 5.5), 0.05, beta, H, encounter=encounter_, others=tuple(patterns[1:]))


def test_the_torch_port_equals_the_env_among_three_obstacles():
    sc = _scenario((2, 5, 7), beta=0.3)
    env = UAVDeconflictionVectorEnv(16, config=sc.env)  # each row draws its obstacles' order
    env.reset(seed=1)
    assert_port_follows_env(sc, env, DDPG.actor, steps=60, seed=1, beta=0.3)


def test_out_of_reach_needs_every_obstacle_out_of_reach():
    box = Interval(np.zeros((1, 3)), np.full((1, 3), 0.1))
    far = np.array([50.0, 0.0, 0.0])
    near = np.array([4.0, 0.0, 0.0])
    ok_far, _, _ = encounter.clear_after(box, 0, np.tile(far, (11, 1, 1)), R, CFG.max_speed, CFG.dt, 10)
    track = np.stack([np.tile(far, (11, 1)), np.tile(near, (11, 1))], axis=1)  # (11, 2, 3)
    ok_both, _, clear = encounter.clear_after(box, 0, track, R, CFG.max_speed, CFG.dt, 10)
    assert ok_far[0] and not ok_both[0]
    _, _, clear_near = encounter.clear_after(box, 0, track[:, 1:], R, CFG.max_speed, CFG.dt, 10)
    np.testing.assert_array_equal(clear, clear_near)  # the nearest obstacle's bound


def test_scenario_refuses_a_scene_the_env_does_not_hold():
    sc = _scenario((1, 2))
    with pytest.raises(ValueError, match="num_obstacles"):
        Scenario(sc.env, 1, sc.start, 0.05, 0.05, 10, others=(2, 3))
    with pytest.raises(ValueError, match="distinct"):
        Scenario(sc.env, 1, sc.start, 0.05, 0.05, 10, others=(1,))
    assert sc.obstacles(0)[0].shape == (2, 3) and sc.replay()["reset_options"]["patterns"] == [1, 2]


@pytest.mark.slow
def test_a_run_at_density_two_holds_every_sampled_flight(tmp_path):
    """certify verify --density 2 end to end on a short horizon: the scene's obstacles are in
    verify.json and in the env the sampled attacks fly, and none leaves the certified boxes."""
    from certify.cli.main import main

    rc = main(["verify", "--policy", str(ROOT / "policies" / "ddpg"), "--patterns", "0", "--density", "2", "--horizon",
               "12", "--samples", "300", "--splits", "0", "--search-iterations", "5", "--quiet", "--out", str(tmp_path / "v")])  # fmt: skip
    doc = json.loads((tmp_path / "v" / "verify.json").read_text())
    r = doc["patterns"]["0"]
    assert rc == 0 and doc["density"] == 2 and r["obstacles"] == [0, 1]
    assert r["soundness"] == {"trajectories": 328, "outside_boxes": 0, "below_bound": 0}
    assert r["certified_steps"] >= 5


def test_clean_flights_are_the_envs_own_unattacked_flights_from_the_box_grid():
    """verify's clean flights (b = 0) start on the start box's 27 grid points and equal a flight
    the env makes from that start with no bias; at density 4 on scene 0 the DDPG reaches an
    obstacle without any attack (measured: every start, clearance <= -0.46), which a "violated"
    verdict must be able to say."""
    from certify.reach.sampling import clean_flights

    sc = _scenario((0, 1, 2, 3), horizon=60)
    out = clean_flights(sc, DDPG.actor)
    lo, hi = sc.start_box()
    assert out["starts"].shape == (27, 3) and not np.any(out["biases"])
    assert np.all((out["starts"] >= lo) & (out["starts"] <= hi)) and len({tuple(s) for s in out["starts"]}) == 27
    np.testing.assert_array_equal(out["positions"][:, 0], out["starts"])
    from envs.uav_env import UAVDeconflictionEnv

    i = 5  # the single env, placed by its reset options: a path independent of the batched one
    env = UAVDeconflictionEnv(config=sc.env)
    obs, _ = env.reset(seed=0, options={"start_position": out["starts"][i].tolist(), "patterns": [0, 1, 2, 3]})
    policy, clear = NumpyPolicy(DDPG.actor), []
    for _ in range(60):
        obs, _, term, trunc, info = env.step(policy(obs[None])[0])
        clear.append(float(info["clearance_true"]))
        if term or trunc:
            break
    # exact up to the single env's scalar arithmetic (NumpyPolicy's actions do not depend on the
    # batch); a wrong start or a bias moves the first step's clearance by 0.1
    np.testing.assert_allclose(out["clearances"][i, 1:len(clear) + 1], clear, rtol=0, atol=1e-9)
    assert np.all(np.nanmin(out["clearances"], axis=1) <= 0)
