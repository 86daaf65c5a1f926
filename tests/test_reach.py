"""`certify verify`'s pieces: the ported step equals the env, known answers (no obstacle; a forced
conflict), the sampled soundness check, batching and splitting (the arithmetic's containment
checks: tests/test_reach_arithmetic.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reach_port_check import assert_port_follows_env

from agents.checkpoint import load_policy
from certify.reach.actor_bounds import ActorBounds
from certify.reach.scenario import Scenario
from envs import EnvConfig, UAVDeconflictionVectorEnv

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")


def _scenario(pattern, beta=0.05, r=0.05, horizon=50, start=(0.5, 2.5, 5.5)):
    cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (pattern if pattern is not None else 0,),
                               "spoof_planner": True})  # fmt: skip
    return Scenario(cfg, pattern, start, r, beta, horizon)


def test_the_torch_port_equals_the_env_step_to_1e9_under_random_biases():
    for pattern in range(8):
        sc = _scenario(pattern, beta=0.3)
        env = UAVDeconflictionVectorEnv(16, config=sc.env)
        env.reset(seed=pattern)
        assert_port_follows_env(sc, env, DDPG.actor, steps=40, seed=pattern, beta=0.3)


@pytest.mark.slow
def test_with_no_obstacle_the_reachable_set_holds_the_straight_line_and_is_tight():
    """A known answer: without obstacles the field is the attraction, -(P - g)/|P - g| at speed
    1 (no limit binds on a straight line), so from a point start with β = 0 the UAV flies the
    straight line; the certified boxes must contain it and be nearly points."""
    from certify.reach.verifier import verify

    sc = _scenario(None, beta=0.0, r=0.0, horizon=50)
    res = verify(sc, ActorBounds(DDPG.actor, DDPG.env_config.goal), max_splits=0)
    assert res.certified
    p0, g = np.asarray(sc.start), np.asarray(sc.env.goal)
    u = (g - p0) / np.linalg.norm(g - p0)
    lo, hi = res.hull()
    for k in range(51):
        line = p0 + k * sc.env.dt * sc.env.attraction * u
        assert np.all((lo[k] <= line) & (line <= hi[k]))
    assert np.max(hi - lo) < 1e-6
    wide = verify(_scenario(None, beta=0.2, r=0.1, horizon=30), ActorBounds(DDPG.actor, DDPG.env_config.goal), 0)
    assert wide.certified  # no obstacle: nothing to hit, whatever the bias


@pytest.mark.slow
def test_a_forced_conflict_is_not_certified_and_the_search_finds_it():
    """β = 1 on pattern 0 lures the UAV into the obstacle: the verifier must not certify it and
    the search must find a trajectory (replayed in the env) that reaches the obstacle."""
    from certify.reach.search import SearchConfig, search
    from certify.reach.verifier import verify

    sc = _scenario(0, beta=1.0, horizon=40)
    res = verify(sc, ActorBounds(DDPG.actor, DDPG.env_config.goal), max_splits=2)
    assert not res.certified
    found = search(sc, DDPG.actor, SearchConfig(restarts=8, iterations=30))
    assert found["min_clearance"] <= 0
    assert np.all(np.abs(found["biases"]) <= 1.0)
    assert np.all(np.abs(found["start"] - np.asarray(sc.start)) <= sc.start_radius)


@pytest.mark.slow
def test_ten_thousand_attacked_trajectories_stay_inside_the_certified_boxes():
    from certify.reach.sampling import sampled
    from certify.reach.verifier import verify

    sc = _scenario(4, beta=0.05, horizon=25)
    res = verify(sc, ActorBounds(DDPG.actor, DDPG.env_config.goal), max_splits=0)
    assert res.certified_steps >= 15
    s = sampled(sc, DDPG.actor, 10_000, seed=1)
    bound = res.clearance_bound()
    for k in range(res.certified_steps + 1):
        box = res.run.pos[k]
        x = s["positions"][:, k]
        assert np.all((x >= box.lo[0]) & (x <= box.hi[0]))
        assert np.all(s["clearances"][:, k] >= bound[k])


@pytest.mark.slow
def test_certify_verify_end_to_end_and_its_bad_input(tmp_path):
    out = tmp_path / "ver"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "4", "--horizon", "20", "--samples",
                        "300", "--search-restarts", "2", "--search-iterations", "3", "--splits", "2", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "verify.json").read_text())
    p = doc["patterns"]["4"]
    assert p["verdict"] == "certified for all 20 steps" and p["soundness"] == {"trajectories": 328, "outside_boxes": 0,
                                                                              "below_bound": 0}  # fmt: skip
    assert doc["scenario"]["env_config"]["spoof_planner"] is True and doc["assumptions"]
    # the gap: how far the bound lies below the worst clearance an attack reached, per step
    # (>= 0), the largest over the certified steps; tightness: the worst found minus the bound's minimum
    bound, seen = (np.array(p[k], dtype=float) for k in ("clearance_bound", "sampled_min_clearance"))
    seen = np.fmin(seen, np.array(p["search_clearance"], dtype=float))
    assert p["gap_over_certified_steps"] == pytest.approx(np.max(seen - bound), abs=1e-12)
    assert p["gap_over_certified_steps"] >= 0
    assert p["tightness_over_certified_steps"] == pytest.approx(seen.min() - bound.min(), abs=1e-12)
    assert p["tightness_over_certified_steps"] >= 0
    for fig in doc["figures"].values():
        assert (out / fig).read_bytes()[:4] == b"\x89PNG"
    for bad, needle in ((["--bias", "-1"], "--bias"), (["--start", "1,2"], "--start"), (["--patterns", "9"], "--patterns"),
                        (["--policy", "nope"], "no checkpoint")):  # fmt: skip
        r = subprocess.run([sys.executable, "-m", "certify", "verify", *bad, "--out", str(tmp_path / "x")],
                           capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, (bad, r.stderr)


@pytest.mark.slow
def test_steps_after_every_episode_ended_are_summarised_without_a_warning(tmp_path):
    """From 0.57 of the goal every sampled episode ends within a few steps: the per-step minima
    there are NaN (JSON null), with no RuntimeWarning (any warning is an error here), and the
    verdict is unknown: this box grows to 0.3 wide by step 2 near the goal, where the field turns
    fastest, and is never inside the goal ball whole (certify.reach.encounter's goal rule)."""
    out = tmp_path / "ver"
    r = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "certify", "verify", "--patterns", "0",
                        "--horizon", "8", "--start", "9.6,9.6,5.5", "--samples", "50", "--search-restarts", "2",
                        "--search-iterations", "2", "--splits", "0", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0 and "Warning" not in r.stderr, r.stderr
    p = json.loads((out / "verify.json").read_text())["patterns"]["0"]
    assert p["sampled_min_clearance"][-1] is None and not p["certified"]
    assert p["gap_over_certified_steps"] >= 0


@pytest.mark.slow
def test_a_start_box_that_reaches_the_obstacle_gets_a_verdict_not_a_traceback(tmp_path):
    """Nothing certified, not even step 0: every per-step summary is over an empty range (a
    reduction over it used to raise)."""
    out = tmp_path / "ver"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "0", "--horizon", "3", "--start-box",
                        "5", "--splits", "0", "--samples", "50", "--search-restarts", "2", "--search-iterations", "1",
                        "--quiet", "--out", str(out)], capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    p = json.loads((out / "verify.json").read_text())["patterns"]["0"]
    assert p["certified_steps"] == -1 and p["gap_over_certified_steps"] is None
    assert p["verdict"].startswith("violated") or p["verdict"] == "unknown: the start box is not certified clear"


@pytest.mark.slow
def test_a_violation_found_by_sampling_reports_the_trajectory_that_violates(tmp_path):
    """With a search too weak to find it (one restart, no step), the sampled attacks find the
    forced conflict (β = 1, pattern 0): the verdict is "violated" and the counterexample in
    verify.json is a sampled one that, replayed in the env, reaches the obstacle at its step (it
    used to be the search's, which does not)."""
    from certify.reach.sampling import fly

    out = tmp_path / "ver"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "0", "--horizon", "40", "--bias", "1",
                        "--splits", "0", "--pieces", "0", "--samples", "300", "--search-restarts", "1",
                        "--search-iterations", "0", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    p = json.loads((out / "verify.json").read_text())["patterns"]["0"]
    ce = p["counterexample"]
    assert p["verdict"].startswith("violated") and ce["source"] == "sampled" and ce["min_clearance"] <= 0
    assert p["search_clearance"] is not None and min(x for x in p["search_clearance"] if x is not None) > 0
    sc = _scenario(0, beta=1.0, horizon=40)
    replay = fly(sc, DDPG.actor, np.array(ce["biases"])[None], starts=np.array(ce["start"])[None])
    # the same trajectory up to the float32 actor's batch-size-dependent rounding (one row here, 300 there)
    assert np.nanmin(replay["clearances"]) <= 0 and np.nanmin(replay["clearances"]) == pytest.approx(ce["min_clearance"], abs=1e-6)
    assert np.nanargmin(replay["clearances"][0]) == ce["step"] and f"step {ce['step']}" in p["verdict"]


@pytest.mark.slow
def test_patterns_in_worker_processes_give_the_same_verify_json_as_in_one_process(tmp_path):
    docs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "2,5", "--horizon", "8",
                            "--samples", "200", "--search-restarts", "2", "--search-iterations", "2", "--splits", "1",
                            "--jobs", jobs, "--quiet", "--out", str(out)], capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
        assert r.returncode == 0, r.stderr
        doc = json.loads((out / "verify.json").read_text())
        doc.pop("wall_s")
        for p in doc["patterns"].values():
            p.pop("verify_s"), p.pop("search_s")
        docs.append(doc)
    assert list(docs[0]["patterns"]) == ["2", "5"] and docs[0] == docs[1]


@pytest.mark.slow
def test_a_box_reaches_the_same_bounds_alone_as_in_a_batch():
    """Rows are independent computations (their symbols, limit decisions, pieces and order
    reductions are their own), so verify() may run only new halves and keep earlier boxes'
    results. Up to rounding: a batch allocates more symbol columns, and a bound's outward
    rounding grows with their number (a batch-level decision would differ by far more). Pattern
    0 to step 12 crosses its regime switch, where the halves take different paths."""
    from certify.reach.verifier import reach

    sc = _scenario(0, beta=0.05, horizon=12)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    lo, hi = sc.start_box()
    mid = 0.5 * (lo + hi)
    L, U = np.stack([lo, mid]), np.stack([mid, hi])
    both = reach(sc, bounds, L, U)
    assert both.fail.min() > 9  # the comparison covers the switch
    for i in range(2):
        alone = reach(sc, bounds, L[i:i + 1], U[i:i + 1])
        assert alone.fail[0] == both.fail[i]
        for k in range(min(alone.fail[0], sc.horizon + 1)):
            np.testing.assert_allclose(alone.pos[k].lo[0], both.pos[k].lo[i], rtol=0, atol=1e-9)
            np.testing.assert_allclose(alone.pos[k].hi[0], both.pos[k].hi[i], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_boxes_run_in_bounded_batches_reach_the_same_bounds_as_in_one(monkeypatch):
    """A large split budget runs its boxes in batches of chunk_rows(pieces) (memory: every row of
    the pieced step carries affine forms over hundreds of symbols); one box per batch gives the
    same boxes and verdicts as one batch of four, up to rounding, and so does the set-split tree."""
    from certify.reach import verifier as V
    from certify.reach.tree import verify_tree

    sc = _scenario(0, beta=0.05, horizon=11)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    lo, hi = sc.start_box()
    q = np.linspace(0, 1, 5)[:, None] * (hi - lo) + lo
    L, U = np.stack([q[0], q[1], q[2], q[3]]), np.stack([q[1], q[2], q[3], q[4]])
    one = V.reach(sc, bounds, L, U)
    tree_one = verify_tree(sc, bounds, max_splits=3)
    monkeypatch.setattr(V, "ROW_BUDGET", V.PIECES**3)
    assert V.chunk_rows(V.PIECES) == 1
    chunked = V.reach(sc, bounds, L, U)
    assert np.array_equal(chunked.fail, one.fail) and one.fail.min() > 9
    for k in range(sc.horizon + 1):
        ok = one.fail > k
        np.testing.assert_allclose(chunked.pos[k].lo[ok], one.pos[k].lo[ok], rtol=0, atol=1e-9)
        np.testing.assert_allclose(chunked.pos[k].hi[ok], one.pos[k].hi[ok], rtol=0, atol=1e-9)
    tree_chunked = verify_tree(sc, bounds, max_splits=3)
    assert tree_chunked.certified_steps == tree_one.certified_steps and tree_chunked.splits == tree_one.splits
    np.testing.assert_allclose(tree_chunked.clearance_bound(), tree_one.clearance_bound(), rtol=0, atol=1e-9)


@pytest.mark.slow
def test_a_row_that_one_enclosure_cannot_bound_leaves_its_neighbours_bounds_as_alone(monkeypatch):
    """The pieced step cannot bound row 1 (simulated: it raises for any batch holding one of its
    pieces); row 0's bound in their batch must still be the tighter of its unsplit and pieced
    bounds, as when it runs alone, not the unsplit one the whole batch used to fall back to."""
    from certify.reach import verifier as V

    sc = _scenario(0, beta=0.05, horizon=3)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    lo, hi = sc.start_box()
    mid = 0.5 * (lo + hi)
    first = np.array([True, False, False])
    L, U = np.stack([lo, np.where(first, mid, lo)]), np.stack([np.where(first, mid, hi), hi])
    real = V.displacement

    def pieces_fail_on_row_1(sc_, bounds_, perceived, prev, k, actor_splits=3, **kw):
        # row 0's perceived box ends at mid + β: a piece centred beyond it is row 1's
        if actor_splits == V.PIECE_ACTOR_SPLITS and np.any(perceived.c[:, 0] > mid[0] + sc.beta):
            raise V.Unbounded("simulated")
        return real(sc_, bounds_, perceived, prev, k, actor_splits, **kw)

    monkeypatch.setattr(V, "displacement", pieces_fail_on_row_1)
    both = V.reach(sc, bounds, L, U)
    alone = V.reach(sc, bounds, L[:1], U[:1])
    unsplit_alone = V.reach(sc, bounds, L[:1], U[:1], pieces=0)
    assert both.fail[0] == alone.fail[0] > sc.horizon and both.fail[1] > sc.horizon
    for k in range(1, sc.horizon + 1):
        np.testing.assert_allclose(both.pos[k].lo[0], alone.pos[k].lo[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(both.pos[k].hi[0], alone.pos[k].hi[0], rtol=0, atol=1e-9)
    width = alone.pos[sc.horizon].hi - alone.pos[sc.horizon].lo
    assert np.any(width < unsplit_alone.pos[sc.horizon].hi - unsplit_alone.pos[sc.horizon].lo - 1e-6)  # pieces matter


@pytest.mark.parametrize("with_bias", [False, True])
def test_splitting_a_state_set_covers_it_exactly(with_bias):
    """The two halves of a split reproduce the parent's value at every symbol point (ε_j <= 0 in
    the first, >= 0 in the second, rescaled), within their own rounding column, for every part
    of the state (the bias too, under a rate cap); the symbol split is the heaviest in what
    drives the loop (P + b: a symbol that cancels there is not chosen)."""
    from certify.reach.domains.affine_forms import AFFINE
    from certify.reach.tree import _Row, _split

    rng = np.random.default_rng(3)
    c, G = rng.normal(size=3) * 5, rng.normal(size=(3, 7))
    pc, pG = rng.normal(size=3) * 0.1, rng.normal(size=(3, 7)) * 0.01
    parts = [(c, G), (pc, pG)]
    if with_bias:
        bc, bG = rng.normal(size=3) * 0.01, rng.normal(size=(3, 7)) * 0.01
        G[:, 2] = 50.0  # the heaviest symbol of P, cancelled by the bias's: P + b does not depend on it
        bG[:, 2] = -50.0
        parts.append((bc, bG))
    row = _Row(0, [(c - 1, c + 1, 1.0)], [(*parts, None) if not with_bias else tuple(parts)])
    kids = _split(row, 0, AFFINE)
    drive = G + parts[2][1] if with_bias else G
    j = int(np.argmax(np.abs(drive).sum(0) + np.abs(pG).sum(0)))
    assert not (with_bias and j == 2)
    for eps in rng.uniform(-1, 1, (500, 7)):
        kid = kids[0] if eps[j] <= 0 else kids[1]
        e2 = eps.copy()
        e2[j] = 2 * eps[j] + 1 if eps[j] <= 0 else 2 * eps[j] - 1
        for (pc_, pG_), (cc, cG) in zip(parts, kid.history[-1], strict=False):
            want = pc_ + pG_ @ eps
            got = cc + cG[:, :7] @ e2
            slack = np.abs(cG[:, 7:]).sum(axis=1) + 1e-9 * (1 + np.abs(want))  # its rounding column + float error here
            assert np.all(np.abs(got - want) <= slack)
    assert (kid.bias is not None) == with_bias


@pytest.mark.slow
def test_set_splitting_keeps_ten_thousand_attacked_trajectories_inside_its_boxes():
    from certify.reach.sampling import sampled
    from certify.reach.tree import verify_tree

    sc = _scenario(0, beta=0.05, horizon=22)
    res = verify_tree(sc, ActorBounds(DDPG.actor, DDPG.env_config.goal), max_splits=6)
    assert res.splits == 6 and 8 <= res.certified_steps < 22  # it fails past a near-vertical step (18), and splits there
    s = sampled(sc, DDPG.actor, 10_000, seed=2)
    bound = res.clearance_bound()
    for k in range(res.certified_steps + 1):
        box = res.run.pos[k]
        ok = ~np.isnan(box.lo).any(axis=1)
        x = s["positions"][:, k]
        inside = np.zeros(len(x), dtype=bool)
        for b in np.flatnonzero(ok):
            inside |= np.all((x >= box.lo[b]) & (x <= box.hi[b]), axis=1)
        assert inside.all(), k
        assert np.all(s["clearances"][:, k] >= bound[k])


def test_the_searched_port_starts_inside_the_start_box_where_the_replay_starts():
    # the search optimises the port flown from centre + r·tanh(u) and replays that start in the
    # env: the port's own start must be the same point, inside the box, for every u
    import torch

    from certify.reach.search import attacked_port

    sc = _scenario(0, beta=0.05, r=0.05, horizon=3)
    u = torch.randn(64, 3, dtype=torch.float64) * 3.0
    w = torch.zeros(64, 3, 3, dtype=torch.float64)
    k, start, _ = next(attacked_port(sc, DDPG.actor, u, w, 3))
    centre = torch.as_tensor(np.asarray(sc.start, dtype=np.float64))
    assert k == 0
    assert torch.all((start - centre).abs() <= sc.start_radius)
    torch.testing.assert_close(start, centre + sc.start_radius * torch.tanh(u), rtol=0, atol=0)
