"""The pieced step of `certify verify` (certify.reach.pieces) and the row-wise kinematic limits:
the joined step contains the env's own step at sampled points of the symbols it keeps (its
dependencies, not only its range, with zero tolerance), the pieces cover their box, the join is
tighter than the unsplit step where the regime switches, and a row's limits do not depend on the
rows beside it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.reach import step_interval as S
from certify.reach.actor_bounds import ActorBounds
from certify.reach.affine import Aff, Symbols
from certify.reach.domains.affine_forms import KEEP_SYMBOLS
from certify.reach.interval import Interval
from certify.reach.order_reduction import reduce_order
from certify.reach.pieces import narrower, piece_boxes, pieced_step
from certify.reach.scenario import Scenario
from certify.reach.verifier import displacement, step_sets
from envs import EnvConfig
from envs.flow_field import flow_velocity, limit_step

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")


def _scenario(pattern: int, horizon: int = 20) -> Scenario:
    cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (pattern,), "spoof_planner": True})
    return Scenario(cfg, pattern, (0.5, 2.5, 5.5), 0.05, 0.05, horizon)


def _state_at(sc: Scenario, bounds: ActorBounds, k: int):
    """The affine state (position, previous displacement) after k steps from the start box."""
    lo, hi = sc.start_box()
    pos, prev = Aff.from_interval(Interval(lo[None].astype(float), hi[None].astype(float)), Symbols()), None
    for j in range(k):
        nxt, st = step_sets(sc, bounds, pos, prev, j, pieces=0)
        pos, prev = reduce_order([nxt, st], KEEP_SYMBOLS)
    return pos, prev


def _env_step(sc: Scenario, perceived: np.ndarray, prev: np.ndarray, k: int) -> np.ndarray:
    """The env's own limited displacement (N, 3) at perceived positions and previous steps."""
    cfg = sc.env
    centre, vel = sc.obstacle(k)
    goal = np.asarray(cfg.goal, dtype=np.float64)
    N = len(perceived)
    obs = np.concatenate([goal - perceived, centre - perceived, np.broadcast_to(vel, (N, 3))], 1)
    a = NumpyPolicy(DDPG.actor)(obs).astype(np.float64)
    params = cfg.action_low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (cfg.action_high - cfg.action_low)
    v = flow_velocity(perceived, goal, np.broadcast_to(centre, (N, 1, 3)), np.broadcast_to(vel, (N, 1, 3)),
                      params[:, 0], params[:, 1], params[:, 2], np.full(3, sc.radius), 1.0, cfg.attraction,
                      cfg.upsilon, cfg.max_speed)  # fmt: skip
    return limit_step(v * cfg.dt, prev, np.ones(N, bool), cfg.climb_angle_min, cfg.climb_angle_max, True,
                      cfg.max_turn_per_step, cfg.max_climb_change_per_step)  # fmt: skip


@pytest.mark.parametrize("m, m_prev", [(4, 1), (3, 2)])
def test_the_joined_step_contains_the_env_step_at_every_sampled_symbol_point(m, m_prev):
    """At the regime switch of pattern 0 (step 10: θ leaves saturation, the climb and turn limits
    bind on part of the set), for symbol values ε of the state: the env's step at the perceived
    position and previous displacement that ε gives lies within the joined step's value at ε
    plus the radius of its own fresh symbols and error. Zero tolerance."""
    sc = _scenario(0)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    pos, prev = _state_at(sc, bounds, 9)
    bias = Aff.from_interval(Interval(np.full((1, 3), -sc.beta), np.full((1, 3), sc.beta)), pos.sym)
    perceived = pos + bias
    n0 = pos.sym.n
    joined = pieced_step(lambda p, q: displacement(sc, bounds, p, q, 9, actor_splits=1), perceived, prev, m, m_prev)
    G = joined._pad(joined.sym.n)[0]
    rest = np.abs(G[:, n0:]).sum(axis=1) + joined.d[0]
    rng = np.random.default_rng(m)
    eps = rng.uniform(-1, 1, (4000, n0))
    eps[:2000] = np.sign(eps[:2000])  # the corners, where the extreme steps lie
    p_true = perceived.c[0] + eps @ perceived._pad(n0)[0].T
    q_true = prev.c[0] + eps @ prev._pad(n0)[0].T
    exact = _env_step(sc, p_true, q_true, 9)
    value = joined.c[0] + eps @ G[:, :n0].T
    assert np.all(np.abs(exact - value) <= rest)
    moved = exact - q_true  # the limits bind on part of the sampled set: the test is at the switch
    assert np.ptp(np.linalg.norm(moved, axis=1)) > 1e-3


@pytest.mark.slow
def test_the_join_is_tighter_than_the_unsplit_step_at_the_regime_switch():
    """What the pieces are for: at pattern 0's switch the unsplit affine step is several times
    the sampled spread; the joined one must be narrower in every coordinate, and step_sets keeps
    the narrower."""
    sc = _scenario(0)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    pos, prev = _state_at(sc, bounds, 9)
    bias = Aff.from_interval(Interval(np.full((1, 3), -sc.beta), np.full((1, 3), sc.beta)), pos.sym)
    perceived = pos + bias
    direct = displacement(sc, bounds, perceived, prev, 9)
    joined = pieced_step(lambda p, q: displacement(sc, bounds, p, q, 9, actor_splits=1), perceived, prev, 4, 1)
    assert np.all(joined.rad < 0.6 * direct.rad)
    both = narrower(direct, joined)
    np.testing.assert_array_equal(both.rad, np.minimum(direct.rad, joined.rad))
    _, used = step_sets(sc, bounds, pos, prev, 9, pieces=4)
    assert np.all(used.rad <= joined.rad * (1 + 1e-9))  # rad's own rounding factor grows with the symbol count


def test_the_pieces_cover_their_box_and_share_their_edges():
    rng = np.random.default_rng(5)
    lo = rng.normal(size=(3, 3))
    box = Interval(lo, lo + rng.uniform(1e-3, 1.0, (3, 3)))
    for m in (1, 2, 5):
        p = piece_boxes(box, m)
        assert p.lo.shape == (3 * m**3, 3)
        for b in range(3):
            mine = p[b * m**3:(b + 1) * m**3]
            x = box.lo[b] + rng.random((3000, 3)) * (box.hi[b] - box.lo[b])
            x[:8] = [[box.lo[b][i] if (c >> i) & 1 else box.hi[b][i] for i in range(3)] for c in range(8)]
            inside = np.all((x[:, None] >= mine.lo[None]) & (x[:, None] <= mine.hi[None]), axis=2)
            assert inside.any(axis=1).all()
            assert np.all(mine.lo >= box.lo[b]) and np.all(mine.hi <= box.hi[b])


def test_a_rows_limits_do_not_depend_on_the_rows_beside_it():
    """limits_inactive decides per row: a row where no limit can bind keeps its step exactly (the
    identity), however the other rows of its batch are, and each row's bound equals its bound
    alone."""
    cfg = EnvConfig()
    prev = np.array([[0.07, 0.1, 0.02], [0.07, 0.1, 0.02]])
    step = np.array([[0.071, 0.1, 0.021], [0.1, 0.02, 0.09]])  # row 1 turns and climbs past the limits
    w = 0.001
    for kind in ("interval", "affine"):
        s_iv, p_iv = Interval(step - w, step + w), Interval(prev - w, prev + w)
        if kind == "affine":
            sym = Symbols()
            s_iv, p_iv = Aff.from_interval(s_iv, sym), Aff.from_interval(p_iv, sym)
        assert S.limits_inactive(s_iv, p_iv, cfg).tolist() == [True, False]
        both = S.limit_step(s_iv, p_iv, cfg)
        _same(both[0:1], s_iv[0:1])
        for r in range(2):
            _same(S.limit_step(s_iv[r:r + 1], p_iv[r:r + 1], cfg), both[r:r + 1])


def _same(a, b) -> None:
    """The same set: equal bounds (Intervals), or, for affine values, the same centre, total
    coefficient and error up to the rounding of sums over a different number of symbol columns
    (a batch allocates more symbols; a batch-level decision would differ by far more)."""
    if isinstance(a, Aff):
        n = max(a.sym.n, b.sym.n)
        for x, y in ((a.c, b.c), (a.d, b.d), (np.abs(a._pad(n)).sum(-1), np.abs(b._pad(n)).sum(-1))):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-300)
        return
    np.testing.assert_array_equal(a.lo, b.lo)
    np.testing.assert_array_equal(a.hi, b.hi)


@pytest.mark.slow
def test_the_offline_curad_policy_is_certified_for_fifty_steps_and_ten_thousand_attacks_agree():
    """A certified scenario end to end: the offline CurAd policy (policies/curad_offline, the
    shipped CurAd of earlier releases), pattern 1, start box ±0.05, β = 0.05, H = 50 is certified
    (every start, every bias sequence), and 10,000 attacked trajectories flown by the env lie
    inside the boxes and above the clearance bound at every one of the 50 steps (zero
    tolerance). (The online CurAd is certified for 10 steps of this scenario only: at step 11 its
    bound admits a zero horizontal displacement.)"""
    from certify.reach.sampling import sampled
    from certify.reach.verifier import verify

    curad = load_policy(ROOT / "policies" / "curad_offline")
    cfg = EnvConfig.from_dict({**curad.env_config.to_dict(), "patterns": (1,), "spoof_planner": True})
    sc = Scenario(cfg, 1, (0.5, 2.5, 5.5), 0.05, 0.05, 50)
    res = verify(sc, ActorBounds(curad.actor, cfg.goal), max_splits=0)
    assert res.certified
    s = sampled(sc, curad.actor, 10_000, seed=3)
    bound = res.clearance_bound()
    assert np.all(bound > 0)
    for k in range(51):
        box = res.run.pos[k]
        x = s["positions"][:, k]
        live = ~np.isnan(x).any(axis=1)
        assert np.all((x[live] >= box.lo[0]) & (x[live] <= box.hi[0])), k
        assert np.all(s["clearances"][live, k] >= bound[k]), k


def test_the_join_covers_a_piecewise_affine_map_at_the_corners_of_its_pieces():
    """The join's own error term, checked where nothing else can hide a missing part of it: a
    step that is exactly affine on each piece, with a different slope and offset per piece (no
    relaxation error, R_j = 0), so the joined value at a symbol point must come within d* of the
    piece's exact value there; the extremes sit at the pieces' corners, sampled just inside."""
    m = 3
    sym = Symbols()
    perceived = Aff.from_interval(Interval(np.zeros((1, 3)), np.ones((1, 3))), sym)
    n0 = sym.n
    slope = np.array([[1.0, 0.2, -0.5], [0.3, -1.0, 0.4], [-0.2, 0.6, 2.0]])

    def law(centre: np.ndarray):
        """(gain (3,), offset (3,)) of the piece with this centre."""
        return 1.0 + np.sin(7.0 * centre.sum()) * np.array([0.5, -0.8, 0.3]), np.cos(5.0 * centre)

    def displacement(p: Aff, _prev):
        gain, off = zip(*[law(c) for c in p.c], strict=True)
        gain, off = np.array(gain), np.array(off)
        parts = []
        for o in range(3):
            v = p[:, 0].scale(slope[o, 0] * gain[:, o]) + p[:, 1].scale(slope[o, 1] * gain[:, o])
            parts.append(v + p[:, 2].scale(slope[o, 2] * gain[:, o]) + off[:, o])
        from certify.reach.affine import stack

        return stack(parts)

    joined = pieced_step(displacement, perceived, None, m, 1)
    G = joined._pad(joined.sym.n)[0]
    rest = np.abs(G[:, n0:]).sum(axis=1) + joined.d[0]
    rng = np.random.default_rng(7)
    cells = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
    corners = np.array([[(c >> i) & 1 for i in range(3)] for c in range(8)], dtype=float)
    inward = 1e-9 * (1 - 2 * corners)
    x = ((cells[:, None, :] + corners[None]) / m + inward[None]).reshape(-1, 3)
    x = np.concatenate([x, rng.random((2000, 3))])
    cell = np.minimum((x * m).astype(int), m - 1)
    boxes = piece_boxes(Interval(perceived.lo, perceived.hi), m)
    centre = 0.5 * (boxes.lo + boxes.hi)[cell @ np.array([m * m, m, 1])]  # the centres the pieces saw
    exact = np.empty_like(x)
    for i, (xi, ci) in enumerate(zip(x, centre, strict=True)):
        gain, off = law(ci)
        exact[i] = gain * (slope @ xi) + off
    eps = (x - perceived.c[0]) / perceived.G[0, np.arange(3), np.arange(3)]
    value = joined.c[0] + eps @ G[:, :n0].T
    assert np.all(np.abs(exact - value) <= rest)
    assert np.max(np.abs(exact - value) / rest) > 0.5  # the bound is reached near: the check is not loose
