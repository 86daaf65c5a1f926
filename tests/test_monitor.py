"""The runtime TD-gap monitor and its fallback wrapper."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import envs
from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.monitor.runtime import TDGapFallback, TDGapMonitor
from certify.stats.wasserstein import w1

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


@pytest.mark.parametrize(
    "kwargs",
    [{"reference_td": []}, {"threshold": 0.0}, {"threshold": float("inf")}, {"window": 0}, {"window": 2.5},
     {"window": True}, {"window": 10**9}, {"ref_points": 0}, {"min_samples": 0}, {"min_samples": 500},
     {"hysteresis": 0.0}],
)  # fmt: skip
def test_bad_monitor_arguments_are_refused_at_construction(kwargs):
    args = {"reference_td": [0.0, 1.0], "threshold": 1.0, "window": 200, "min_samples": 50, **kwargs}
    with pytest.raises(ValueError):
        TDGapMonitor(**args)


def test_a_long_stream_at_window_4096_stays_exact_against_a_from_scratch_w1():
    rng = np.random.default_rng(5)
    ref = np.round(rng.normal(size=20_000), 2)  # ties in the reference and the stream
    mon = TDGapMonitor(ref, threshold=10.0, window=4096, min_samples=50, ref_points=1000)
    stream = np.round(rng.standard_t(3, size=14_000) * 1.3 + 0.2, 2)
    states = mon.update_many(stream).states()
    for t in (60, 4095, 4096, 4097, 7000, 9001, 13_999):
        win = stream[max(0, t - 4095) : t + 1]
        assert states[t].w1 == pytest.approx(w1(win, mon.reference), rel=1e-9, abs=1e-12)


def test_batch_updates_equal_one_by_one_updates():
    rng = np.random.default_rng(6)
    ref = rng.normal(size=3000)
    stream = np.concatenate([rng.normal(size=300), rng.normal(1.5, 1.0, 300), rng.normal(size=300)])
    stream[[100, 450]] = [np.nan, np.inf]
    one = TDGapMonitor(ref, 0.4, window=64, min_samples=16)
    many = TDGapMonitor(ref, 0.4, window=64, min_samples=16)
    seq = [one.update(x) for x in stream]
    bat = [s for k in range(0, len(stream), 37) for s in many.update_many(stream[k : k + 37]).states()]
    assert seq == bat
    assert any(s.status == "alarm" for s in seq) and seq[-1].status == "ok"


def test_a_non_finite_td_error_raises_the_alarm_is_counted_and_never_crashes_the_loop():
    events = []
    mon = TDGapMonitor(np.linspace(-1, 1, 100), 5.0, window=10, min_samples=2, on_alarm=events.append)
    for k, x in enumerate(np.linspace(-1, 1, 20)):
        assert mon.update(x).status == ("warming up" if k == 0 else "ok")
    before = mon.current_w1()
    st = mon.update(float("nan"))
    assert st.status == "alarm" and st.nonfinite == 1 and len(events) == 1
    st = mon.update(float("-inf"))
    assert st.nonfinite == 2 and len(events) == 1  # still in alarm: no second callback
    assert mon.current_w1() == before  # the window never saw them
    mon.reset()
    assert mon.step == 0 and mon.nonfinite == 0 and not mon.alarm and mon.current_w1() is None
    assert mon.update(0.0).status == "warming up"


def test_calibrated_threshold_keeps_its_false_alarm_rate_by_simulation():
    from certify.monitor.runtime import calibrate_threshold

    rng = np.random.default_rng(7)
    alpha, n, rates = 0.05, 99, []
    for _ in range(400):  # many calibration draws: the guarantee is marginal over them
        cal = calibrate_threshold(rng.gamma(2.0, size=n), alpha)
        rates.append(np.mean(rng.gamma(2.0, size=200) > cal["threshold"]))
    assert np.mean(rates) <= alpha + 0.005
    assert np.mean(rates) >= alpha - 0.02  # and not needlessly conservative
    with pytest.raises(ValueError, match="cannot certify"):
        calibrate_threshold(np.ones(10), 0.01)


def test_baseline_statistics_on_known_inputs():
    from certify.monitor.runtime import cusum_path, innovation_path

    true = np.cumsum(np.ones((11, 3)), axis=0)
    bias = np.zeros((11, 3))
    bias[6:, 0] = 0.5  # a bias switched on at step 6
    r = innovation_path(true + bias, true, window=1)
    np.testing.assert_allclose(r, [0, 0, 0, 0, 0, 0.5, 0, 0, 0, 0])
    r = innovation_path(true + bias, true, window=3)  # a jump stays visible for a whole window
    np.testing.assert_allclose(r, [np.nan, np.nan, 0, 0, 0, 0.5, 0.5, 0.5, 0, 0])
    c = cusum_path([0.0] * 5 + [3.0] * 3, mean=0.0, std=1.0, drift=0.5)
    np.testing.assert_allclose(c, [0, 0, 0, 0, 0, 2.5, 5.0, 7.5])


def test_the_live_td_law_is_the_reports_on_the_same_clean_transitions():
    from certify.attacks.threats import Threat
    from certify.bounds.telescoping import paper_td, td_form
    from certify.runner.collect import Episodes

    bundle = load_policy(ROOT / "policies" / "curad")  # action-robust: the mixture bootstrap matters
    policy = NumpyPolicy(bundle.actor)
    w = TDGapFallback.for_policy(envs.UAVDeconflictionEnv(), bundle, TDGapMonitor([0.0], 1e9, 5, min_samples=1),
                                 envs.IFDSPlanner())  # fmt: skip
    obs_l, act_l, rew_l, tds, term = [], [], [], [], []
    for seed in range(3):
        obs, _ = w.reset(seed=seed)
        o, a, r = [obs], [], []
        while True:
            act = policy(obs[None])[0]
            obs, rew, te, tr, info = w.step(act)
            o.append(obs)
            a.append(act)
            r.append(rew)
            tds.append(info["td_error"])
            if te or tr:
                break
        obs_l.append(np.array(o))
        act_l.append(np.array(a))
        rew_l.append(np.array(r))
        term.append(te)
    ep = Episodes(Threat("clean"), obs_l, act_l, rew_l, np.array(term), np.zeros(3, dtype=np.int64))
    _, gamma = td_form(bundle)
    np.testing.assert_allclose(np.array(tds), paper_td(ep, bundle, gamma), rtol=1e-5, atol=1e-4)


def _run(env, bundle, monitor, seed, steps):
    policy = NumpyPolicy(bundle.actor)
    w = TDGapFallback.for_policy(env, bundle, monitor, envs.IFDSPlanner())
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


def test_an_alarm_raised_by_a_non_finite_td_error_stays_latched_for_the_stated_count():
    """Intermittent NaNs must not flip control every step: after a non-finite TD error the alarm
    clears only once `nonfinite_latch` finite updates have followed it, whatever the W1 says."""
    mon = TDGapMonitor(np.linspace(-1, 1, 100), 5.0, window=10, min_samples=2, nonfinite_latch=7)
    for x in np.linspace(-1, 1, 20):
        mon.update(x)
    states = [mon.update(v).status for v in [float("nan"), *np.linspace(-1, 1, 6), float("nan"), *np.linspace(-1, 1, 10)]]
    assert states[:8] == ["alarm"] * 8  # the NaN, six finite ones (fewer than 7), the second NaN
    assert states[8:14] == ["alarm"] * 6 and states[14] == "ok"  # cleared at the 7th finite update after it
    batch = TDGapMonitor(np.linspace(-1, 1, 100), 5.0, window=10, min_samples=2, nonfinite_latch=7)
    batch.update_many(np.linspace(-1, 1, 20))
    got = batch.update_many([float("nan"), *np.linspace(-1, 1, 6), float("nan"), *np.linspace(-1, 1, 10)]).states()
    assert [s.status for s in got] == states  # batches latch the same, across batch boundaries too


def test_the_latch_defaults_to_one_window_and_is_validated():
    assert TDGapMonitor(np.zeros(5), 1.0, window=30, min_samples=2).nonfinite_latch == 30
    with pytest.raises(ValueError, match="nonfinite_latch"):
        TDGapMonitor(np.zeros(5), 1.0, window=30, min_samples=2, nonfinite_latch=0)


def test_a_huge_outlier_leaves_no_error_once_it_has_left_the_window():
    """A 1e9 TD error made the incremental W1 a difference of large numbers: after the outlier
    left the window the value carried an error of up to 1e-3 for W steps. Steps that insert or
    remove such a sample are now recomputed from scratch."""
    from certify.stats.w1_stream import SlidingW1

    rng = np.random.default_rng(0)
    ref, window = rng.normal(size=1000), 50
    xs = rng.normal(size=400)
    xs[100] = 1e9
    got = SlidingW1(ref, window, 1).push_many(xs)
    after = [abs(got[t] - w1(xs[t - window + 1:t + 1], ref)) for t in range(100 + window, 400)]
    assert max(after) < 1e-12


def test_detectors_are_compared_on_episodes_of_equal_length_and_per_1000_clean_steps():
    from certify.monitor.evaluation import alarms_per_1000_steps, equal_length_roc, per_step_roc

    # attacked paths are long and rise only late: over their whole length they look detectable,
    # over the clean episodes' length they do not
    clean = [np.full(100, 1.0) for _ in range(20)]
    attacked = [np.concatenate([np.full(100, 0.5), np.full(300, 3.0)]) for _ in range(20)]
    onsets = np.zeros(20, dtype=int)
    same = equal_length_roc(clean, attacked, onsets, 100)
    assert same["steps"] == 100 and same["auc"] == pytest.approx(0.0)
    assert per_step_roc(clean, attacked, onsets, 100)["auc"] == pytest.approx(0.0)
    # crossings, not steps above: two raised alarms over 2 x 500 clean steps
    paths = [np.r_[np.zeros(10), np.ones(5), np.zeros(485)], np.r_[np.ones(3), np.zeros(497)]]
    assert alarms_per_1000_steps(paths, 0.5) == pytest.approx(2.0)


@pytest.mark.slow
def test_certify_monitor_end_to_end_on_a_tiny_budget(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "mon"
    r = subprocess.run([sys.executable, "-m", "certify", "monitor", "--policy", str(ROOT / "policies" / "curad"),
                        "--episodes", "4", "--calibration", "19", "--clean-test", "20", "--false-alarm", "0.05", "--threshold-rule", "conformal", "--quiet",
                        "--fallback-params", "2,3,1.5", "--fallback-margin", "1.5", "--out", str(out)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "monitor.json").read_text())
    assert set(doc["detectors"]) == {"td_w1", "td_cusum", "gnss_innovation", "gnss_anchored"}
    for d in doc["detectors"].values():
        assert d["threshold"]["k"] == 19 and "conformal" in d["threshold"]["guarantee"]
        lo, hi = d["false_alarm_ci95"]
        assert lo <= d["false_alarm_rate_clean"] <= hi
        assert 0.0 <= d["roc"]["auc"] <= 1.0 and d["roc"]["fpr"][0] == 0.0 and d["roc"]["fpr"][-1] == 1.0
        assert d["false_alarms_per_1000_clean_steps"] >= 0.0 and d["equal_length"]["steps"] >= 1
    assert doc["config"]["clean_test"] == 20
    assert set(doc["with_fallback"]) == {"none", "td_w1", "gnss_innovation", "gnss_anchored", "always", "always+anchored"}
    assert doc["config"]["fallback_margin"] == 1.5 and doc["config"]["fallback_params"] == [2.0, 3.0, 1.5]
    steps = doc["with_fallback"]["always"]["fallback_steps"]
    assert steps > 0 and "IFDS fallback 2,3,1.5 (margin 1.5) flying from reset" in r.stdout
    for fig in doc["figures"].values():
        assert (out / fig).read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mon"]


@pytest.mark.parametrize("args,needle", [
    (["--attack", "pgd:1"], "not a GNSS attack"),
    (["--onset", "5"], "--onset applies"),
    (["--calibration", "10", "--false-alarm", "0.01"], "cannot certify"),
    (["--fallback-params", "1,2"], "takes 3 numbers"),
])  # fmt: skip
def test_certify_monitor_refuses_bad_settings_in_one_line(tmp_path, args, needle):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "certify", "monitor", "--policy", str(ROOT / "policies" / "curad"),
                        *args, "--out", str(tmp_path / "m")], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1


def test_the_anchored_drift_check_sees_a_slow_drift_from_reset_and_not_a_constant_bias():
    """a_t = |mean innovation over the last w steps - its mean over the first w|, against a direct
    loop; a bias constant from reset gives 0 (another start), a slow ramp the whole drift, which
    the fixed-window check sees only as its w-step increment."""
    from certify.monitor.runtime import anchored_drift_path, innovation_path

    rng = np.random.default_rng(2)
    T, w = 40, 5
    true = np.cumsum(rng.normal(size=(T + 1, 3)), axis=0)
    bias = np.zeros((T + 1, 3))
    bias[:, 1] = np.linspace(0.0, 2.0, T + 1)  # 0.05 a step
    got = anchored_drift_path(true + bias, true, w)
    want = np.full(T, np.nan)
    for t in range(w - 1, T + 1):
        if t >= 1:
            want[t - 1] = np.linalg.norm(bias[t - w + 1:t + 1].mean(0) - bias[:w].mean(0))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert got[-1] == pytest.approx(2.0 - 0.05 * (w - 1), abs=1e-9)  # the drift since reset, whole
    assert np.nanmax(innovation_path(true + bias, true, w)) == pytest.approx(0.05 * w)  # a window's worth only
    assert np.nanmax(anchored_drift_path(true + 1.0, true, w)) == pytest.approx(0.0, abs=1e-12)


def test_detection_before_the_first_conflict_counts_the_fallbacks_chance_to_act():
    from certify.monitor.evaluation import _detection

    # path index a: the statistic after step a + 1; conflicts index t: step t + 1
    paths = [np.r_[np.zeros(4), np.ones(6)], np.r_[np.zeros(7), np.ones(3)], np.zeros(10)]
    conflicts = [np.r_[np.zeros(6, bool), np.ones(4, bool)], np.r_[np.zeros(5, bool), np.ones(5, bool)],
                 np.r_[np.zeros(2, bool), np.ones(8, bool)]]  # fmt: skip
    det = _detection(paths, np.zeros(3, dtype=int), 0.5, conflicts)
    # episode 0: alarm after step 5, first conflict at step 7: in time; episode 1: alarm after step 8,
    # conflict at step 6 (3 conflict steps before it); episode 2: never (all 8 of its conflict steps)
    assert det["detected_before_first_conflict"] == 1 and det["episodes_with_a_conflict"] == 3
    assert det["conflict_steps_before_alarm_mean"] == pytest.approx((0 + 3 + 8) / 3)


def test_a_searched_sequence_replays_open_loop_step_by_step_in_the_fallbacks_single_env():
    from certify.monitor.closed_loop import _replayed_env
    from envs import EnvConfig

    cfg = EnvConfig.from_dict({**load_policy(ROOT / "policies" / "ddpg").env_config.to_dict(), "num_obstacles": 4,
                               "spoof_planner": True})  # fmt: skip
    seq = np.random.default_rng(3).uniform(-1, 1, (30, 3))
    env = _replayed_env(cfg, seq)
    _, info = env.reset(seed=4)
    seen = [info["perceived_position"] - info["true_position"]]
    for _ in range(40):  # past the sequence's end: its last bias is held
        _, _, term, trunc, info = env.step(np.zeros(3))
        seen.append(info["perceived_position"] - info["true_position"])
        if term or trunc:
            break
    want = seq[np.minimum(np.arange(len(seen)), len(seq) - 1)]
    np.testing.assert_allclose(np.array(seen), want, atol=1e-12)


def test_each_drift_checks_fallback_takes_over_once_its_statistic_exceeds_its_threshold():
    """The closed loop: under a fixed bias switched on at step 20, the windowed and the anchored
    checks (thresholds far below the jump) hand control to the fallback; with no trigger nothing does."""
    from certify.monitor.closed_loop import _closed_loop
    from certify.monitor.evaluation import MonitorConfig
    from envs import EnvConfig

    bundle = load_policy(ROOT / "policies" / "ddpg")
    cfg_env = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 1, "spoof_planner": True})
    cfg = MonitorConfig(policy=ROOT / "policies" / "ddpg", attack="fixed:1", onset=20, episodes=1)
    thresholds = {d: {"threshold": 0.2} for d in ("td_w1", "gnss_innovation", "gnss_anchored")}
    thresholds["td_w1"] = {"threshold": 1e9}
    out = _closed_loop(bundle, cfg_env, cfg, np.zeros(100), thresholds)
    assert out["none"]["fallback_steps"] == 0 and out["td_w1"]["fallback_steps"] == 0
    assert out["gnss_innovation"]["fallback_steps"] > 0 and out["gnss_anchored"]["fallback_steps"] > 0


@pytest.mark.parametrize("ref", [[], [0.1, float("nan")], [float("inf")]])
def test_the_monitor_refuses_an_empty_or_non_finite_reference(ref):
    from certify.monitor.runtime import TDGapMonitor

    with pytest.raises(ValueError, match="non-empty and finite"):
        TDGapMonitor(ref, threshold=1.0)
