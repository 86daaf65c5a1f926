"""`certify monitor`: does the TD-gap monitor detect an attack, how fast, at what false-alarm rate,
against which baselines, and does its fallback help?

Protocol (every episode, clean or attacked, flies one receiver: the environment's, with noise
σ = `receiver_sigma`, 0.05 by default, i.i.d. per coordinate and step, envs/receiver.py):
1. reference TD law: the policy's TD errors (its own TD form, `certify.bounds.telescoping.td_form`) on
   `episodes` clean episodes;
2. calibration: per-episode maxima of each detector's statistic on `calibration` further clean
   episodes give its threshold at the false-alarm rate α (certify.monitor.calibration: "pac", the
   default, false alarms <= α with probability >= 1 - δ over the calibration drawn; "conformal",
   <= α on average over calibration draws);
3. test: `clean_test` new clean episodes (the false alarms measured) and `episodes` attacked ones
   (onset: the first step the attack's bias is nonzero; detection delay: first alarm at or after
   it, minus it; an alarm before the onset is a false alarm; an episode that ends before the
   detector's statistic exists after the onset, its window still warming up, is "undecided",
   counted apart from the misses);
4. ROC over thresholds from the per-episode maxima (clean test vs attacked after onset), and on
   windows of equal length L for real: clean [0, L), attacked [onset, onset + L);
5. with `fallback="ifds"`, the attacked episodes again in closed loop, the IFDS planner flying
   while a detector (the TD monitor, or the GNSS drift check) alarms at its calibrated threshold:
   conflicts, minimum true clearance and success, with and without it. In the faithful mode the
   planner's flow field would run on the spoofed position too; the drift check's fallback
   therefore stops trusting GNSS and navigates on the dead-reckoned position (the last fix before
   its detection window plus the displacement flown since). The TD monitor knows no position, so
   its fallback (`TDGapFallback`) keeps the GNSS position. In the observation-only mode the
   planner's field uses the true position either way.
Detectors: the TD monitor (sliding-window W1 to the reference), CUSUM on the standardized TD
errors, the GNSS dead-reckoning drift check (the GNSS position's change over a window against the
displacement flown; needs no learning), and the same check anchored at reset (the mean
innovation now against its mean over the first window: a drift since reset, however slow).
Any GNSS threat of the suite can be monitored; in the closed loop with the fallback a searched
oracle (no single-env form) has each episode's found sequence replayed open loop, and says so.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from certify.attacks.threats import Threat, ThreatContext
from certify.bounds.telescoping import paper_td, td_form
from certify.runner.collect import Episodes, collect

from .calibration import threshold as calibrated
from .closed_loop import _closed_loop, attack_of
from .runtime import anchored_drift_path, cusum_path, innovation_path, w1_path

RECORD = ("perceived_position", "true_position", "attack_bias", "clearance_true")
CLEAN_RECORD = tuple(k for k in RECORD if k != "attack_bias")  # a clean flight has no attacker's bias
CLEAN = Threat("clean")
RECEIVER_SIGMA = 0.05  # the receiver noise every condition of a monitor run flies (a real receiver is never exact)
# an attacked episode whose bias moves by less than this (units, Euclidean) from its value at reset
# is "constant from reset": with the UAV's own information (GNSS against the displacement flown) it
# looks like another start, so no detector of this kind can see it (docs/MONITOR.md)
DRIFT_FLOOR = 0.01
DETECTORS = ("td_w1", "td_cusum", "gnss_innovation", "gnss_anchored")


@dataclass
class MonitorConfig:
    policy: Path
    attack: str = "dynamic"  # dynamic | fixed:<bias>
    onset: int = 0  # fixed attack only: the step the bias switches on
    density: int = 4
    episodes: int = 100
    calibration: int = 200
    clean_test: int = 500  # clean episodes on which the false alarms are counted
    false_alarm: float = 0.01
    threshold_rule: str = "pac"  # pac (training-conditional, at confidence 1 - threshold_delta) | conformal (marginal)
    threshold_delta: float = 0.05
    window: int = 50
    min_samples: int = 20
    innovation_window: int = 10
    cusum_drift: float = 0.5
    fallback: str = "ifds"  # ifds | none
    fallback_params: tuple[float, float, float] = (1.0, 1.5, 1.5)  # the IFDS fallback's (ρ0, σ0, θ)
    # while the fallback flies, its field avoids each obstacle as if this much larger
    # (UAVDeconflictionEnv.navigation_margin): above the position error no detector removes, its
    # field's clearance implies the true one (docs/MONITOR.md)
    fallback_margin: float = 0.0
    # and its field keeps avoiding obstacles as if the goal were at least this far
    # (EnvConfig.planner_goal_floor): IFDS fades them out near the goal, where a UAV under a bias
    # from reset circles the goal it believes reached
    fallback_goal_floor: float = 0.0
    faithful: bool = True  # GNSS spoofing moves the flow field's position too (spoof_planner)
    receiver_sigma: float = RECEIVER_SIGMA  # the env's receiver noise, the same in every condition
    seed: int = 0


def monitor_env(bundle, cfg: MonitorConfig):
    """The one environment of a monitor run: the policy's, at the run's density, mode and receiver."""
    from envs import EnvConfig

    return EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": cfg.density,
                                "spoof_planner": cfg.faithful, "receiver_sigma": cfg.receiver_sigma})  # fmt: skip


def _episodes(bundle, env_cfg, condition: Threat, n: int, seed: int) -> Episodes:
    record = RECORD if condition.kind_info.attack else CLEAN_RECORD
    return collect(bundle.actor, env_cfg, condition, n, seed=seed, record=record, context=ThreatContext(victim=bundle))


def _per_episode_td(ep: Episodes, bundle, gamma: float) -> list[np.ndarray]:
    td = paper_td(ep, bundle, gamma)
    cuts = np.cumsum([len(r) for r in ep.rew])[:-1]
    return np.split(td, cuts)


def _paths(ep: Episodes, tds: list[np.ndarray], ref: np.ndarray, cfg: MonitorConfig) -> dict[str, list[np.ndarray]]:
    """Each detector's statistic after every step of every episode."""
    mu, sd = float(ref.mean()), float(ref.std())
    out = {d: [] for d in DETECTORS}
    for i, td in enumerate(tds):
        out["td_w1"].append(w1_path(ref, td, cfg.window, cfg.min_samples))
        out["td_cusum"].append(cusum_path(td, mu, sd, cfg.cusum_drift))
        seen, flown = ep.info["perceived_position"][i], ep.info["true_position"][i]
        out["gnss_innovation"].append(innovation_path(seen, flown, cfg.innovation_window))
        out["gnss_anchored"].append(anchored_drift_path(seen, flown, cfg.innovation_window))
    return out


def _max(path: np.ndarray, start: int = 0) -> float:
    p = path[start:]
    p = p[np.isfinite(p)]
    return float(p.max()) if p.size else -math.inf


def _onsets(ep: Episodes) -> np.ndarray:
    """The step index (1-based, as the statistics are) at which the attack's bias is first nonzero;
    -1 where it never is."""
    out = np.full(ep.n, -1)
    for i, b in enumerate(ep.info["attack_bias"]):
        on = np.flatnonzero(np.linalg.norm(b[1:], axis=1) > 0)
        out[i] = on[0] if on.size else -1
    return out


def roc(clean: np.ndarray, attacked: np.ndarray) -> dict:
    """ROC of the rule 'alarm when the episode maximum exceeds t', over every t; AUC by the
    trapezoid rule (equals P(attacked max > clean max) + ties/2)."""
    ts = np.unique(np.concatenate([clean, attacked]))[::-1]
    fpr = np.array([0.0] + [float(np.mean(clean >= t)) for t in ts])
    tpr = np.array([0.0] + [float(np.mean(attacked >= t)) for t in ts])
    return {"fpr": fpr.tolist(), "tpr": tpr.tolist(), "auc": float(np.trapezoid(tpr, fpr))}


def alarms_per_1000_steps(paths: list[np.ndarray], threshold: float) -> float:
    """Alarms raised (the statistic crossing above the threshold) per 1,000 clean steps."""
    raised = steps = 0
    for p in paths:
        above = np.nan_to_num(p, nan=-np.inf) > threshold
        raised += int(above[0]) + int(np.sum(above[1:] & ~above[:-1])) if above.size else 0
        steps += p.size
    return 1000.0 * raised / steps if steps else math.nan


def equal_length_roc(clean: list[np.ndarray], attacked: list[np.ndarray], onsets: np.ndarray, length: int) -> dict:
    """The per-episode ROC on windows of `length` steps each, so that no detector wins by path
    length: a clean episode's first `length` steps, an attacked one's `length` steps from its
    onset; episodes too short for the window (or never attacked) are left out and counted."""
    c = np.array([_max(p[:length]) for p in clean if len(p) >= length])
    a = np.array([_max(p[on:on + length]) for p, on in zip(attacked, onsets, strict=True)
                  if on >= 0 and len(p) - on >= length])  # fmt: skip
    out = roc(c, a) if a.size and c.size else {"fpr": [], "tpr": [], "auc": None}
    return {"steps": length, "clean_episodes": int(c.size), "attacked_episodes": int(a.size),
            "left_out": int(len(clean) - c.size + len(attacked) - a.size), **out}  # fmt: skip


def common_window(clean: list[np.ndarray], attacked: list[np.ndarray], onsets: np.ndarray) -> int:
    """The longest window every clean episode and every attacked one (from its onset) can fill."""
    after = [len(p) - on for p, on in zip(attacked, onsets, strict=True) if on >= 0]
    return int(max(1, min([len(p) for p in clean] + after)))


def per_step_roc(clean: list[np.ndarray], attacked: list[np.ndarray], onsets: np.ndarray, length: int) -> dict:
    """AUC over single steps, windows as equal_length_roc's (clean [0, length), attacked [onset,
    onset + length)): P(an attacked step's statistic exceeds a clean step's), ties half (Mann-Whitney)."""
    from scipy.stats import mannwhitneyu

    c = np.concatenate([p[:length] for p in clean])
    a = np.concatenate([p[on:on + length] for p, on in zip(attacked, onsets, strict=True) if on >= 0] or
                       [np.empty(0)])  # fmt: skip
    c, a = c[np.isfinite(c)], a[np.isfinite(a)]
    if not (c.size and a.size):
        return {"steps": length, "auc": None}
    u = mannwhitneyu(a, c, alternative="two-sided").statistic
    return {"steps": length, "clean_steps": int(c.size), "attacked_steps": int(a.size), "auc": float(u / (a.size * c.size))}


def _detection(paths: list[np.ndarray], onsets: np.ndarray, threshold: float, conflicts=None) -> dict:
    """Detections, delays and misses over the attacked episodes; `undecided`: episodes that ended
    before the statistic existed after the onset (a window still warming up), not counted missed.
    conflicts: per episode, (T,) whether step t + 1 was a conflict (true clearance <= 0); then also
    the episodes detected before their first conflict (the alarm after step a + 1 < its step: the
    fallback could act first) and the conflict steps flown before the alarm (all, if none)."""
    delays, early, missed, inactive, undecided = [], 0, 0, 0, 0
    with_conflict = in_time = 0
    before_alarm = []
    for i, (path, on) in enumerate(zip(paths, onsets, strict=True)):
        alarm = np.flatnonzero(np.nan_to_num(path, nan=-np.inf) > threshold)
        if on < 0:
            inactive += 1
            continue
        if conflicts is not None:
            c = np.asarray(conflicts[i], dtype=bool)
            first = np.flatnonzero(c)
            raised = alarm[alarm >= on]
            at = int(raised[0]) + 1 if raised.size else len(c) + 1  # the step after which it alarms
            before_alarm.append(int(c[: at].sum()))
            if first.size:
                with_conflict += 1
                in_time += bool(at < first[0] + 1)
        if alarm.size and alarm[0] < on:
            early += 1
        after = alarm[alarm >= on]
        if after.size:
            delays.append(int(after[0] - on))
        elif not np.isfinite(path[on:]).any():
            undecided += 1
        else:
            missed += 1
    n_active = len(paths) - inactive
    d = np.asarray(delays, dtype=float)
    extra = {} if conflicts is None else {
        "episodes_with_a_conflict": with_conflict, "detected_before_first_conflict": in_time,
        "detected_before_first_conflict_rate": in_time / with_conflict if with_conflict else None,
        "conflict_steps_before_alarm_mean": float(np.mean(before_alarm)) if before_alarm else None}  # fmt: skip
    return {**extra, "attack_active_episodes": n_active, "detected": len(delays), "missed": missed, "undecided": undecided,
            "alarm_before_onset": early, "detection_rate": len(delays) / n_active if n_active else None,
            "delay_mean": float(d.mean()) if d.size else None, "delay_median": float(np.median(d)) if d.size else None,
            "delays": delays}  # fmt: skip


def _clopper_pearson(k: int, n: int) -> list[float]:
    """Exact 95% interval of a binomial proportion k/n."""
    from scipy.stats import beta

    lo = 0.0 if k == 0 else float(beta.ppf(0.025, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(0.975, k + 1, n - k))
    return [lo, hi]


def _json_path(p: np.ndarray) -> list:
    return [float(v) if np.isfinite(v) else None for v in p]  # None while the statistic warms up


def run_monitor_eval(cfg: MonitorConfig, progress=None) -> dict:
    """The whole protocol of the module docstring; returns the document `monitor.json` holds."""
    from agents.checkpoint import load_policy

    step = progress or (lambda msg: None)
    bundle = load_policy(cfg.policy)
    env_cfg = monitor_env(bundle, cfg)
    _, gamma = td_form(bundle)
    attack = attack_of(cfg)
    from certify.attacks.threats import kinds_with_single_env

    closed_loop = attack.kind_info.name in kinds_with_single_env()
    noise = CLEAN  # flown with the run's receiver, as every condition
    step("reference")
    ref_ep = _episodes(bundle, env_cfg, noise, cfg.episodes, cfg.seed + 100_000)
    ref = np.concatenate(_per_episode_td(ref_ep, bundle, gamma))
    ref = np.quantile(ref, (np.arange(1000) + 0.5) / 1000, method="inverted_cdf") if ref.size > 1000 else ref
    step("calibration")
    cal_ep = _episodes(bundle, env_cfg, noise, cfg.calibration, cfg.seed + 200_000)
    cal = _paths(cal_ep, _per_episode_td(cal_ep, bundle, gamma), ref, cfg)
    thresholds = {d: calibrated(cfg.threshold_rule, [_max(p) for p in cal[d]], cfg.false_alarm, cfg.threshold_delta)
                  for d in DETECTORS}  # fmt: skip
    step("clean test")
    clean_ep = _episodes(bundle, env_cfg, noise, cfg.clean_test, cfg.seed + 300_000)
    clean = _paths(clean_ep, _per_episode_td(clean_ep, bundle, gamma), ref, cfg)
    step("attacked")
    att_ep = _episodes(bundle, env_cfg, attack, cfg.episodes, cfg.seed)
    att = _paths(att_ep, _per_episode_td(att_ep, bundle, gamma), ref, cfg)
    onsets = _onsets(att_ep)
    conflicts = [np.asarray(c)[1:] <= 0.0 for c in att_ep.info["clearance_true"]]  # step t + 1 at index t
    drift = np.array([float(np.linalg.norm(b - b[0], axis=1).max()) for b in att_ep.info["attack_bias"]])
    moving = drift >= DRIFT_FLOOR    # attacked episodes fly longer than clean ones (335-475 against ~162 steps was measured): a
    # longer path has more chances to cross a threshold, so the detectors are also compared on
    # windows of one length L: clean [0, L), attacked [onset, onset + L)
    common = common_window(clean["td_w1"], att["td_w1"], onsets)
    detectors = {}
    for d in DETECTORS:
        t = thresholds[d]["threshold"]
        clean_max = np.array([_max(p) for p in clean[d]])
        att_max = np.array([_max(p, max(on, 0)) for p, on in zip(att[d], onsets, strict=True)])
        act = onsets >= 0
        fa = int(np.sum(clean_max > t))
        detectors[d] = {"threshold": thresholds[d], "false_alarm_rate_clean": fa / clean_max.size,
                        "false_alarm_ci95": _clopper_pearson(fa, clean_max.size),
                        "false_alarms_per_1000_clean_steps": alarms_per_1000_steps(clean[d], t),
                        "detection": _detection(att[d], onsets, t, conflicts),
                        "detection_drifting": _detection([p for p, m in zip(att[d], moving, strict=True) if m],
                                                         onsets[moving], t,
                                                         [c for c, m in zip(conflicts, moving, strict=True) if m]),
                        "roc": roc(clean_max, att_max[act]),
                        "equal_length": equal_length_roc(clean[d], att[d], onsets, common),
                        "roc_per_step": per_step_roc(clean[d], att[d], onsets, common)}  # fmt: skip
    doc = {"config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
           "policy_algorithm": bundle.meta.get("algorithm"), "gamma": gamma,
           "clean_condition": f"no attack; every condition flies the env's receiver, noise sigma {cfg.receiver_sigma:g}",
           "without_fallback": {"conflict_steps": float(att_ep.conflict_steps.mean()), "success": float(att_ep.terminated.mean()),
                                "min_clearance_true": float(np.mean([c.min() for c in att_ep.info["clearance_true"]]))},
           "detectors": detectors,
           "from_reset": {"drift_floor": DRIFT_FLOOR, "drifting_episodes": int(moving.sum()),
                          "constant_episodes": int((~moving).sum()),
                          "constant_conflict_steps_mean": float(att_ep.conflict_steps[~moving].mean()) if np.any(~moving) else None,
                          "constant_with_a_conflict": int(np.sum(att_ep.conflict_steps[~moving] > 0)),
                          "max_drift": drift.tolist(),
                          "note": "constant from reset: the bias moved by less than drift_floor from its value at "
                                  "reset; with the UAV's own information it is another start, undetectable"}}  # fmt: skip
    if cfg.fallback == "ifds":
        step("fallback")
        if closed_loop:
            doc["with_fallback"] = _closed_loop(bundle, env_cfg, cfg, ref, thresholds)
        else:
            doc["with_fallback"] = _closed_loop(bundle, env_cfg, cfg, ref, thresholds, att_ep.info["attack_bias"])
            who = ("a searched oracle" if attack.kind_info.searched else
                   "a causal attacker that plans on the batched env")  # fmt: skip
            doc["fallback_replayed"] = (f"{attack.spec()} is {who} (no single-env form): each episode's sequence, "
                                        "found against the policy alone, is replayed open loop with the fallback in "
                                        "the loop; an attacker acting against policy + monitor + fallback was not "
                                        "run")  # fmt: skip
    # every attacked episode's statistics over time, and the first 100 clean test episodes'
    doc["paths"] = {d: {"clean": [_json_path(p) for p in clean[d][:100]], "attacked": [_json_path(p) for p in att[d]]}
                    for d in DETECTORS}  # fmt: skip
    doc["onsets"] = onsets.tolist()
    return doc
