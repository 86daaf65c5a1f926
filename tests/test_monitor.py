"""The runtime TD-gap monitor and its fallback wrapper."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import envs
from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.monitor import TDGapFallback, TDGapMonitor, threshold_from_report
from certify.wasserstein import w1

ROOT = Path(__file__).resolve().parents[1]


def test_streaming_w1_equals_the_exact_w1_of_the_window():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=5000)
    mon = TDGapMonitor(ref, threshold=10.0, window=64, min_samples=10, ref_points=500)
    stream = rng.normal(0.3, 1.5, 300)
    for t, x in enumerate(stream):
        mon.update(x)
        win = stream[max(0, t - 63) : t + 1]
        if len(win) >= 10:
            assert mon.current_w1() == pytest.approx(w1(win, mon.reference), rel=1e-9, abs=1e-12)


def test_alarm_with_hysteresis_and_callbacks():
    rng = np.random.default_rng(1)
    events = []
    mon = TDGapMonitor(rng.normal(size=2000), threshold=0.5, window=50, min_samples=20, hysteresis=0.5,
                       on_alarm=lambda s: events.append(("alarm", s.step)), on_clear=lambda s: events.append(("clear", s.step)))  # fmt: skip
    states = [mon.update(x) for x in rng.normal(size=100)]  # in distribution
    assert states[0].status == "warming up" and all(s.status == "ok" for s in states[20:])
    shifted = [mon.update(x) for x in rng.normal(2.0, 1.0, 100)]  # shifted: W1 ≈ 2
    assert shifted[-1].status == "alarm" and events and events[0][0] == "alarm"
    back = [mon.update(x) for x in rng.normal(size=200)]
    assert back[-1].status == "ok" and events[-1][0] == "clear"
    # between 0.25 and 0.5 nothing toggles: find a step in alarm with w1 below the threshold
    assert any(s.status == "alarm" and s.w1 < 0.5 for s in back)


def test_bad_monitor_arguments():
    with pytest.raises(ValueError):
        TDGapMonitor([], 1.0)
    with pytest.raises(ValueError):
        TDGapMonitor([0.0, 1.0], threshold=0.0)
    mon = TDGapMonitor([0.0, 1.0], 1.0, window=5, min_samples=1)
    with pytest.raises(ValueError):
        mon.update(float("nan"))


def _run(env, bundle, monitor, seed, steps):
    policy = NumpyPolicy(bundle.actor)
    w = TDGapFallback(env, bundle.actor, bundle.critic, monitor, envs.IFDSPlanner())
    obs, _ = w.reset(seed=seed)
    infos = []
    for _ in range(steps):
        obs, _, term, trunc, info = w.step(policy(obs[None])[0])
        infos.append(info)
        if term or trunc:
            break
    return infos


def test_fallback_wrapper_hands_control_to_the_planner_when_the_td_law_shifts():
    bundle = load_policy(ROOT / "policies" / "ar_alpha0.1")
    ref = []
    for seed in range(4):  # reference: TD errors of clean flight
        ref += [
            i["td_error"]
            for i in _run(envs.UAVDeconflictionEnv(), bundle, TDGapMonitor([0.0], 1e9, 5, min_samples=1), seed, 500)
        ]

    # measured on this policy: clean-vs-clean W1 about 0.02, spoofed-vs-clean about 0.15
    def monitor():
        return TDGapMonitor(ref, threshold=0.08, window=50, min_samples=30)

    clean = _run(envs.UAVDeconflictionEnv(), bundle, monitor(), 11, 500)
    assert all(i["controller"] == "policy" for i in clean)
    spoofed = _run(envs.FixedSpoofing(envs.UAVDeconflictionEnv(), bias=(6.0, -6.0, 3.0)), bundle, monitor(), 11, 500)
    controllers = [i["controller"] for i in spoofed]
    assert controllers[0] == "policy" and "fallback" in controllers
    assert spoofed[-1]["reached_goal"]  # the IFDS fallback still brings the UAV home


def test_threshold_from_a_report(tmp_path):
    import json

    rep = {"certificates": [{"attack": "a", "terms": [
        {"id": "C0_lower_constants", "name": "renamed label", "value": 100.0},
        {"id": "rad_K", "name": "another label", "value": 1.0},
        {"id": "concentration_empirical", "name": "x", "value": 2.0}]}]}  # fmt: skip
    p = tmp_path / "report.json"
    p.write_text(json.dumps(rep))
    assert threshold_from_report(p, 13.0) == pytest.approx(0.1)  # read by id: display labels may change
    with pytest.raises(ValueError):
        threshold_from_report(p, 2.0)
    with pytest.raises(ValueError, match="no certificate for attack"):
        threshold_from_report(p, 13.0, attack="laser")
