"""Smoothing against GNSS bias sequences (`gnss-seq`): the perceived position's noise drawn afresh
at reset and after every step from each row's own stream (so a row's noise does not depend on its
batch), the per-step threat turned into its total ℓ2 budget β·sqrt(H), and a small end-to-end row
whose certified bound lies below the smoothed clean return it was computed from."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from envs import EnvConfig
from envs.position_smoothing import PositionSmoothing
from envs.spoofing import VectorSpoofingWrapper
from envs.vector_env import UAVDeconflictionVectorEnv

ROOT = Path(__file__).resolve().parents[1]
CURAD = load_policy(ROOT / "policies" / "curad")
CFG = EnvConfig.from_dict({**CURAD.env_config.to_dict(), "num_obstacles": 4, "spoof_planner": True})


def _offsets(rows: int, seed: int, sigma: float, steps: int = 12) -> np.ndarray:
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(rows, config=CFG), PositionSmoothing(sigma, None, per_step=True))
    _, info = env.reset(seed=seed)
    out = [info["perceived_position"] - info["true_position"]]
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros((rows, 3)))
        out.append(info["perceived_position"] - info["true_position"])
    return np.stack(out, axis=1)  # (rows, steps + 1, 3)


def test_per_step_smoothing_draws_a_fresh_offset_every_step_from_each_rows_own_stream():
    many = _offsets(6, 0, 2.0)
    alone = _offsets(1, 4, 2.0)  # row 4 of the batch seeded 0 is the episode seeded 4
    np.testing.assert_array_equal(many[4], alone[0])
    steps = many.reshape(-1, 3)
    assert np.all(np.abs(np.diff(many, axis=1)).sum(axis=2) > 0)  # never the same offset twice in a row
    assert 1.5 < steps.std() < 2.5 and abs(steps.mean()) < 0.4  # N(0, 2²) per coordinate
    once = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(2, config=CFG), PositionSmoothing(2.0))
    _, i0 = once.reset(seed=0)
    _, _, _, _, i1 = once.step(np.zeros((2, 3)))
    np.testing.assert_allclose(i0["perceived_position"] - i0["true_position"],
                               i1["perceived_position"] - i1["true_position"], atol=1e-12)  # the per-episode form: one offset  # fmt: skip


def test_the_per_step_threat_is_certified_at_its_total_budget_and_below_its_clean_return():
    from certify.bounds.telescoping import td_form
    from certify.smoothing.certificate import COVERS, SmoothingSetup, certify_budget
    from certify.stats.return_support import return_support

    assert "adaptive" in COVERS["gnss-seq"]
    _, gamma = td_form(CURAD)
    short = EnvConfig.from_dict({**CFG.to_dict(), "max_steps": 200})  # the smoothed flights run to the step limit
    s = SmoothingSetup(CURAD.actor, CURAD.normalizer.std.numpy(), short, gamma, return_support(short, gamma), None,
                       episodes=200, pilot_episodes=50, attack_episodes=12, delta=0.05, seed=3)  # fmt: skip
    row = certify_budget(s, "gnss-seq", 0.05)
    assert row["horizon"] in (100, 150, 200) and row["total_l2"] == pytest.approx(0.05 * math.sqrt(row["horizon"]))
    assert row["smoothed_clean_certified_quantity"] <= row["smoothed_clean_return"] + 1e-9  # f_T <= G, episode by episode
    assert row["ratio"] == pytest.approx(row["total_l2"] / row["sigma"])
    assert s.support[0] <= row["smoothed_return_lower_bound"] <= row["smoothed_clean_return"]
    assert 0.0 <= row["smoothed_conflict_free_probability_lower_bound"] <= 1.0
    mpc = [r for r in row["attacks"] if "MPC spoofer" in r["attack"]]  # the adaptive attacks on the smoothed loop
    assert len(mpc) == 2 and all(m["smoothed"]["mean_return"] + 3 * m["smoothed"]["sem"] >= row["smoothed_return_lower_bound"]
                                 for m in mpc)  # fmt: skip
    assert mpc[1]["attack"].startswith("noise-aware") and mpc[1]["plain"] == mpc[0]["plain"]  # one plain flight
    assert mpc[1]["smoothed"] != mpc[0]["smoothed"]


def test_only_the_sequence_row_is_attacked_by_a_bias_that_changes_during_the_episode():
    from certify.smoothing.certificate import AdaptiveBias, _attacks

    kinds = {t: [a for _, a in _attacks(t, 0.5, None)] for t in ("gnss", "gnss-seq")}
    assert not any(isinstance(a, AdaptiveBias) for a in kinds["gnss"])
    assert [a for a in kinds["gnss-seq"] if isinstance(a, AdaptiveBias)] == [AdaptiveBias(0.5), AdaptiveBias(0.5, 4)]
    assert AdaptiveBias(0.5, 4).flown_on(False) == AdaptiveBias(0.5)  # on the plain policy: the noise-blind one


def test_the_report_takes_gnss_seq_budgets():
    from certify.cli.arg_types import smoothing_budgets

    assert smoothing_budgets("gnss-seq:0.05,0.25;obs:1") == {"gnss-seq": [0.05, 0.25], "obs": [1.0]}
