"""The report document from the stages' results (report.json's content, every number with its
provenance), and the files written from it."""

from __future__ import annotations

import datetime as dt
import json
import platform

import numpy as np
import torch

from certify.stats.return_support import reward_piecewise_slope, reward_range
from common.outputs import StagedOutput
from envs.rollout import spread

from .config import POP_SEED_OFFSET, SPOOF_MODES, ReportConfig
from .figures import figures
from .model import Report
from .render import build_doc
from .sections import (
    population_summary,
    smoothing_terms,
    union_statement,
)
from .stages import Run


def assemble(run: Run, episodes, tele, lips, local, rad, support, population, smoothed, forgetting, certs) -> Report:
    """The report document (report.json's content): every number with its provenance."""
    cfg, bundle, gamma = run.cfg, run.bundle, run.gamma
    identity_err = max(
        float(np.max(np.abs(t.returns - (t.v0 + np.array([np.sum(gamma ** np.arange(len(d)) * d) for d in t.deltas])))))
        for t in tele.values()
    )
    all_returns = np.concatenate([t.returns for t in tele.values()])
    r_lo, r_hi = reward_range(run.env_cfg)
    stage_log = bundle.meta.get("stage_log")
    outcome = {
        name: {
            "success": float(ep.terminated.mean()),
            "conflict_steps": float(ep.conflict_steps.mean()),
            "discounted_return": float(tele[name].returns.mean()),
            "discounted_return_sem": spread(tele[name].returns)["sem"],
            "steps": float(np.mean([len(r) for r in ep.rew])),
        }
        for name, ep in episodes.items()
    }
    return Report(
        created=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        machine=f"{platform.machine()}, {platform.python_version()}, torch {torch.__version__}",
        policy=str(cfg.policy),
        policy_meta={k: bundle.meta.get(k) for k in ("algorithm", "variant", "alpha", "seed", "command", "stage_eps")},
        attacker=str(cfg.attacker),
        spoof_mode=SPOOF_MODES[run.env_cfg.spoof_planner],
        reference_condition=run.reference.spec(),
        density=cfg.density,
        episodes=cfg.episodes,
        gamma=gamma,
        horizon=run.env_cfg.max_steps,
        delta=cfg.delta,
        td_form="signed TD of Algorithm 2 with online networks (checkpoints keep no target networks)",
        telescoping_identity_max_error=identity_err,
        lipschitz={
            n: {k: {"value": b.value, "kind": b.kind, "method": b.method, "detail": b.detail} for k, b in d.items()}
            for n, d in lips.items()
        },  # fmt: skip
        lipschitz_reward={
            "piecewise_slope": reward_piecewise_slope(run.env_cfg),
            "global": "inf",
            "note": "the reward is discontinuous (goal bonus, threat band, obstacle surface)",
        },  # fmt: skip
        lipschitz_transition_L_T={
            "value": None,
            "note": "Lemma 3's L_T compares a multivariate W1 of transition "
            "laws with a 1-D W1 of TD laws; not estimable as defined. The proof of Theorem 2 uses L_T = 1.",
        },  # fmt: skip
        local_bounds_auto_lirpa=local,
        rademacher=rad,
        return_range={"sound": support[1] - support[0], "support": list(support),
                      "empirical": float(all_returns.max() - all_returns.min()), "reward_per_step": [r_lo, r_hi]},
        population=population_summary(population, cfg.seed + POP_SEED_OFFSET),
        smoothing=[smoothing_terms(row) for row in smoothed],
        union_bound=union_statement(cfg.delta, len(certs), len(smoothed)),
        beta_sum=float(sum(e["beta"] for e in stage_log)) if stage_log else None,
        stage_log=stage_log,
        forgetting=forgetting,
        outcomes=outcome,
        certificates=certs,
    )  # fmt: skip


# -- outputs --------------------------------------------------------------------------------


def write_outputs(cfg: ReportConfig, staged: StagedOutput, report: Report, paper: dict, tele: dict) -> None:
    """Everything into the staging folder, then swapped in (see common.outputs)."""
    with staged as tmp:
        arrays = {}
        for name in paper:
            key = name.replace(":", "_")
            arrays[f"td_paper__{key}"] = paper[name]
            arrays[f"td_telescoping__{key}"] = np.concatenate(tele[name].deltas)
            arrays[f"td_telescoping_lengths__{key}"] = np.array([len(d) for d in tele[name].deltas])
            arrays[f"v0__{key}"] = tele[name].v0
            arrays[f"returns__{key}"] = tele[name].returns
        np.savez_compressed(tmp / "td_samples.npz", **arrays)
        data = report.to_dict()
        report.figures = data["figures"] = figures(tmp, data, paper)
        (tmp / "report.json").write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n")
        doc = build_doc(data)
        (tmp / "report.md").write_text(doc.to_markdown())
        (tmp / "report.html").write_text(doc.to_html(tmp))


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(type(o).__name__)
