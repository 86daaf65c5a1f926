"""Environment throughput: single-env steps/s and batched env-steps/s at B = 256, N = 1 and 8.

Prints each figure and the ratio batched / single measured in the same run (best of `--repeats`).
Targets (issue 2): single <= 50 µs per step with one obstacle; batched >= 30x single. The compiled
backend (envs/compiled_step.py, numba) is measured beside the numpy reference in the same run.
    python bench/env_throughput.py [--steps 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np

import envs


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def single_steps_per_s(n: int, steps: int, repeats: int, make: bool) -> float:
    env = gym.make("UAVDeconfliction-v0", num_obstacles=n) if make else envs.UAVDeconflictionEnv(num_obstacles=n)
    action = envs.IFDSPlanner().action
    env.reset(seed=0)

    def run():
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()

    return steps / _best(run, repeats)


def batched_steps_per_s(n: int, b: int, steps: int, repeats: int, backend: str = "numpy") -> float:
    venv = gym.make_vec("UAVDeconfliction-v0", num_envs=b, vectorization_mode="vector_entry_point", num_obstacles=n,
                        backend=backend)  # fmt: skip
    actions = np.tile(envs.IFDSPlanner().action, (b, 1))
    venv.reset(seed=0)

    def run():
        for _ in range(steps):
            venv.step(actions)

    return b * steps / _best(run, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="single-env steps per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args()
    rows = []
    for n in (1, 8):
        single = single_steps_per_s(n, args.steps, args.repeats, make=False)
        single_make = single_steps_per_s(n, args.steps, args.repeats, make=True)
        batched = batched_steps_per_s(n, args.batch, max(50, args.steps // args.batch * 4), args.repeats)
        compiled = batched_steps_per_s(n, args.batch, max(50, args.steps // args.batch * 4), args.repeats, "numba")
        rows.append(
            {
                "num_obstacles": n,
                "single_steps_per_s": single,
                "single_us_per_step": 1e6 / single,
                "single_gym_make_us_per_step": 1e6 / single_make,
                "batch": args.batch,
                "batched_env_steps_per_s": batched,
                "ratio_batched_over_single": batched / single,
                "compiled_env_steps_per_s": compiled,
                "ratio_compiled_over_single": compiled / single,
            }
        )
        r = rows[-1]
        print(
            f"N={n}: single {r['single_us_per_step']:.1f} us/step ({single:,.0f} steps/s; via gym.make "
            f"{r['single_gym_make_us_per_step']:.1f} us) | batched B={args.batch} {batched:,.0f} env-steps/s | "
            f"ratio batched/single {r['ratio_batched_over_single']:.1f}x | compiled (numba) {compiled:,.0f} env-steps/s, "
            f"ratio {r['ratio_compiled_over_single']:.1f}x (targets 30x at N=1, 20x at N=8)"
        )
    print(json.dumps({"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
                      "numpy": np.__version__, "rows": rows}))  # fmt: skip


if __name__ == "__main__":
    main()
