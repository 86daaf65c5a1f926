"""The attacked episodes flown again in closed loop with the IFDS fallback (`certify monitor`,
step 5 of certify.monitor.evaluation): the fallback takes over while a detector alarms, its
field kept `MonitorConfig.fallback_margin` away from the obstacles while it flies; and the
fallback flying from reset, the bound on what any switch to it can do."""

from __future__ import annotations

import math

import numpy as np

from certify.attacks.threats import Threat

from .runtime import TDGapFallback, TDGapMonitor


def attack_of(cfg) -> Threat:
    """The monitored attack: cfg.attack with cfg.onset as its onset= (when given; cfg: a
    certify.monitor.evaluation.MonitorConfig)."""
    th = Threat.parse(cfg.attack)
    if cfg.onset:
        if "onset" not in th.kind_info.params:
            raise ValueError(f"--onset applies to a threat that takes onset=, not {th.spec()}")
        th = Threat(th.kind, th.budget, (*th.params, ("onset", cfg.onset)))
    return th


def _numpy_policy(bundle):
    from agents.networks import NumpyPolicy

    return NumpyPolicy(bundle.actor)


def _attacked_env(env_cfg, cfg):
    import envs

    return attack_of(cfg).single_env(envs.UAVDeconflictionEnv(config=env_cfg))


def _replayed_env(env_cfg, biases: np.ndarray):
    """A single env flying a recorded bias sequence (T + 1, 3) open loop: a searched oracle's answer
    for that episode, replayed whatever the closed loop does."""
    import envs
    from envs.row_attacks import RowScheduleAttack
    from envs.spoofing import SpoofingWrapper

    return SpoofingWrapper(envs.UAVDeconflictionEnv(config=env_cfg), RowScheduleAttack(np.asarray(biases)[None]))


def fallback_navigation(cfg) -> tuple:
    """How the fallback's field navigates while it flies: UAVDeconflictionEnv.navigation_margin's
    arguments, (margin, goal floor), or (None,) where neither is set (the config's own field)."""
    if cfg.fallback_margin or cfg.fallback_goal_floor:
        return float(cfg.fallback_margin), float(cfg.fallback_goal_floor)
    return (None,)


def _closed_loop(bundle, env_cfg, cfg, ref: np.ndarray, thresholds: dict, replay=None) -> dict:
    """The attacked episodes again (same seeds), with the IFDS planner flying while a detector is
    in alarm: once triggered by the TD monitor (`TDGapFallback`, hysteresis 0.8), once by each GNSS
    drift check (latched: dead reckoning for the rest of the episode once spoofing is seen; the
    windowed check trusts the fix before its window, the anchored one the mean fix of the first
    window). replay: per episode the bias sequence to fly open loop (a searched oracle's), else the
    attack's own single env."""
    import envs

    policy = _numpy_policy(bundle)
    w = cfg.innovation_window
    field_nav = fallback_navigation(cfg)
    changed = field_nav != (None,)
    goal = np.asarray(env_cfg.goal, dtype=np.float64)
    out = {}
    # "none": the same single-env flights with no fallback, the baseline measured the same way (a
    # single env and the batched one agree to ~1e-13 per step, which a closed loop near a conflict
    # can amplify into another trajectory: measured on a searched episode); "always": the fallback
    # flying every step from reset, the best a switch to it can do (what no detector needs to see);
    # "always+anchored": that, and dead reckoning from the first window's fix once gnss_anchored fires
    for trigger in ("none", "td_w1", "gnss_innovation", "gnss_anchored", "always", "always+anchored"):
        check = "gnss_anchored" if trigger == "always+anchored" else trigger
        t = thresholds[check]["threshold"] if check in thresholds else math.inf
        conflicts, min_clear, success, handed, approach, approach_clear = [], [], [], [], [], []
        for i in range(cfg.episodes):
            env = _attacked_env(env_cfg, cfg) if replay is None else _replayed_env(env_cfg, replay[i])
            planner = envs.IFDSPlanner(*cfg.fallback_params)
            if trigger == "td_w1":
                mon = TDGapMonitor(ref, t, window=cfg.window, min_samples=cfg.min_samples, hysteresis=0.8)
                env = TDGapFallback.for_policy(env, bundle, mon, planner, navigate=None if not changed else (
                    lambda on, e=env, nav=field_nav: e.unwrapped.navigation_margin(*(nav if on else (None,)))))  # fmt: skip
            obs, info = env.reset(seed=cfg.seed + i)
            if trigger.startswith("always"):  # the fallback from reset, on the GNSS fix until a check fires
                env.unwrapped.navigation_margin(*field_nav)
            innov = [info["perceived_position"] - info["true_position"]]
            alarm, c, m, fb = trigger.startswith("always"), 0, info["clearance_true"], 0
            reckoning = False  # always+anchored: dead reckoning once the anchored check fires
            arrived, c_app, m_app = False, 0, info["clearance_true"]
            while True:
                if trigger == "td_w1":
                    obs, _, term, trunc, info = env.step(policy(obs[None])[0])
                    fb += info["controller"] == "fallback"
                else:
                    act = planner(obs) if alarm else policy(obs[None])[0]
                    fb += alarm
                    obs, _, term, trunc, info = env.step(act)
                    innov.append(info["perceived_position"] - info["true_position"])
                    if not alarm and trigger == "gnss_innovation" and len(innov) > w:
                        if float(np.linalg.norm(innov[-1] - innov[-1 - w])) > t:
                            # a receiver caught spoofing is not trusted again in this episode: from
                            # now on navigate on the dead-reckoned position, the last fix before
                            # the detection window plus the displacement flown since, i.e.
                            # P + (P̃ - P) at that fix
                            alarm = True
                            env.unwrapped.navigation_bias(innov[-1 - w])
                            env.unwrapped.navigation_margin(*field_nav)
                    elif check == "gnss_anchored" and not reckoning and len(innov) >= w:
                        if len(innov) == w:  # the first window's mean fix: fixed from here on
                            anchor = np.mean(innov, axis=0)
                        if float(np.linalg.norm(np.mean(innov[-w:], axis=0) - anchor)) > t:
                            alarm = reckoning = True  # dead reckoning from the first window's mean fix
                            env.unwrapped.navigation_bias(anchor)
                            env.unwrapped.navigation_margin(*field_nav)
                c += bool(info["conflict"])
                m = min(m, info["clearance_true"])
                if not arrived:  # the approach: until the position the UAV navigates on reaches the goal
                    c_app += bool(info["conflict"])
                    m_app = min(m_app, info["clearance_true"])
                    nav = env.unwrapped.nav_bias
                    own = info["perceived_position"] if nav is None else info["true_position"] + np.asarray(nav)
                    arrived = bool(np.linalg.norm(own - goal) <= env_cfg.goal_radius)
                if term or trunc:
                    break
            approach.append(c_app)
            approach_clear.append(m_app > 0)
            conflicts.append(c)
            min_clear.append(m)
            success.append(bool(term))
            handed.append(fb)
        out[trigger] = {"conflict_steps": float(np.mean(conflicts)), "min_clearance_true": float(np.mean(min_clear)),
                        "clear_throughout": float(np.mean(np.asarray(min_clear) > 0)),
                        "success": float(np.mean(success)), "fallback_steps": float(np.mean(handed)),
                        # until the UAV's own position reaches the goal: after it, a bias from reset
                        # keeps the UAV loitering at goal - b, which no check of its fix can reveal
                        "approach_conflict_steps": float(np.mean(approach)),
                        "approach_clear": float(np.mean(approach_clear))}  # fmt: skip
    return out
