"""The attacked episodes flown again in closed loop with the IFDS fallback (`certify monitor`,
step 5 of certify.monitor.evaluation): the fallback takes over while a detector alarms."""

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
    out = {}
    # "none": the same single-env flights with no fallback, the baseline measured the same way (a
    # single env and the batched one agree to ~1e-13 per step, which a closed loop near a conflict
    # can amplify into another trajectory: measured on a searched episode)
    for trigger in ("none", "td_w1", "gnss_innovation", "gnss_anchored"):
        t = thresholds[trigger]["threshold"] if trigger != "none" else math.inf
        conflicts, min_clear, success, handed = [], [], [], []
        for i in range(cfg.episodes):
            env = _attacked_env(env_cfg, cfg) if replay is None else _replayed_env(env_cfg, replay[i])
            planner = envs.IFDSPlanner()
            if trigger == "td_w1":
                mon = TDGapMonitor(ref, t, window=cfg.window, min_samples=cfg.min_samples, hysteresis=0.8)
                env = TDGapFallback.for_policy(env, bundle, mon, planner)
            obs, info = env.reset(seed=cfg.seed + i)
            innov = [info["perceived_position"] - info["true_position"]]
            alarm, c, m, fb = False, 0, info["clearance_true"], 0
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
                    elif not alarm and trigger == "gnss_anchored" and len(innov) >= w:
                        if len(innov) == w:  # the first window's mean fix: fixed from here on
                            anchor = np.mean(innov, axis=0)
                        if float(np.linalg.norm(np.mean(innov[-w:], axis=0) - anchor)) > t:
                            alarm = True  # dead reckoning from the first window's mean fix
                            env.unwrapped.navigation_bias(anchor)
                c += bool(info["conflict"])
                m = min(m, info["clearance_true"])
                if term or trunc:
                    break
            conflicts.append(c)
            min_clear.append(m)
            success.append(bool(term))
            handed.append(fb)
        out[trigger] = {"conflict_steps": float(np.mean(conflicts)), "min_clearance_true": float(np.mean(min_clear)),
                        "clear_throughout": float(np.mean(np.asarray(min_clear) > 0)),
                        "success": float(np.mean(success)), "fallback_steps": float(np.mean(handed))}  # fmt: skip
    return out
