"""EnvConfig.planner_goal_floor / navigation_margin(margin, goal_floor): the flow field's goal
distance in its obstacle terms floored at D, so that near the goal (where IFDS fades the obstacles
out) the field still dodges them. At 0 it is the paper's field bit for bit; beyond D from the goal
it changes nothing; every implementation honours it alike (numpy, scalar, compiled, the verifier's
torch port and set arithmetic, whose bounds contain the floored field and miss it without the floor)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agents.checkpoint import load_policy
from envs import EnvConfig, UAVDeconflictionEnv
from envs.config import ConfigError
from envs.flow_field import flow_velocity
from envs.flow_field_scalar import flow_velocity as flow_scalar
from envs.vector_env import UAVDeconflictionVectorEnv

DDPG = load_policy(Path(__file__).resolve().parents[1] / "policies" / "ddpg")
GOAL = np.array([10.0, 10.0, 5.5])


def _scene(rng, n: int, near: float):
    """n points within `near` of the goal, one sphere of radius 1.5 beside each (outside it), its velocity."""
    pos = GOAL + rng.normal(size=(n, 3)) * near / 2
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centres = pos + d * rng.uniform(1.8, 3.5, (n, 1))
    vel = rng.normal(size=(n, 3))
    par = rng.uniform(0.5, 3.0, (n, 3))
    return pos, centres[:, None], vel[:, None], par


def _field(pos, centres, vel, par, floor):
    return flow_velocity(pos, GOAL, centres, vel, par[:, 0], par[:, 1], par[:, 2], np.full(3, 1.5), 1.0, 1.0, 8.0, 5.0,
                         floor)  # fmt: skip


def test_the_floor_keeps_the_obstacles_near_the_goal_and_changes_nothing_beyond_it():
    rng = np.random.default_rng(0)
    pos, c, v, par = _scene(rng, 200, 1.0)
    plain, floored = _field(pos, c, v, par, 0.0), _field(pos, c, v, par, 3.0)
    np.testing.assert_array_equal(_field(pos, c, v, par, 0.0), flow_velocity(
        pos, GOAL, c, v, par[:, 0], par[:, 1], par[:, 2], np.full(3, 1.5), 1.0, 1.0, 8.0, 5.0))  # 0: the paper's field
    assert np.median(np.linalg.norm(floored - plain, axis=1)) > 0.05  # near the goal the obstacle acts again
    far = GOAL + np.array([4.0, 0.0, 0.0]) + rng.normal(size=(50, 3)) * 0.3  # every point beyond D = 3
    fc = far[:, None] + np.array([0.0, 2.2, 0.0])
    np.testing.assert_array_equal(_field(far, fc, v[:50], par[:50], 3.0), _field(far, fc, v[:50], par[:50], 0.0))


def test_the_scalar_compiled_and_torch_fields_agree_with_the_numpy_one_under_a_floor():
    from certify.reach.step_torch import flow_velocity as flow_torch

    rng = np.random.default_rng(1)
    pos, c, v, par = _scene(rng, 64, 1.5)
    ref = _field(pos, c, v, par, 2.5)
    for i in range(len(pos)):
        got = flow_scalar(tuple(pos[i]), tuple(GOAL), [tuple(c[i, 0])], [tuple(v[i, 0])], *par[i], (1.5, 1.5, 1.5), 1.0,
                          1.0, 8.0, 5.0, 2.5)  # fmt: skip
        np.testing.assert_allclose(got, ref[i], atol=1e-9, rtol=0)
    cfg = EnvConfig(planner_goal_floor=2.5)
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    for i in range(0, len(pos), 8):
        got = flow_torch(t(pos[i:i + 1]), t(GOAL), t(c[i, 0]), t(v[i, 0]), t(par[i:i + 1, 0]), t(par[i:i + 1, 1]),
                         t(par[i:i + 1, 2]), 1.5, cfg)  # fmt: skip
        np.testing.assert_allclose(got.numpy()[0], ref[i], atol=1e-9, rtol=0)


def test_the_single_env_and_the_batched_steps_agree_under_a_floor_and_it_moves_the_flight_near_the_goal():
    cfg = EnvConfig(num_obstacles=2, planner_goal_floor=3.0, spoof_planner=True)
    single = UAVDeconflictionEnv(config=cfg)
    single.reset(seed=3)
    flown = [single.step(np.zeros(3))[4] for _ in range(120)]
    for backend in ("numpy", "numba"):
        vec = UAVDeconflictionVectorEnv(1, config=cfg, backend=backend)
        vec.reset(seed=3)
        for info in flown:
            got = vec.step(np.zeros((1, 3)))[4]
            np.testing.assert_allclose(got["true_position"][0], info["true_position"], atol=1e-9, rtol=0)
    # loitering under a bias from reset (the fallback's case): 8 episodes at density 4, 500 steps
    from envs.spoofing import FixedBiasAttack, VectorSpoofingWrapper

    paths = []
    for floor in (0.0, 3.0):
        c4 = EnvConfig(num_obstacles=4, planner_goal_floor=floor, spoof_planner=True)
        env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(8, config=c4), FixedBiasAttack(bias=np.array([0.6, -0.6, 0.3])))
        env.reset(seed=11)
        paths.append(np.stack([env.step(np.zeros((8, 3)))[4]["perceived_position"] for _ in range(c4.max_steps - 1)], 1))
    gap = np.linalg.norm(paths[0] - paths[1], axis=2)  # (8, steps)
    near = np.linalg.norm(paths[0] - GOAL, axis=2) <= 3.0
    first = np.where(near.any(axis=1), np.argmax(near, axis=1), near.shape[1])
    for row in range(8):
        assert np.all(gap[row, :first[row]] == 0.0)  # until the field's position first comes within D, nothing changes
    assert (gap.max(axis=1) > 0.1).sum() >= 2  # and near the goal the floor moves the loiter


def test_navigation_margin_takes_a_goal_floor_until_reset_and_refuses_bad_values():
    cfg = EnvConfig(num_obstacles=2, spoof_planner=True)
    env = UAVDeconflictionEnv(config=cfg)
    env.reset(seed=3)
    env.navigation_margin(0.5, 3.0)
    assert env._goal_floor() == 3.0 and env.nav_margin == 0.5
    env.navigation_margin(0.5)
    assert env._goal_floor() == cfg.planner_goal_floor  # None: the config's
    env.navigation_margin(0.5, 3.0)
    env.reset(seed=3)
    assert env.nav_goal_floor is None and env.nav_margin is None
    for bad in (-0.1, float("nan"), 1e4, "x"):
        with pytest.raises(ValueError, match="navigation goal floor"):
            env.navigation_margin(0.5, bad)
    with pytest.raises(ConfigError, match="planner_goal_floor"):
        EnvConfig(planner_goal_floor=-1.0)


@pytest.mark.parametrize("floor, near, misses", [(3.0, 1.2, 0.5), (0.75, 0.6, 0.1)], ids=["D3", "D0.75"])
@pytest.mark.parametrize("kind", ["interval", "affine"])
def test_the_set_arithmetic_contains_the_floored_field_and_misses_it_without_the_floor(kind, floor, near, misses):
    from certify.reach import flow_sets as F
    from certify.reach.affine import Aff, Symbols
    from certify.reach.interval import Interval
    from certify.reach.step_interval import Unbounded

    rng = np.random.default_rng(2)
    cfg, blind = EnvConfig(planner_goal_floor=floor), EnvConfig()
    missed = tried = 0
    for _ in range(30):
        pos, c, v, par = _scene(rng, 1, near)
        lo, hi = pos[0] - 0.02, pos[0] + 0.02
        pts = lo + rng.random((300, 3)) * (hi - lo)
        pr = np.broadcast_to(par[0], (300, 3))
        exact = _field(pts, np.broadcast_to(c[0], (300, 1, 3)), np.broadcast_to(v[0], (300, 1, 3)), pr, floor)
        out = []
        for conf in (cfg, blind):
            box, p = Interval(lo[None], hi[None]), [Interval(par[0, i:i + 1], par[0, i:i + 1]) for i in range(3)]
            if kind == "affine":
                sym = Symbols()
                box, p = Aff.from_interval(box, sym), [Aff.from_interval(q, sym) for q in p]
            try:
                out.append(F.flow_velocity(box, GOAL, c[0, 0], v[0, 0], *p, 1.5, conf))
            except Unbounded:
                out.append(None)
        if out[0] is None:
            continue
        tried += 1
        b = out[0]
        assert np.all((b.lo <= exact) & (exact <= b.hi))
        nb = out[1]
        missed += nb is not None and not np.all((nb.lo <= exact) & (exact <= nb.hi))
    assert tried >= 10 and missed >= max(1, int(misses * tried))  # the floor is what the bounds hold
