"""The episodes every statistic rests on: each condition's TD episodes (the certified samples) and
its return-only population episodes on other seeds (and the clean ones), then the outcomes table."""

from __future__ import annotations

import numpy as np

from certify.report.section import Section, register
from certify.spread_text import fmt_pm


@register
class Episodes(Section):
    name = "episodes"
    order = 10

    def tasks(self, plan):
        return 2 * len(plan.conditions) + (not plan.reference.is_clean)

    def compute(self, run, got):
        from certify.bounds.telescoping import paper_td, telescoping_td
        from certify.report import stages

        episodes, population = stages.episodes(run, list(run.plan.conditions))
        paper = {name: paper_td(ep, run.bundle, run.gamma) for name, ep in episodes.items()}  # Algorithm 2's TD samples
        tele = {name: telescoping_td(ep, run.bundle.critic, run.bundle.actor, run.gamma) for name, ep in episodes.items()}
        return {"episodes": episodes, "population": population, "paper": paper, "tele": tele}

    def fields(self, value):
        return {}  # the samples go to td_samples.npz (certify.report.assemble.write_outputs)


@register
class Outcomes(Section):
    name = "outcomes"
    order = 11
    render_order = 10

    def compute(self, run, got):
        from envs.rollout import spread

        e, gamma = got["episodes"], run.gamma
        tele = e["tele"]
        identity_err = max(float(np.max(np.abs(t.returns - (t.v0 + np.array(
            [np.sum(gamma ** np.arange(len(d)) * d) for d in t.deltas]))))) for t in tele.values())  # fmt: skip
        outcomes = {
            name: {"success": float(ep.terminated.mean()), "conflict_steps": float(ep.conflict_steps.mean()),
                   "discounted_return": float(tele[name].returns.mean()),
                   "discounted_return_sem": spread(tele[name].returns)["sem"],
                   "steps": float(np.mean([len(r) for r in ep.rew]))}
            for name, ep in e["episodes"].items()
        }  # fmt: skip
        return {"telescoping_identity_max_error": identity_err, "outcomes": outcomes}

    def fields(self, value):
        return dict(value)

    def render(self, d, r):
        d.heading(2, "Outcomes")
        d.table(["condition", "success", "steps", "conflict steps", "discounted return ± sem"],
                [[name, f"{100 * o['success']:.0f}%", f"{o['steps']:.1f}", f"{o['conflict_steps']:.2f}",
                  fmt_pm(o["discounted_return"], o["discounted_return_sem"])] for name, o in r["outcomes"].items()])  # fmt: skip


@register
class PGDTotalL2(Section):
    """pgd:ε condition -> the total ℓ2 its perturbations may spend over an episode, in the policy's
    normalised units (the obs smoothing budget's units): certify.report.sections.pgd_total_l2."""

    name = "pgd_total_l2"
    order = 45

    def compute(self, run, got):
        from certify.attacks.threats import Threat
        from certify.report.sections import pgd_total_l2

        outcomes = got["outcomes"]["outcomes"]
        std = run.bundle.normalizer.std.numpy()
        return {name: pgd_total_l2(Threat.parse(name).budget, run.sigma, std, outcomes[name]["steps"],
                                   run.env_cfg.max_steps)
                for name in outcomes if Threat.parse(name).needs_nominal}  # fmt: skip


