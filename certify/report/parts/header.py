"""What was certified, where and how: the report's first lines, and whether the policy uses its
observation at all (a controller that ignores it is trivially 'robust')."""

from __future__ import annotations

import datetime as dt
import platform

from certify.report.doc import Code
from certify.report.section import Section, register
from certify.spread_text import fmt


@register
class Header(Section):
    name = "header"
    order = 50
    render_order = 0

    def compute(self, run, got):
        import torch

        from certify.report.config import SPOOF_MODES

        cfg, bundle = run.cfg, run.bundle
        return {
            "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()}, {platform.python_version()}, torch {torch.__version__}",
            "policy": str(cfg.policy),
            "policy_meta": {k: bundle.meta.get(k) for k in ("algorithm", "variant", "alpha", "seed", "command", "stage_eps")},
            "attacker": str(cfg.attacker),
            "spoof_mode": SPOOF_MODES[run.env_cfg.spoof_planner],
            "receiver_sigma": run.env_cfg.receiver_sigma,  # the env's, flown under every condition alike
            "reference_condition": run.reference.spec(),
            "density": cfg.density,
            "episodes": cfg.episodes,
            "gamma": run.gamma,
            "horizon": run.env_cfg.max_steps,
            "delta": cfg.delta,
            "td_form": "signed TD of Algorithm 2 with online networks (checkpoints keep no target networks)",
        }

    def fields(self, value):
        return dict(value)

    def render(self, d, r):
        pm = r["policy_meta"]
        d.heading(1, "Certificate report")
        d.bullet("policy: ", Code(r["policy"]), f" ({pm['algorithm']}, alpha={pm['alpha']}, seed {pm['seed']}); trained by ",
                 Code(pm["command"] or ""))  # fmt: skip
        receiver = r.get("receiver_sigma") or 0.0  # a report written before the one receiver has none
        d.bullet("PGD attacker (transfer): ", Code(r["attacker"]), f"; spoofing mode: {r['spoof_mode']}; GNSS receiver: "
                 + (f"noise σ = {receiver:g} per coordinate under every condition" if receiver else "exact (no noise) "
                    "under every condition"))  # fmt: skip
        d.bullet("reference condition K: ", Code(r["reference_condition"]), f"; density {r['density']}; {r['episodes']} "
                 f"episodes per condition; gamma={r['gamma']}, horizon {r['horizon']}, delta={r['delta']}")  # fmt: skip
        d.bullet(f"TD: {r['td_form']}; the telescoping identity holds to {r['telescoping_identity_max_error']:.2e} on every "
                 "episode")  # fmt: skip
        d.bullet(f"created {r['created']} on {r['machine']} in {r['wall_s']:.0f} s")
        a = r.get("action_diagnostics")
        if not a:
            return
        sp = a["spread"]
        warn = {"constant": "a CONSTANT controller: attacks on its observation cannot move it, so robustness "
                            "numbers below say nothing about robust perception",
                "saturated": "a SATURATED controller (every output at a bound almost everywhere): robustness numbers "
                             "below describe that, not robust perception"}.get(a["verdict"], "its actions vary")  # fmt: skip
        u = a.get("use")
        if u:
            from agents.observation_use import USES, describe

            d.bullet(f"does it fly better than without its observation? It {describe(u)} (a cross-entropy search at "
                     f"density {u.get('density', '?')}, {u['episodes']} episodes, estimates)"
                     + ("" if u["verdict"] == USES else ": robustness numbers below may be those of a policy that "
                        "does not need what it sees"))  # fmt: skip
        d.bullet(f"does it use its observation? {warn}. Over {sp['states']} visited states ({a['episodes']} clean "
                 f"episodes): 5-95% action range per output {', '.join(fmt(x) for x in sp['range_frac'])} of the box, all "
                 f"outputs at a bound in {100 * sp['all_at_bound_frac']:.0f}%; return {fmt(a['clean_return'])} clean, "
                 f"{fmt(a['noise_observation_return'])} with its observation replaced by noise (estimates)")  # fmt: skip


@register
class ActionDiagnostics(Section):
    name = "action_diagnostics"
    order = 46

    def compute(self, run, got):
        from agents.action_spread import diagnose_bundle

        return diagnose_bundle(run.bundle, episodes=20, seed=run.cfg.seed + 20_000, density=run.cfg.density)
