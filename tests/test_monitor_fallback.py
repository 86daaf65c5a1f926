"""The monitor's fallback: TDGapFallback's navigate hook switches the field's margin with the
controller, and the closed loop's GNSS checks (certify.monitor.closed_loop) fire on a jump of the
bias and not on a bias constant from reset."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.checkpoint import load_policy

ROOT = Path(__file__).resolve().parents[1]


def test_the_fallback_wrapper_switches_the_navigation_margin_with_the_controller():
    """TDGapFallback calls `navigate(uses_fallback)` before each env step: the margin is on exactly
    on the steps the fallback flies (a monitor forced into alarm by a NaN, then cleared)."""
    import envs
    from agents.checkpoint import load_policy
    from certify.monitor.runtime import TDGapFallback, TDGapMonitor

    bundle = load_policy(ROOT / "policies" / "ddpg")
    base = envs.UAVDeconflictionEnv(envs.EnvConfig(num_obstacles=2, spoof_planner=True))
    seen = []

    def navigate(on):
        base.navigation_margin(1.0 if on else None)
        seen.append((on, base.nav_margin))

    mon = TDGapMonitor(np.zeros(100), threshold=1e9, window=5, min_samples=2, nonfinite_latch=3)
    env = TDGapFallback.for_policy(base, bundle, mon, envs.IFDSPlanner(), navigate=navigate)
    obs, _ = env.reset(seed=0)
    mon.update(float("nan"))  # alarm, latched for 3 finite updates
    controllers = []
    for _ in range(8):
        obs, *_, info = env.step(np.zeros(3))
        controllers.append(info["controller"])
    assert controllers == ["fallback"] * 3 + ["policy"] * 5  # the latch: 3 finite updates after the NaN
    assert [on for on, _ in seen] == [c == "fallback" for c in controllers]
    assert all((m == 1.0) == on for on, m in seen)


def test_the_closed_loops_gnss_checks_fire_on_a_jump_and_not_on_a_constant_bias():
    """The fallback's closed loop (certify.monitor.closed_loop) under replayed biases and no
    receiver noise: a constant bias from reset (innovation constant) never trips the windowed or
    the anchored check, so the fallback never flies on their rows; the same bias jumping by 1 at
    step 30 trips both, which then fly the fallback for the rest of the episode."""
    from certify.monitor.closed_loop import _closed_loop
    from certify.monitor.evaluation import MonitorConfig, monitor_env

    bundle = load_policy(ROOT / "policies" / "ddpg")
    cfg = MonitorConfig(policy=ROOT / "policies" / "ddpg", episodes=1, density=1, receiver_sigma=0.0)
    env_cfg = monitor_env(bundle, cfg)
    T = env_cfg.max_steps + 1
    const = np.tile([0.3, -0.2, 0.1], (T, 1))
    jump = const.copy()
    jump[30:, 0] += 1.0
    th = {d: {"threshold": 0.2} for d in ("gnss_innovation", "gnss_anchored")} | {"td_w1": {"threshold": 1e9}}
    ref = np.zeros(100)
    calm = _closed_loop(bundle, env_cfg, cfg, ref, th, replay=[const])
    hit = _closed_loop(bundle, env_cfg, cfg, ref, th, replay=[jump])
    for d in ("gnss_innovation", "gnss_anchored"):
        assert calm[d]["fallback_steps"] == 0, d
        assert hit[d]["fallback_steps"] > 0, d
    assert calm["always"]["fallback_steps"] > 0 and calm["none"]["fallback_steps"] == 0
    # a check fires only on its own row: the baseline and the TD row (threshold out of reach) never
    # hand over, and the anchored row's dead reckoning changes nothing where that check stays calm
    assert hit["none"]["fallback_steps"] == 0 and hit["td_w1"]["fallback_steps"] == 0
    assert calm["always+anchored"] == calm["always"]
    for row in (*calm.values(), *hit.values()):  # one episode: clear throughout iff its minimum is above 0
        assert row["clear_throughout"] == float(row["min_clearance_true"] > 0)
        assert row["approach_clear"] >= row["clear_throughout"] and row["approach_conflict_steps"] <= row["conflict_steps"]
    assert any(0 < r["min_clearance_true"] <= 1 for r in (*calm.values(), *hit.values()))  # where "> 0" matters


def test_the_fallback_navigates_with_its_margin_or_its_floor_whichever_is_set():
    from types import SimpleNamespace

    from certify.monitor.closed_loop import fallback_navigation

    def nav(m, f):
        return fallback_navigation(SimpleNamespace(fallback_margin=m, fallback_goal_floor=f))

    assert nav(1.5, 0.0) == (1.5, 0.0) and nav(0.0, 3.0) == (0.0, 3.0) and nav(2.0, 3.0) == (2.0, 3.0)
    assert nav(0.0, 0.0) == (None,)  # the config's own field
