"""Receiver noise and a late onset in `certify verify`'s threat (certify/reach/noise.py): the noise
multiple k meets its union bound (and no smaller k does), noisy episodes leave the kσ box no more
often than p, every offset the stated threat allows (bias plus noise within kσ, late onsets of a
constant or rate-capped bias) lies in the set the verifier checks, and a noise draw outside kσ
does not: that is what the probability covers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from certify.reach.noise import VerifyThreat, exceed_probability, noise_multiple
from certify.reach.scenario import Scenario
from certify.reach.threat import sample_biases, within_threat
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
CFG = EnvConfig(num_obstacles=1, nearest_k=1, spoof_planner=True)


def _checked(threat: VerifyThreat, horizon: int) -> Scenario:
    beta, rate, wander = threat.checked_set(horizon)
    return Scenario(CFG, 1, (0.5, 2.5, 5.5), 0.05, beta, horizon, rate, wander=wander)


@pytest.mark.parametrize("p, horizon", [(1e-3, 50), (1e-2, 10), (0.2, 500)])
def test_the_noise_multiple_meets_its_union_bound_and_is_the_smallest_that_does(p, horizon):
    k = noise_multiple(p, horizon)
    assert exceed_probability(k, horizon) <= p
    assert exceed_probability(k * (1 - 1e-6), horizon) > p * (1 - 1e-4)


def test_noisy_episodes_leave_the_box_no_more_often_than_p():
    p, horizon, n = 0.05, 20, 40_000
    k = noise_multiple(p, horizon)
    z = np.random.default_rng(0).standard_normal((n, horizon + 1, 3))
    out = np.mean(np.any(np.abs(z) > k, axis=(1, 2)))
    assert out <= p + 3 * np.sqrt(p * (1 - p) / n)  # the union bound is an upper bound: here about 0.049
    assert out > 0.5 * p  # and not vacuous


@pytest.mark.parametrize("rate", [None, 0.0, 0.02])
def test_every_offset_of_the_noisy_threat_lies_in_the_checked_set_and_noise_beyond_k_sigma_does_not(rate):
    horizon, sigma = 30, 0.05
    threat = VerifyThreat(0.05, rate, noise_sigma=sigma, noise_p=1e-3)
    checked = _checked(threat, horizon)
    rng = np.random.default_rng(1)
    bias = sample_biases(Scenario(CFG, 1, (0.5, 2.5, 5.5), 0.05, 0.05, horizon, rate), rng, 400)
    k = noise_multiple(1e-3, horizon)
    noise = np.clip(sigma * rng.standard_normal(bias.shape), -k * sigma, k * sigma)
    noise[:50] = k * sigma * rng.choice([-1.0, 1.0], size=noise[:50].shape)  # at the box's corners, sign flips included
    assert within_threat(checked, bias + noise, tol=0).all()
    planted = bias.copy() + noise
    planted[:, 7, 2] = 0.05 + 1.01 * k * sigma  # one coordinate of one step beyond kσ, the bias at its bound
    assert not within_threat(checked, planted, tol=0).any()


@pytest.mark.parametrize("rate", [0.0, 0.01])
def test_a_late_onset_lies_in_the_checked_set_and_without_the_option_it_does_not(rate):
    horizon = 40
    rng = np.random.default_rng(2)
    seq = sample_biases(Scenario(CFG, 1, (0.5, 2.5, 5.5), 0.05, 0.05, horizon, rate), rng, 200, corners=1.0)
    onset = rng.integers(1, horizon, size=len(seq))
    late = np.where(np.arange(horizon)[None, :, None] >= onset[:, None, None], seq, 0.0)
    assert within_threat(_checked(VerifyThreat(0.05, rate, late_onset=True), horizon), late, tol=0).all()
    assert not within_threat(_checked(VerifyThreat(0.05, rate), horizon), late, tol=0).all()


def test_verify_json_states_the_noise_guarantee_and_the_checked_set(tmp_path):
    out = tmp_path / "v"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--policy", str(ROOT / "policies" / "ddpg"),
                        "--patterns", "1", "--horizon", "3", "--samples", "20", "--search-restarts", "1",
                        "--search-iterations", "2", "--splits", "0", "--pieces", "0", "--receiver-noise", "0.05",
                        "--late-onset", "--bias-rate", "0", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "verify.json").read_text())
    t = doc["threat"]
    k = noise_multiple(1e-3, 3)
    assert t["receiver_noise"]["k"] == k and "probability >= 1 - 0.001" in t["receiver_noise"]["guarantee"]
    # the noise is a wander on the bias set (its exact sum), the late onset a jump of β in its memory part
    assert t["checked_set"]["beta"] == 0.05 and t["checked_set"]["bias_rate"] == 0.05
    assert k * 0.05 <= t["checked_set"]["wander"] <= k * 0.05 * (1 + 1e-12)
    assert any("receiver's noise" in a for a in doc["assumptions"])
    assert "checked as:" in r.stdout and "unknown onset" in r.stdout


@pytest.mark.parametrize("argv, flag", [(["--noise-p", "0.01"], "--noise-p"), (["--late-onset"], "--late-onset")])
def test_a_noise_or_onset_option_without_its_threat_is_refused_in_one_line(tmp_path, argv, flag):
    r = subprocess.run([sys.executable, "-m", "certify", "verify", *argv, "--out", str(tmp_path / "v")],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and r.stderr.startswith(f"certify: error: {flag} applies with") and r.stderr.count("\n") == 1


@pytest.mark.parametrize("p", [-0.1, 0.0, 1.0, 1.5])
def test_the_noise_multiple_refuses_a_probability_outside_0_1(p):
    with pytest.raises(ValueError, match="noise probability"):
        noise_multiple(p, 10)
