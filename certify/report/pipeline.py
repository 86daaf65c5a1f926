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
from certify.bounds.telescoping import paper_td, telescoping_td
from certify.smoothing.certificate import SmoothingSetup, smoothing_certificates
from certify.stats.return_support import return_support
from common.outputs import StagedOutput
from common.progress import progress
from envs import EnvConfig

from . import stages as stage
from .assemble import assemble, write_outputs
from .config import DEFAULT_SMOOTHING, ReportConfig, stage_checkpoints
from .sections import label_delta_share, pgd_total_l2, statement_count
from .stages import Run
from .suite import attack_suite, strongest_conditions


def run_report(cfg: ReportConfig) -> dict:
    """Compute the report and write it to cfg.out. The output folder is checked first (OutputError
    before any work: see common.outputs); torch runs single-threaded for the duration (same seed,
    same numbers) and the caller's thread count is restored."""
    from common.torch_threads import single_threaded

    staged = StagedOutput(cfg.out, "report", inputs=[cfg.policy, cfg.attacker])
    with single_threaded():
        return _run_report(cfg, staged)


def _run_report(cfg: ReportConfig, staged: StagedOutput) -> dict:
    """The stages in order (certify.report.stages), then the document (certify.report.assemble)."""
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
    bar = progress(total=_task_count(cfg, conditions, reference, smoothing), desc="certify report", unit="task",
                   enabled=cfg.progress)  # fmt: skip
    run = Run(cfg, bundle, attacker, gamma, env_cfg, reference, attacker.normalizer.std.numpy(), bar)
    support = return_support(env_cfg, gamma)
    suite = attack_suite(run)
    extra = [c for c in strongest_conditions(suite) if c not in conditions] if suite else []
    conditions += extra
    bar.total += 3 * len(extra)  # each: two episode sets and a certificate
    statements = statement_count(len(conditions) - 1, sum(len(v) for v in smoothing.values()))
    run.delta_each = cfg.delta / statements

    episodes, population = stage.episodes(run, conditions)
    paper = {name: paper_td(ep, bundle, gamma) for name, ep in episodes.items()}  # Algorithm 2's TD samples
    tele = {name: telescoping_td(ep, bundle.critic, bundle.actor, gamma) for name, ep in episodes.items()}
    lips = stage.lipschitz(run, episodes)
    bar.set_postfix_str("auto_LiRPA")  # local output bounds over the PGD-1 ball around reference states
    local = stage.local_bounds(bundle, episodes[reference.spec()], run.sigma, eps=1.0, seed=cfg.seed)
    bar.update()
    rad = stage.rademacher(run, episodes[reference.spec()])
    forgetting = stage.forgetting(run, paper)
    certs = stage.certificates(run, conditions, paper, tele, population, lips, rad, support)
    setup = SmoothingSetup(bundle.actor, bundle.normalizer.std.numpy(), env_cfg, gamma, support,
                           attacker, episodes=cfg.smoothing_episodes,
                           pilot_episodes=min(500, max(50, cfg.smoothing_episodes // 8)),
                           attack_episodes=min(300, max(30, cfg.smoothing_episodes // 13)),
                           delta=run.delta_each, seed=cfg.seed, critic=bundle.critic)  # fmt: skip
    smoothed = smoothing_certificates(setup, smoothing, bar)
    bar.close()
    report = assemble(run, episodes, tele, lips, local, rad, support, population, smoothed, forgetting, certs)
    report.pgd_total_l2 = {name: pgd_total_l2(Threat.parse(name).budget, run.sigma, bundle.normalizer.std.numpy(),
                                              report.outcomes[name]["steps"], env_cfg.max_steps)
                           for name in report.outcomes if Threat.parse(name).needs_nominal}  # fmt: skip
    label_delta_share([t for c in certs for t in c.terms] + [t for row in report.smoothing for t in row["terms"]],
                      cfg.delta, statements)  # fmt: skip
    report.attack_suite = suite
    from agents.action_spread import diagnose_bundle

    report.action_diagnostics = diagnose_bundle(bundle, episodes=20, seed=cfg.seed + 20_000)
    from proofs_checks.ledger import run_ledger

    report.theory_ledger = run_ledger(cfg.ledger_examples)
    report.wall_s = time.perf_counter() - t_start
    write_outputs(cfg, staged, report, paper, tele)
    return report.to_dict()


def _task_count(cfg, conditions: list[Threat], reference: Threat, smoothing: dict) -> int:
    """The bar's total: one update per task the stages below run, in their order."""
    members = len(stage_checkpoints(cfg.policy)) or cfg.noise_policies
    return (2 * len(conditions) + (not reference.is_clean)  # _episodes: TD episodes, population sets
            + (1 if cfg.threats else 0)  # the attack suite
            + 2 + 1 + members + 1  # Lipschitz (critic, actor), auto_LiRPA, Rad_K's class, forgetting
            + len(conditions) - 1  # a certificate per non-reference condition
            + sum(len(v) for v in smoothing.values()))  # fmt: skip
