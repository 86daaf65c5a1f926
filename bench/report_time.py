"""CPU of `certify report` (its defaults on the shipped policy unless other arguments are given),
per section: CPU seconds, the steps it flew (batched steps, row-steps, the live share) and its CPU
per row-step, beside the baseline measured in the same run: a plain clean rollout of the same
policy at the same density, CPU per row-step. The rollout floor of a section is its live
row-steps at the baseline's cost (what flying those episodes costs with no attack and no bound).
Targets (issue 45): the whole report <= 150 CPU-s with today's sections.

    python bench/report_time.py [certify report options]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def baseline_us_per_row_step(policy: str, density: int, episodes: int = 1000) -> float:
    """CPU µs per row-step of a plain clean rollout (one batch of `episodes` rows, single-threaded,
    after a warm-up flight that compiles the step)."""
    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from common.torch_threads import single_threaded
    from envs import EnvConfig
    from envs.rollout import FLOWN, MetricsRecorder, fly
    from envs.vector_env import UAVDeconflictionVectorEnv

    bundle = load_policy(policy)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": density, "spoof_planner": True})
    with single_threaded():
        fly(UAVDeconflictionVectorEnv(8, config=cfg), NumpyPolicy(bundle.actor), 5, [MetricsRecorder()], seed=0)
        f0, t0 = FLOWN.snapshot(), time.process_time()
        fly(UAVDeconflictionVectorEnv(episodes, config=cfg), NumpyPolicy(bundle.actor), cfg.max_steps,
            [MetricsRecorder()], seed=0)  # fmt: skip
        cpu, rows = time.process_time() - t0, FLOWN.snapshot()[1] - f0[1]
    return 1e6 * cpu / rows


def main(argv=None) -> int:
    extra = list(sys.argv[1:] if argv is None else argv)
    policy = extra[extra.index("--policy") + 1] if "--policy" in extra else str(ROOT / "policies" / "curad")
    density = int(extra[extra.index("--density") + 1]) if "--density" in extra else 4
    with tempfile.TemporaryDirectory() as d:
        c0, t0 = _children_cpu(), time.perf_counter()
        subprocess.run([sys.executable, "-m", "certify", "report", "--quiet", "--out", f"{d}/r", *extra], check=True,
                       stdout=subprocess.DEVNULL)  # fmt: skip
        total_cpu, wall = _children_cpu() - c0, time.perf_counter() - t0
        rep = json.loads(Path(f"{d}/r/report.json").read_text())
    base = baseline_us_per_row_step(policy, density)
    cost = rep["cost"]
    print(f"certify report {' '.join(extra) or '(defaults)'}: {total_cpu:.1f} CPU-s ({wall:.1f} s wall; target <= 150 "
          f"CPU-s); baseline: a plain clean rollout, {base:.2f} µs per row-step (measured in this run)")  # fmt: skip
    print(f"{'section':<26} {'CPU-s':>7} {'batched':>8} {'row-steps':>10} {'live':>5} {'µs/row-step':>11} "
          f"{'x baseline':>10} {'rollout floor s':>15}")  # fmt: skip
    floor = 0.0
    for name, c in sorted(cost.items(), key=lambda kv: -kv[1]["cpu_s"]):
        rows, live = c["row_steps"], c["live_row_steps"]
        per = 1e6 * c["cpu_s"] / rows if rows else None
        f = live * base / 1e6
        floor += f
        print(f"{name:<26} {c['cpu_s']:7.1f} {c['batched_steps']:8d} {rows:10d} "
              f"{(100 * live / rows if rows else 0):4.0f}% {('-' if per is None else f'{per:.2f}'):>11} "
              f"{('-' if per is None else f'{per / base:.1f}'):>10} {f:15.1f}")  # fmt: skip
    rest = total_cpu - sum(c["cpu_s"] for c in cost.values())
    print(f"{'(start-up, writing, figures)':<26} {rest:7.1f}")
    print(f"sections {sum(c['cpu_s'] for c in cost.values()):.1f} CPU-s; their rollout floor {floor:.1f} CPU-s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
