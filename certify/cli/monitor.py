"""`certify monitor`: the TD-gap monitor measured on detection (see certify.monitor.evaluation)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from certify.user_input import UserError, load_checked
from common.outputs import StagedOutput
from common.progress import progress as progress_bar


def _in_time(det: dict) -> str:
    """'k/n' of the attacked episodes with a conflict that the detector flagged before the first."""
    n = det.get("episodes_with_a_conflict")
    return "—" if not n else f"{det['detected_before_first_conflict']}/{n}"


def _pre_alarm(det: dict) -> str:
    v = det.get("conflict_steps_before_alarm_mean")
    return "—" if v is None else f"{v:.2f}"


def run_monitor_cmd(args: argparse.Namespace) -> int:
    from certify.attacks.kind import kinds
    from certify.attacks.threats import Threat
    from certify.monitor.evaluation import MonitorConfig, run_monitor_eval
    from certify.monitor.figures import monitor_figures

    try:
        attack = Threat.parse(args.attack)
    except ValueError as e:
        raise UserError(str(e)) from None
    if attack.kind_info.space != "gnss" or not attack.kind_info.attack:
        raise UserError(f"--attack {args.attack}: not a GNSS attack; the monitor measures attacks on the GNSS position "
                        f"(from reset or with an onset): {', '.join(kinds(space='gnss', attack=True))}")  # fmt: skip
    if args.onset and "onset" not in attack.kind_info.params:
        raise UserError(f"--onset applies to a threat that takes onset= ({attack.kind} does not: the dynamic attack "
                        "starts when the UAV nears an obstacle)")  # fmt: skip
    if args.onset and attack.param("onset") is not None:
        raise UserError(f"--onset and {attack.spec()} both give the onset; give it once")
    if len(args.fallback_params) != 3:
        raise UserError(f"--fallback-params takes 3 numbers (ρ0, σ0, θ), got {len(args.fallback_params)}")
    from certify.monitor.calibration import episodes_needed

    need = episodes_needed(args.threshold_rule, args.false_alarm, args.threshold_delta)
    if args.calibration < need:
        raise UserError(f"--calibration {args.calibration} clean episodes cannot certify --false-alarm {args.false_alarm:g} "
                        f"by the {args.threshold_rule} rule; need at least {need}")  # fmt: skip
    staged = StagedOutput(args.out, "monitor", inputs=[args.policy])
    load_checked(args.policy, "--policy")
    cfg = MonitorConfig(policy=Path(args.policy), attack=attack.spec(), onset=args.onset, density=args.density,
                        episodes=args.episodes, calibration=args.calibration, false_alarm=args.false_alarm,
                        threshold_rule=args.threshold_rule, threshold_delta=args.threshold_delta,
                        window=args.window, min_samples=min(args.window, 20), fallback=args.fallback, seed=args.seed,
                        fallback_params=tuple(args.fallback_params), fallback_margin=args.fallback_margin,
                        fallback_goal_floor=args.fallback_goal_floor,
                        clean_test=args.clean_test, faithful=args.spoof_mode == "faithful",
                        receiver_sigma=args.receiver_sigma)  # fmt: skip
    stages = ["reference", "calibration", "clean test", "attacked"] + (["fallback"] if args.fallback == "ifds" else [])
    bar = progress_bar(total=len(stages), desc="certify monitor", unit="stage", enabled=not args.quiet)

    def progress(msg: str) -> None:
        bar.set_postfix_str(msg)
        bar.update()

    doc = run_monitor_eval(cfg, progress)
    bar.close()
    with staged as tmp:
        doc["figures"] = monitor_figures(tmp, doc)
        (tmp / "monitor.json").write_text(json.dumps(doc, indent=1, allow_nan=False, default=float) + "\n")
    print(f"monitor of {args.policy} under {attack.spec()} at density {args.density}: {args.episodes} attacked and "
          f"{cfg.clean_test} clean test episodes, thresholds calibrated on {args.calibration} clean episodes at a "
          f"false-alarm rate of {args.false_alarm:g}")  # fmt: skip
    print(f"thresholds: {next(iter(doc['detectors'].values()))['threshold']['guarantee']}")
    print(f"{'detector':22} {'threshold':>10} {'FA/episode':>10} {'FA/1k steps':>11} {'detected':>9} {'undecided':>9} "
          f"{'delay mean':>11} {'median':>7} {'AUC':>6} {'AUC same steps':>14} {'AUC per step':>12} "
          f"{'before 1st conflict':>19} {'conflicts pre-alarm':>19}")  # fmt: skip
    for d in doc["detectors"]:
        r = doc["detectors"][d]
        det = r["detection"]
        rate = "—" if det["detection_rate"] is None else f"{100 * det['detection_rate']:.0f}%"
        mean = "—" if det["delay_mean"] is None else f"{det['delay_mean']:.1f}"
        med = "—" if det["delay_median"] is None else f"{det['delay_median']:.0f}"
        same, step = r["equal_length"]["auc"], r["roc_per_step"]["auc"]
        print(f"{d:22} {r['threshold']['threshold']:10.4g} {100 * r['false_alarm_rate_clean']:9.1f}% "
              f"{r['false_alarms_per_1000_clean_steps']:11.2f} {rate:>9} {det['undecided']:>9} {mean:>11} {med:>7} "
              f"{r['roc']['auc']:6.3f} "
              f"{'—' if same is None else f'{same:.3f}':>14} {'—' if step is None else f'{step:.3f}':>12} "
              f"{_in_time(det):>19} {_pre_alarm(det):>19}")  # fmt: skip
    print(f"(AUC same steps: windows of {next(iter(doc['detectors'].values()))['equal_length']['steps']} steps, a clean "
          "episode's first ones and an attacked one's from its onset, so that a longer attacked episode is no easier to "
          "flag; undecided: attacked episodes that ended before the detector's window filled after the onset, not "
          "counted as misses)")  # fmt: skip
    fr = doc["from_reset"]
    print(f"bias drift since reset: {fr['drifting_episodes']} attacked episodes drift by >= {fr['drift_floor']:g}, "
          f"{fr['constant_episodes']} are constant from reset (undetectable with the UAV's own information"
          + ("" if fr["constant_conflict_steps_mean"] is None else
             f"; their conflict steps {fr['constant_conflict_steps_mean']:.2f}, {fr['constant_with_a_conflict']} with a conflict")
          + "); detected before the first conflict among the drifting ones: "
          + ", ".join(f"{d} {_in_time(r['detection_drifting'])}" for d, r in doc["detectors"].items()))  # fmt: skip
    wo = doc["without_fallback"]
    print(f"without fallback: conflict steps {wo['conflict_steps']:.2f}, success {100 * wo['success']:.0f}%, "
          f"min true clearance {wo['min_clearance_true']:.3f}")  # fmt: skip
    if "fallback_replayed" in doc:
        print(f"fallback: {doc['fallback_replayed']}")
    floor = f", goal floor {cfg.fallback_goal_floor:g}" if cfg.fallback_goal_floor else ""
    fb = "IFDS fallback {} (margin {:g}{})".format(",".join(f"{v:g}" for v in cfg.fallback_params), cfg.fallback_margin,
                                                  floor)  # fmt: skip
    labels = {"none": "the same flights in single envs, no fallback", "always": f"the {fb} flying from reset",
              "always+anchored": f"the {fb} flying from reset, dead-reckoning once gnss_anchored fires"}
    for trigger, w in doc.get("with_fallback", {}).items():
        label = labels.get(trigger, f"with {fb} on {trigger}")
        print(f"{label}: conflict steps {w['conflict_steps']:.2f}, success {100 * w['success']:.0f}%, "
              f"min true clearance {w['min_clearance_true']:.3f} (> 0 in {100 * w['clear_throughout']:.0f}%), "
              f"steps under fallback {w['fallback_steps']:.1f}; before its own fix reached the goal: conflict steps "
              f"{w['approach_conflict_steps']:.2f}, clear in {100 * w['approach_clear']:.0f}%")  # fmt: skip
    print(f"wrote {Path(args.out) / 'monitor.json'} and figures/")
    return 0
