"""Add a threat kind from Python and run it through the toolkit's own machinery.

A kind is a small class (certify.attacks.kind.ThreatKind) registered under its name; inside the
toolkit it is one file in certify/attacks/kinds/ (registered on import), and from a script the same
`register` call adds it for that process. Here: a GNSS bias that ramps linearly from 0 to norm β
along the UAV's direction of travel (+x) over the first R steps, then holds. The kind states its
offset set for the verifier (||b_t||∞ <= β, ||b_t - b_(t-1)||∞ <= β/R; tests/test_threat_registry.py
checks on real rollouts that each shipped GNSS kind's set holds every offset it applies), and the
script compares its return with the clean one and a fixed bias's.

    python examples/add_a_threat.py --budget 1 --ramp 100 --episodes 50
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from certify.attacks.kind import ThreatKind, register

ROOT = Path(__file__).resolve().parents[1]


class Ramp(ThreatKind):
    name = "ramp"
    doc = "a bias ramping from 0 to norm β along +x over ramp= steps, then held"
    params = ("ramp",)
    whole_params = ("ramp",)

    def steps(self, threat) -> int:
        return int(threat.param("ramp") or 100)

    def wrapper(self, threat, seed, ctx):
        from envs.row_attacks import RowScheduleAttack
        from envs.spoofing import VectorSpoofingWrapper

        R = self.steps(threat)
        ramp = threat.budget * np.minimum(1.0, np.arange(R + 1) / R)
        one = np.stack([ramp, np.zeros_like(ramp), np.zeros_like(ramp)], axis=1)  # (R + 1, 3)
        return lambda env: VectorSpoofingWrapper(env, RowScheduleAttack(np.tile(one, (env.num_envs, 1, 1))))

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(threat.budget, threat.budget / self.steps(threat))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=float, default=1.0)
    p.add_argument("--ramp", type=int, default=100)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)

    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from certify.attacks.threats import Threat, ThreatContext, kind_named
    from envs import EnvConfig

    if kind_named("ramp") is None:
        register(Ramp)
    victim = load_policy(ROOT / "policies" / "curad")
    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 4, "spoof_planner": True})
    ctx = ThreatContext(victim=victim, policy=NumpyPolicy(victim.actor))
    ramp = Threat.parse(f"ramp:{a.budget:g}:ramp={a.ramp}")
    for th in (Threat("clean"), Threat("fixed", a.budget), ramp):
        m = th.metrics(cfg, a.episodes, a.seed, ctx)
        print(f"{th.spec():<22} return {m.reward.mean():9.2f} ± {m.reward.std(ddof=1) / np.sqrt(m.reward.size):6.2f} "
              f"(sem)  conflict steps {m.conflict_steps.mean():6.2f}")  # fmt: skip
    beta, rate = ramp.verifier_threat(cfg.dt).checked_set(cfg.max_steps)
    print(f"{ramp.spec()} gives the verifier ||b||∞ <= {beta:g}, rate <= {rate:g} per step (as a file in "
          f"certify/attacks/kinds/, `certify verify --threat {ramp.spec()}` checks that set)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
