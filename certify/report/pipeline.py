"""`certify report`: estimate every quantity of Theorem 2 for a policy, certify each attack, and
write report.md, report.html, report.json, td_samples.npz and PNG figures.

The output folder follows common.outputs: checked before any work (never a user's folder, never
the policy's), built in a staging folder beside it and swapped in at the end, so a failed or
interrupted run leaves the previous report untouched and nothing half-written.
"""

from __future__ import annotations

import time

from agents.checkpoint import load_policy
from certify.attacks.threats import Threat
from certify.stats.return_support import return_support
from common.outputs import StagedOutput
from common.progress import progress
from envs import EnvConfig

from .assemble import write_outputs
from .config import DEFAULT_SMOOTHING, ReportConfig, stage_checkpoints
from .model import Report
from .section import Plan, check_made, sections, statement_total, task_total
from .sections import label_delta_share
from .stages import Run


def _cpu_s() -> float:
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _costed(s, run, got: dict, cost: dict):
    """s.compute, its CPU seconds (this process and its finished children) and the steps it flew
    (envs.rollout.FLOWN) kept in `cost` (report.json's `cost`: what bench/report_time.py prints)."""
    from envs.rollout import FLOWN

    c0, f0 = _cpu_s(), FLOWN.snapshot()
    value = s.compute(run, got)
    f1 = FLOWN.snapshot()
    cost[s.name] = {"cpu_s": _cpu_s() - c0, "batched_steps": f1[0] - f0[0], "row_steps": f1[1] - f0[1],
                    "live_row_steps": f1[2] - f0[2]}  # fmt: skip
    return value


def run_report(cfg: ReportConfig) -> dict:
    """Compute the report and write it to cfg.out. The output folder is checked first (OutputError
    before any work: see common.outputs); torch runs single-threaded for the duration (same seed,
    same numbers) and the caller's thread count is restored."""
    from common.torch_threads import single_threaded

    staged = StagedOutput(cfg.out, "report", inputs=[cfg.policy, cfg.attacker])
    with single_threaded():
        return _run_report(cfg, staged)


def _run_report(cfg: ReportConfig, staged: StagedOutput) -> dict:
    """The sections in order (certify.report.section, certify.report.parts), then the files."""
    t_start = time.perf_counter()
    bundle = load_policy(cfg.policy)
    attacker = load_policy(cfg.attacker)
    gamma = float(bundle.meta.get("algo_config", {}).get("gamma", 0.99))
    env_cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": cfg.density,
                                   "spoof_planner": cfg.faithful})  # fmt: skip
    stage_eps = bundle.meta.get("stage_eps")
    reference = Threat("pgd", float(stage_eps)) if stage_eps else Threat("clean")
    conditions = [reference] + [c for c in cfg.attacks if c != reference]
    smoothing = DEFAULT_SMOOTHING if cfg.smoothing_budgets is None else cfg.smoothing_budgets
    members = len(stage_checkpoints(cfg.policy)) or cfg.noise_policies
    secs = sections()

    def plan_of(conds) -> Plan:
        return Plan(cfg, tuple(conds), reference, smoothing, members)

    bar = progress(total=task_total(secs, plan_of(conditions)), desc="certify report", unit="task", enabled=cfg.progress)
    run = Run(cfg, bundle, attacker, gamma, env_cfg, reference, attacker.normalizer.std.numpy(), bar)
    run.support = return_support(env_cfg, gamma)
    got: dict = {}
    cost: dict = {}
    for s in secs:  # the sections that decide the conditions (the attack suite's strongest joins them)
        if s.before_plan:
            got[s.name] = _costed(s, run, got, cost)
            conditions += [c for c in s.more_conditions(got[s.name]) if c not in conditions]
    run.plan, run.sections = plan_of(conditions), secs
    bar.total = task_total(secs, run.plan)
    statements = statement_total(secs, run.plan)  # each statistical statement at δ/m: the sum of the sections'
    run.delta_each = cfg.delta / statements
    for s in secs:
        if not s.before_plan:
            got[s.name] = _costed(s, run, got, cost)
    bar.close()
    check_made(secs, run.plan, got)  # a confidence stated with the wrong δ share is never written
    label_delta_share([t for s in secs for t in s.statistical_terms(got[s.name])], cfg.delta, statements)
    fields: dict = {}
    for s in secs:
        fields.update(s.fields(got[s.name]))
    fields["wall_s"] = time.perf_counter() - t_start
    fields["cost"] = cost
    report = Report(fields)
    e = got["episodes"]
    write_outputs(cfg, staged, report, e["paper"], e["tele"])
    return report.to_dict()
