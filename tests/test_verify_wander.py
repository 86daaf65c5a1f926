"""`certify verify --wander w`: the threat b_t = m_t + e_t, m_t in the (β, ρ) set, ||e_t||∞ <= w
free at every step (certify.reach.threat). Its membership test is exact (checked against a linear
program), its sampled and searched attacks lie in it, the receiver's noise checked as a wander is
the exact sum of the two sets, the monitor-aware spoofer's drift bound gives it, and a verifier
that ignores the wander is caught by the wander's own samples."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.checkpoint import load_policy
from certify.reach import threat as T
from certify.reach.scenario import Scenario
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")
CFG = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (4,), "spoof_planner": True})


def _sc(beta=0.1, rate=0.0, wander=0.05, horizon=8, pattern=4, r=0.05):
    return Scenario(CFG, pattern, (0.5, 2.5, 5.5), r, beta, horizon, rate, wander=wander)


def _feasible_lp(b: np.ndarray, beta: float, rate: float | None, wander: float) -> bool:
    """The reference: is there an m with |m_t| <= β, |m_t - m_(t-1)| <= ρ, |b_t - m_t| <= w, per
    coordinate, as a linear program (scipy's HiGHS)? b: (H, 3)."""
    from scipy.optimize import linprog

    H = b.shape[0]
    for j in range(3):
        rows, rhs = [], []
        for t in range(1, H):
            if rate is not None:
                e = np.zeros(H)
                e[t], e[t - 1] = 1.0, -1.0
                rows += [e, -e]
                rhs += [rate, rate]
        bounds = [(max(-beta, b[t, j] - wander), min(beta, b[t, j] + wander)) for t in range(H)]
        if any(lo > hi for lo, hi in bounds):
            return False
        res = linprog(np.zeros(H), A_ub=np.array(rows) if rows else None, b_ub=np.array(rhs) if rhs else None,
                      bounds=bounds, method="highs")  # fmt: skip
        if res.status != 0:
            return False
    return True


sequences = st.integers(1, 6).flatmap(
    lambda H: st.lists(st.floats(-0.4, 0.4, allow_nan=False), min_size=3 * H, max_size=3 * H).map(
        lambda v: np.array(v).reshape(-1, 3)
    )
)


@settings(max_examples=150, deadline=None)
@given(b=sequences, beta=st.floats(0.0, 0.3), rate=st.sampled_from([0.0, 0.02, 0.1]), wander=st.floats(0.0, 0.2))
def test_membership_equals_a_linear_program_of_the_memory_part(b, beta, rate, wander):
    sc = _sc(beta=beta, rate=rate, wander=wander, horizon=max(1, b.shape[0]))
    got = bool(T.within_threat(sc, b[None], tol=0.0)[0])
    if not sc.bias_memory:  # a rate cap of 2β or more is no memory: the box of β + w
        assert got == bool(np.all(np.abs(b) <= beta + wander))
        return
    # the LP decides with its own tolerance: compare only where a slightly wider and a slightly
    # narrower wander agree (a sequence on the boundary is either answer within rounding)
    wide, narrow = _feasible_lp(b, beta, rate, wander + 1e-7), _feasible_lp(b, beta, rate, max(0.0, wander - 1e-7))
    if wide == narrow:
        assert got == wide


@pytest.mark.parametrize("rate", [None, 0.0, 0.01])
def test_sampled_and_searched_wander_attacks_lie_in_the_set_and_one_wider_step_does_not(rate):
    sc = _sc(beta=0.1, rate=rate, wander=0.05, horizon=30)
    b = T.sample_biases(sc, np.random.default_rng(0), 400)
    assert b.shape == (400, 30, 3) and T.within_threat(sc, b).all()  # (a corner's m + e may round 1 ulp out)
    if rate == 0.0:  # the constant part plus the wander: a spread of up to 2w around it, used
        assert 0.09 < np.ptp(b, axis=1).max() <= 2 * sc.wander + 1e-12
    w = torch.randn(64, 30, T.bias_channels(sc), dtype=torch.float64) * 3.0
    assert T.bias_channels(sc) == 6 and T.within_threat(sc, T.torch_biases(sc, w).numpy()).all()
    # a jump of 2(β + w) within one step leaves every memory part with a rate cap below 2β
    jumped = b[:50].copy()
    jumped[:, 9, 0] = np.where(jumped[:, 8, 0] > 0, -1.0, 1.0) * (sc.beta + sc.wander)
    jumped[:, 8, 0] = -jumped[:, 9, 0]
    expect_in = rate is None or rate >= 2 * sc.beta  # every sequence of the box β + w
    assert (T.within_threat(sc, jumped, tol=0.0) == expect_in).all()
    assert not T.within_threat(sc, b * 1.6, tol=0.0)[np.abs(b * 1.6).max(axis=(1, 2)) > sc.beta + sc.wander].any()


def test_a_wander_of_zero_is_the_old_set_exactly():
    rng = np.random.default_rng(3)
    for rate in (0.0, 0.02):
        sc = _sc(beta=0.1, rate=rate, wander=0.0, horizon=20)
        b = T.sample_biases(sc, rng, 200)
        noisy = b + rng.uniform(-0.03, 0.03, b.shape)
        old = np.all(np.abs(noisy) <= 0.1, axis=(1, 2)) & np.all(np.abs(np.diff(noisy, axis=1)) <= rate, axis=(1, 2))
        np.testing.assert_array_equal(T.within_threat(sc, noisy, tol=0.0), old)
        assert T.within_threat(sc, b).all()


def test_the_noise_as_a_wander_is_tighter_than_the_walk_it_replaced():
    """A constant bias plus noise in ±kσ: every such offset is in the wander set; a random walk of
    2kσ per step, which the old checked set admitted, leaves it after a few steps."""
    from certify.reach.noise import VerifyThreat

    threat = VerifyThreat(0.05, 0.0, noise_sigma=0.05, noise_p=1e-3)
    beta, rate, wander = threat.checked_set(40)
    assert (beta, rate) == (0.05, 0.0) and wander > 0
    sc = _sc(beta=beta, rate=rate, wander=wander, horizon=40)
    walk = np.cumsum(np.full((1, 40, 3), 2 * wander * 0.99), axis=1) - 0.05
    walk = np.clip(walk, -(beta + wander), beta + wander)
    assert not T.within_threat(sc, walk, tol=0.0)[0]


def _inside(res, s) -> np.ndarray:
    out = np.ones(len(s["positions"]), dtype=bool)
    for k in range(res.certified_steps + 1):
        box = res.run.pos[k]
        x = s["positions"][:, k]
        ok = np.zeros(len(x), dtype=bool)
        for b in range(box.lo.shape[0]):
            ok |= np.all((x >= box.lo[b]) & (x <= box.hi[b]), axis=1)
        out &= ok | ~np.isfinite(x).all(axis=1)
    return out


@pytest.mark.parametrize("domain", ["affine", "interval"])
@pytest.mark.parametrize("beta, rate", [(0.0, None), (0.05, 0.0)])
def test_a_verifier_blind_to_the_wander_is_caught_by_its_samples(domain, beta, rate):
    """From a point start, the wander's trajectories stay inside the boxes of a run that models
    it; the boxes of a run given the same scenario without its wander (the bug a verifier that
    drops the fresh term would have) do not hold them."""
    from certify.reach.actor_bounds import ActorBounds
    from certify.reach.sampling import sampled
    from certify.reach.verifier import verify

    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    sc = _sc(beta=beta, rate=rate, wander=0.2, horizon=10, r=0.0)
    s = sampled(sc, DDPG.actor, 1000, seed=1)
    assert T.within_threat(sc, s["biases"]).all()
    good = verify(sc, bounds, max_splits=0, domain=domain)
    assert good.certified_steps >= 5
    assert _inside(good, s).all()
    blind = verify(_sc(beta=beta, rate=rate, wander=0.0, horizon=10, r=0.0), bounds, max_splits=0, domain=domain)
    assert not _inside(blind, s).all()


def test_the_monitor_aware_spoofers_drift_bound_is_a_wander_of_the_constant_bias():
    from certify.attacks.threats import Threat

    t = Threat.parse("mpc:1:drift=0.05").verifier_threat(0.1)
    assert (t.beta, t.bias_rate, t.wander) == (1.0, 0.0, 0.05)
    assert Threat.parse("mpc:1:rate=1.2").verifier_threat(0.1).wander == 0.0


def test_certify_verify_states_the_wander_and_checks_it(tmp_path):
    out = tmp_path / "v"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--patterns", "4", "--horizon", "6", "--samples",
                        "200", "--search-restarts", "2", "--search-iterations", "2", "--splits", "0", "--pieces", "0",
                        "--bias-rate", "0", "--wander", "0.03", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "verify.json").read_text())
    assert doc["wander"] == 0.03 and doc["threat"]["checked_set"]["wander"] == 0.03
    assert "||e_t||_inf <= 0.03" in r.stdout and any("m_t constant" in a for a in doc["assumptions"])
    p = doc["patterns"]["4"]
    assert p["soundness"]["outside_boxes"] == 0 and p["soundness"]["below_bound"] == 0
    b = np.array(p["counterexample"]["biases"])
    assert np.ptp(b, axis=0).max() <= 2 * 0.03 + 1e-12  # the worst attack wanders within 2w of its constant part
    bad = subprocess.run([sys.executable, "-m", "certify", "verify", "--threat", "fixed:1", "--wander", "0.1", "--out",
                          str(tmp_path / "w")], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.startswith("certify: error: --wander applies with") and bad.stderr.count("\n") == 1


@pytest.mark.parametrize("beta, rate", [(0.1, 0.0), (0.1, 0.05), (1.0, 1.0), (0.3, 0.59)])
def test_the_next_memory_part_holds_every_move_within_the_rate_cap(beta, rate):
    """next_bias over a set of memory parts m (B, 3): every clip(m + u, ±β), ||u||∞ <= ρ, lies in
    its range (a verifier that left the memory part where it was, under a cap above 0, would hold
    only u = 0); at ρ = 0 it is the same set."""
    from certify.reach.affine import Aff
    from certify.reach.interval import Interval
    from certify.reach.symbols import Symbols

    sc = _sc(beta=beta, rate=rate, wander=0.0, horizon=5)
    assert sc.bias_memory
    rng = np.random.default_rng(4)
    lo = rng.uniform(-beta, 0.5 * beta, (6, 3))
    m = Aff.from_interval(Interval(lo, np.minimum(lo + 0.2 * beta, beta)), Symbols())
    nxt = T.next_bias(sc, m).interval()
    x = rng.uniform(m.lo[:, None], m.hi[:, None], (6, 4000, 3))
    u = rng.choice([-rate, 0.0, rate], size=x.shape)
    y = np.clip(x + u, -beta, beta)
    assert np.all(y >= nxt.lo[:, None] - 1e-12) and np.all(y <= nxt.hi[:, None] + 1e-12)
    if rate == 0:
        np.testing.assert_array_equal(nxt.lo, m.lo)
        np.testing.assert_array_equal(nxt.hi, m.hi)
