"""The gnss-seq certificate over the first T observations (certify/smoothing/truncation.py): f_T is
never above the return, depends on the first T rewards alone, equals the return at T = H; the tail
floor is the sound per-step floor summed; the row picks T and σ on pilots and takes its bound at
β·sqrt(T)/σ."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.smoothing.truncation import tail_floor, truncated_returns
from certify.stats.return_support import reward_bounds_per_step
from envs import EnvConfig

CFG = EnvConfig(num_obstacles=4, spoof_planner=True, max_steps=120)
LO, HI, HI_GOAL = reward_bounds_per_step(CFG)


@st.composite
def sound_rewards(draw):
    """An episode's rewards inside the sound per-step bounds, of any length up to H."""
    L = draw(st.integers(1, CFG.max_steps))
    u = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=L, max_size=L)))
    return LO[:L] + u * (HI_GOAL[:L] - LO[:L])


@settings(max_examples=60, deadline=None)
@given(r=sound_rewards(), T=st.integers(1, CFG.max_steps), gamma=st.floats(0.9, 1.0))
def test_f_t_is_never_above_the_return_and_is_the_return_at_t_equal_h(r, T, gamma):
    g = float(np.sum(r * gamma ** np.arange(len(r))))
    f, ended = truncated_returns([r], gamma, T, tail_floor(CFG, gamma, T))
    assert f[0] <= g + 1e-9
    assert ended[0] == (len(r) <= T)
    full, _ = truncated_returns([r], gamma, CFG.max_steps, tail_floor(CFG, gamma, CFG.max_steps))
    assert full[0] == pytest.approx(g, rel=1e-12, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(r=sound_rewards(), T=st.integers(1, CFG.max_steps - 1), scale=st.floats(0.0, 1.0))
def test_f_t_depends_on_the_first_t_rewards_alone(r, T, scale):
    other = r.copy()
    other[T:] = LO[T:len(r)] + scale * (HI_GOAL[T:len(r)] - LO[T:len(r)])  # anything after T, inside the bounds
    floor = tail_floor(CFG, 0.99, T)
    assert truncated_returns([r], 0.99, T, floor)[0][0] == truncated_returns([other], 0.99, T, floor)[0][0]


@pytest.mark.parametrize("weights, bonus, T", [((0.1, 0.1, 0.1), 3.0, 40), ((-1.0, -1.0, -1.0), -3.0, 1)])
def test_the_tail_floor_counts_only_negative_floors(weights, bonus, T):
    """Where the sound floor lo_t is above -1 or above 0 (small or negated rewards), the tail
    counts min(0, lo_t): never a positive reward it is not sure of."""
    cfg = EnvConfig(num_obstacles=4, max_steps=120, reward_weights=weights, goal_bonus=bonus)
    lo, _, _ = reward_bounds_per_step(cfg)
    assert np.any(lo[T:] > -1.0) and (bonus > 0 or np.any(lo[T:] > 0.0))
    t = np.arange(T, 120)
    assert tail_floor(cfg, 0.99, T) == pytest.approx(float(np.sum(0.99**t * np.minimum(0.0, lo[T:]))), rel=1e-12)


def test_an_episode_that_ends_at_step_t_keeps_its_whole_return():
    r = np.full(30, -0.5)
    f, ended = truncated_returns([r], 0.99, 30, -100.0)
    assert ended[0] and f[0] == pytest.approx(float(np.sum(r * 0.99 ** np.arange(30))), rel=1e-12)
    f, ended = truncated_returns([np.full(31, -0.5)], 0.99, 30, -100.0)
    assert not ended[0] and f[0] < -100.0


def test_the_tail_floor_sums_the_sound_floor_after_t_and_is_zero_at_h():
    t = np.arange(50, CFG.max_steps)
    assert tail_floor(CFG, 0.97, 50) == pytest.approx(float(np.sum(0.97**t * np.minimum(0.0, LO[50:]))), rel=1e-12)
    assert tail_floor(CFG, 0.97, CFG.max_steps) == 0.0
    assert tail_floor(CFG, 0.97, 10) < tail_floor(CFG, 0.97, 50) < 0.0
    for bad in (0, CFG.max_steps + 1, 2.5):
        with pytest.raises(ValueError, match="truncation step"):
            tail_floor(CFG, 0.97, bad)


def test_the_sequence_row_picks_t_and_sigma_on_pilots_and_bounds_at_beta_sqrt_t_over_sigma(monkeypatch):
    """Episodes that end by step 80: every T >= 100 has f_T = G, so the shortest T (the smallest σ
    at each ratio) wins on the pilots, and the certificate's ratio is β·sqrt(T)/σ."""
    import certify.smoothing.certificate as C

    seen = []

    def flights(s, threat, sigma, n, seed, attack=None, smoothed=True):
        seen.append((sigma, seed))
        rng = np.random.default_rng(int(seed) + int(1e6 * sigma))
        rew = [np.full(80, -0.3) - min(sigma, 5.0) * 0.01 * rng.random() for _ in range(n)]
        return SimpleNamespace(rew=rew, terminated=np.ones(n, bool), conflict_steps=np.zeros(n, int),
                               discounted_returns=lambda g: np.array([np.sum(x * g ** np.arange(len(x))) for x in rew]))  # fmt: skip

    ratios = []
    real = C.smoothed_return_lower_bound_grid
    monkeypatch.setattr(C, "_episodes", flights)
    monkeypatch.setattr(C, "_returns", lambda *a, **k: (np.full(a[3], -20.0), np.ones(a[3], bool), np.ones(a[3], bool)))
    monkeypatch.setattr(C, "smoothed_return_lower_bound_grid", lambda *a: ratios.append(a[3]) or real(*a))
    cfg = EnvConfig(max_steps=400)
    s = SimpleNamespace(support=(-600.0, 10.0), env_config=cfg, pilot_episodes=30, episodes=50, attack_episodes=5,
                        delta=0.05, seed=2, gamma=0.99)  # fmt: skip
    row = C.certify_budget(s, "gnss-seq", 0.05)
    pilot_sigmas = {sg for sg, seed in seen if seed == s.seed + C.PILOT_SEED_OFFSET}
    assert pilot_sigmas == {0.05 * math.sqrt(T) / r for T in (100, 400) for r in C.SIGMA_RATIOS}
    best = max(row["pilot"].values())
    assert row["pilot"][f"T={row['horizon']},sigma={row['sigma']:.6g}"] == best
    assert row["horizon"] == 100  # every T >= 80 certifies the same f_T: the smaller σ of the shortest T wins
    assert row["total_l2"] == pytest.approx(0.05 * math.sqrt(100))
    assert ratios[-1] == pytest.approx(row["total_l2"] / row["sigma"]) == pytest.approx(row["ratio"])
    assert "first 100 observations" in row["covers"] and "sqrt(100)" in row["covers"]


def test_the_report_names_the_rows_horizon(monkeypatch):
    """The report's bracket table says over how many steps a gnss-seq row is certified."""
    import certify.smoothing.certificate as C
    from certify.report.doc import Doc
    from certify.report.parts.smoothing import Smoothing
    from certify.report.sections import smoothing_terms

    def flights(s, threat, sigma, n, seed, attack=None, smoothed=True):
        rew = [np.full(80, -0.3 - 0.001 * i) for i in range(n)]
        return SimpleNamespace(rew=rew, terminated=np.ones(n, bool), conflict_steps=np.zeros(n, int),
                               discounted_returns=lambda g: np.array([np.sum(x * g ** np.arange(len(x))) for x in rew]))  # fmt: skip

    monkeypatch.setattr(C, "_episodes", flights)
    monkeypatch.setattr(C, "_returns", lambda *a, **k: (np.full(a[3], -20.0), np.ones(a[3], bool), np.ones(a[3], bool)))
    s = SimpleNamespace(support=(-600.0, 10.0), env_config=EnvConfig(max_steps=400), pilot_episodes=30, episodes=50,
                        attack_episodes=5, delta=0.05, seed=2, gamma=0.99)  # fmt: skip
    row = smoothing_terms(C.certify_budget(s, "gnss-seq", 0.05))
    d = Doc()
    Smoothing().render(d, {"smoothing": [row], "population": {}, "gamma": 0.99, "delta": 0.05})
    md = d.to_markdown()
    assert f"gnss-seq (first {row['horizon']} steps)" in md and "budget·sqrt(T)" in md
    assert ("out of reach" in md) == (row["smoothed_return_lower_bound"] < row["strongest_on_plain"]["plain"]["mean_return"])
    row["strongest_on_plain"]["plain"]["mean_return"] = row["smoothed_return_lower_bound"] + 1.0  # the plain policy's worst above it
    d = Doc()
    Smoothing().render(d, {"smoothing": [row], "population": {}, "gamma": 0.99, "delta": 0.05})
    assert "gnss-seq:0.05 is out of reach" in d.to_markdown()
