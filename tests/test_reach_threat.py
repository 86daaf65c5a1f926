"""`certify verify --bias-rate`: the threat set with a rate cap (0: one constant bias, the fixed
attack). Its attacks stay in the set, its runs keep sampled attacked trajectories inside their
boxes (zero tolerance), the cancellation P̃ = q holds exactly, and the memory buys certified
steps that every-sequence verification cannot reach."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from agents.checkpoint import load_policy
from certify.reach import threat as T
from certify.reach.actor_bounds import ActorBounds
from certify.reach.scenario import Scenario
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
# measured: every sequence 19 steps (10 before a near-vertical step was bounded), constant 30 (1 split)
HORIZON, SPLITS, ANY_AT_MOST, FIXED_AT_LEAST = 30, 8, 24, 30
DDPG = load_policy(ROOT / "policies" / "ddpg")


def _scenario(pattern, beta=0.05, r=0.05, horizon=50, rate=None):
    cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (pattern if pattern is not None else 0,),
                               "spoof_planner": True})  # fmt: skip
    return Scenario(cfg, pattern, (0.5, 2.5, 5.5), r, beta, horizon, rate)


def _bounds():
    return ActorBounds(DDPG.actor, DDPG.env_config.goal)


@pytest.mark.parametrize("rate", [None, 0.0, 0.01, 0.3])
def test_sampled_and_searched_attacks_lie_in_the_threat_set_and_a_broken_cap_does_not(rate):
    sc = _scenario(0, beta=0.1, horizon=30, rate=rate)
    b = T.sample_biases(sc, np.random.default_rng(0), 400)
    assert b.shape == (400, 30, 3) and T.within_threat(sc, b).all()
    if rate == 0.0:
        assert np.all(b == b[:, :1])  # one constant bias per trajectory
    if rate is not None and rate < 2 * sc.beta:  # the cap is used, not only kept: some changes at it
        assert np.isclose(np.abs(np.diff(b, axis=1)).max(), rate)
    w = torch.randn(64, 30, 3, dtype=torch.float64) * 3.0
    tb = T.torch_biases(sc, w).numpy()
    assert T.within_threat(sc, tb).all()
    broken = b.copy()
    broken[0, 5, 0] = -np.sign(broken[0, 4, 0]) * sc.beta  # a jump of at least β, inside the box
    assert T.within_threat(sc, broken)[0] == (rate is None or rate >= 2 * sc.beta)
    assert not T.within_threat(sc, b * 1.5)[np.abs(b * 1.5).max(axis=(1, 2)) > sc.beta].any()


def test_with_memory_the_perceived_position_is_the_split_box_exactly_and_a_point_start_stays_a_point():
    """P = P0(Q), b = q - P: P + b must be q with no width added by the bias's symbols, and from
    a point start the true start box is that point (an independent bias box would make it 2β wide)."""
    from certify.reach.domains.affine_forms import AFFINE

    sc = _scenario(5, beta=0.05, r=0.0, rate=0.0)
    lo, hi = T.split_box(sc)
    np.testing.assert_allclose(hi - lo, 0.1, rtol=1e-12)
    pos, bias = AFFINE.start(sc, lo[None], hi[None])
    perceived = pos + bias
    np.testing.assert_allclose(perceived.lo[0], lo, atol=1e-13)
    np.testing.assert_allclose(perceived.hi[0], hi, atol=1e-13)
    assert np.all(pos.hi - pos.lo < 1e-12)
    sc2 = _scenario(5, beta=0.05, r=0.05, rate=0.0)
    q_lo = np.array([[0.5 + 0.06, 2.5, 5.5]])
    starts = T.compatible_starts(sc2, q_lo, q_lo + 0.01)  # only starts within β of the sub-box
    assert starts.lo[0, 0] >= 0.5 + 0.06 - 0.05 - 1e-12 and starts.hi[0, 0] <= 0.55


def test_the_compatible_starts_hold_every_true_start_a_bias_can_carry_into_the_sub_box():
    """P0(Q) = P0 ∩ (Q ⊕ [-β, β]) covers every P in P0 with P + b in Q for some ||b||∞ <= β (the
    starts the sub-box Q stands for), and lies inside P0: sampled over random sub-boxes."""
    rng = np.random.default_rng(4)
    sc = _scenario(5, beta=0.05, r=0.05, rate=0.0)
    p_lo, p_hi = sc.start_box()
    s_lo, s_hi = T.split_box(sc)
    covered = 0
    for _ in range(50):
        a = p_lo + rng.random(3) * (p_hi - p_lo) + rng.uniform(-sc.beta, sc.beta, 3)  # a perceived start
        q_lo, q_hi = np.minimum(a, a + rng.uniform(-0.03, 0.03, 3)), np.maximum(a, a + rng.uniform(-0.03, 0.03, 3))
        starts = T.compatible_starts(sc, q_lo[None], q_hi[None])
        assert np.all(starts.lo[0] >= p_lo) and np.all(starts.hi[0] <= p_hi)
        q = q_lo + rng.random((4000, 3)) * (q_hi - q_lo)  # perceived points of Q, corners included
        q[:500] = np.where(rng.random((500, 3)) < 0.5, q_lo, q_hi)
        b = rng.uniform(-sc.beta, sc.beta, (4000, 3))
        b[:500] = sc.beta * rng.choice([-1.0, 1.0], (500, 3))
        P = q - b
        inside = np.all((P >= p_lo) & (P <= p_hi), axis=1)  # the true starts of P0 that carry into Q
        covered += int(inside.any())
        assert np.all((P[inside] >= starts.lo[0]) & (P[inside] <= starts.hi[0]))
    assert covered >= 40


def _verifier(splitter: str):
    from certify.reach.tree import verify_tree
    from certify.reach.verifier import verify

    return verify if splitter == "start" else verify_tree


@pytest.mark.slow
@pytest.mark.parametrize("rate,splitter", [(0.0, "start"), (0.01, "start"), (0.0, "set")])
def test_a_rate_capped_run_keeps_ten_thousand_attacked_trajectories_inside_its_boxes(rate, splitter):
    from certify.reach.sampling import sampled

    sc = _scenario(4, beta=0.05, horizon=25, rate=rate)
    res = _verifier(splitter)(sc, _bounds(), max_splits=2)
    assert res.certified_steps >= 15
    s = sampled(sc, DDPG.actor, 10_000, seed=1)
    assert T.within_threat(sc, s["biases"]).all()
    bound = res.clearance_bound()
    for k in range(res.certified_steps + 1):
        box = res.run.pos[k]
        x = s["positions"][:, k]
        inside = np.zeros(len(x), dtype=bool)
        for b in range(box.lo.shape[0]):
            inside |= np.all((x >= box.lo[b]) & (x <= box.hi[b]), axis=1)
        assert inside.all(), k
        assert np.all(s["clearances"][:, k] >= bound[k])


@pytest.mark.slow
@pytest.mark.parametrize("splitter", ["start", "set"])
def test_a_constant_bias_certifies_steps_that_every_sequence_cannot(splitter):
    """From a point start at β = 0.025 (pattern 5), every-sequence verification loses the tube
    after about twenty steps; with one constant bias the loop is the unspoofed one from the
    perceived box, which splitting narrows (of the start box, or the tree's split of the state
    back at step 0): many more steps certified. A bias drawn fresh at every step despite the cap,
    a split of the true start box, or the tree's every-sequence lookback (2 steps back: measured
    red) would not."""
    verify = _verifier(splitter)
    bounds = _bounds()
    anyseq = verify(_scenario(5, beta=0.025, r=0.0, horizon=HORIZON), bounds, max_splits=SPLITS)
    fixed = verify(_scenario(5, beta=0.025, r=0.0, horizon=HORIZON, rate=0.0), bounds, max_splits=SPLITS)
    assert anyseq.certified_steps < ANY_AT_MOST
    assert fixed.certified_steps >= FIXED_AT_LEAST


@pytest.mark.slow
@pytest.mark.parametrize("split", ["start", "set"])
def test_certify_verify_with_a_rate_cap_end_to_end(tmp_path, split):
    out = tmp_path / "ver"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "4", "--horizon", "15", "--samples",
                        "300", "--search-restarts", "2", "--search-iterations", "3", "--splits", "0", "--bias-rate",
                        "0", "--split", split, "--quiet", "--out", str(out)], capture_output=True, text=True,
                       cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "verify.json").read_text())
    p = doc["patterns"]["4"]
    assert doc["bias_rate"] == 0.0 and doc["split"] == split and p["start_boxes_space"] == "perceived"
    # the one start box is the perceived one: start ± (r + β), not the true start box ± r
    np.testing.assert_allclose(np.array(p["start_boxes_hi"]) - np.array(p["start_boxes_lo"]), 0.2, atol=1e-9)
    assert p["soundness"]["outside_boxes"] == 0 and p["soundness"]["below_bound"] == 0
    assert p["certified_steps"] >= 10
    assert any("constant" in a for a in doc["assumptions"])
    # the counterexample (the worst attack flown) keeps one bias for the whole episode
    b = np.array(p["counterexample"]["biases"])
    assert np.all(b == b[0])
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--bias-rate", "-1", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "--bias-rate" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_scenario_refuses_a_negative_or_infinite_rate():
    for bad in (-0.1, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="bias_rate"):
            replace(_scenario(0), bias_rate=bad)
