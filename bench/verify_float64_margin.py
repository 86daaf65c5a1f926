"""The env's float64 step against the same step in extended precision, at densities 1-4: the
measurement behind certify verify's FLOAT64_MARGIN (certify/reach/verifier.py: 1e-9 per step and
unit of coordinate size, an assumption the verifier states, not a proof).

The shipped policy flies `--rows` episodes per density under uniform biases in [-β, β]³ (the
faithful mode); before each step the state (true position, previous step, bias, the obstacles'
float64 centres and velocities, the action) is copied, the env steps (its own backend), and the
same step is recomputed with envs.flow_field in numpy's longdouble (x87 80-bit on x86-64: a
64-bit significand, about 1e-19 relative). Printed per density: the largest |env - extended|
over every coordinate and step, that error relative to (1 + |position|), and its ratio to the
margin (the margin holds where the ratio is below 1).

    .venv/bin/python bench/verify_float64_margin.py [--rows 256] [--steps 200] [--beta 0.05]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from certify.reach.verifier import FLOAT64_MARGIN
from envs import EnvConfig, UAVDeconflictionVectorEnv
from envs.flow_field import clip_to, flow_velocity, limit_step

ROOT = Path(__file__).resolve().parents[1]


def extended_step(cfg: EnvConfig, pos, prev, has_prev, bias, centres, vels, actions) -> np.ndarray:
    """The env's next true position, computed in longdouble from the same float64 inputs."""
    ld = np.longdouble
    a = clip_to(actions.astype(ld), -1.0, 1.0)
    lo, hi = np.asarray(cfg.action_low, dtype=ld), np.asarray(cfg.action_high, dtype=ld)
    params = lo + (a + 1.0) * 0.5 * (hi - lo)
    field = pos.astype(ld) + bias.astype(ld)
    vel = flow_velocity(field, np.asarray(cfg.goal, dtype=ld), centres.astype(ld), vels.astype(ld), params[:, 0],
                        params[:, 1], params[:, 2], np.asarray(cfg.planner_axes, dtype=ld), cfg.obstacle_exponent,
                        ld(cfg.attraction), ld(cfg.upsilon), ld(cfg.max_speed), ld(cfg.planner_goal_floor))  # fmt: skip
    step = limit_step(vel * ld(cfg.dt), prev.astype(ld), has_prev, ld(cfg.climb_angle_min), ld(cfg.climb_angle_max),
                      cfg.rate_limits, ld(cfg.max_turn_per_step), ld(cfg.max_climb_change_per_step))  # fmt: skip
    return pos.astype(ld) + step


def measure(policy_dir: Path, density: int, rows: int, steps: int, beta: float, seed: int) -> tuple[float, float]:
    bundle = load_policy(policy_dir)
    cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": density, "spoof_planner": True})
    env = UAVDeconflictionVectorEnv(rows, config=cfg)
    env.reset(seed=seed)
    policy = NumpyPolicy(bundle.actor)
    rng = np.random.default_rng(seed)
    worst_abs = worst_rel = 0.0
    for _ in range(steps):
        env.spoof_bias = rng.uniform(-beta, beta, (rows, 3))
        obs, _ = env.observe()
        act = policy(obs)
        state = (env._pos.copy(), env._prev_step.copy(), env._has_prev.copy(), env._bias.copy(), env._centres.copy(),
                 env._vels.copy())  # fmt: skip
        want = extended_step(cfg, *state, act)
        _, _, term, trunc, info = env.step(act)
        moved = ~info["episode_start"]  # a restarted row's position is its new start, not the step
        err = np.abs(env._pos.astype(np.longdouble) - want)[moved]
        if err.size:
            worst_abs = max(worst_abs, float(err.max()))
            worst_rel = max(worst_rel, float((err / (1.0 + np.abs(want[moved]))).max()))
    return worst_abs, worst_rel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default=str(ROOT / "policies" / "ddpg"))
    ap.add_argument("--rows", type=int, default=256)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--beta", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if np.finfo(np.longdouble).nmant < 60:
        raise SystemExit("numpy's longdouble is float64 on this machine: no extended precision to compare with")
    print(f"{args.policy}: {args.rows} rows x {args.steps} steps per density, biases uniform in ±{args.beta:g}")
    print(f"{'density':>7} {'max |env - extended|':>21} {'relative to 1 + |P|':>20} {'/ FLOAT64_MARGIN':>17}")
    for density in (1, 2, 3, 4):
        a, r = measure(Path(args.policy), density, args.rows, args.steps, args.beta, args.seed)
        print(f"{density:>7} {a:21.3e} {r:20.3e} {r / FLOAT64_MARGIN:17.2e}")


if __name__ == "__main__":
    main()
