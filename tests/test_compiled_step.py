"""The compiled batched step (envs/compiled_step.py) equals the numpy reference to 1e-9: rewards,
observations and every info key, along trajectories with resets, spoofing and rate limits, and
on states placed on and inside obstacles (where the log-space clamps act)."""

from __future__ import annotations

import numpy as np
import pytest

from envs import EnvConfig
from envs.vector_env import UAVDeconflictionVectorEnv

CASES = [
    (1, {}),
    (8, {}),
    (3, {"obstacle_axes": (1.0, 1.5, 2.0)}),
    (3, {"obstacle_exponent": 2.0, "obstacle_axes": (1.0, 1.5, 2.0)}),
    (5, {"nearest_k": 3, "spoof_planner": True}),
    (2, {"rate_limits": False, "spoof_planner": True}),
    (3, {"planner_margin": 0.8, "spoof_planner": True}),  # the field's obstacles larger than the true ones
]


def _pair(n, extra, rows=48):
    cfg = EnvConfig(num_obstacles=n, max_steps=120, **extra)
    return UAVDeconflictionVectorEnv(rows, config=cfg, backend="numpy"), UAVDeconflictionVectorEnv(rows, config=cfg, backend="numba")


def _assert_same(out_a, out_b):
    for x, y in zip(out_a[:4], out_b[:4], strict=True):
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-9)
    assert out_a[4].keys() == out_b[4].keys()
    for k in out_a[4]:
        np.testing.assert_allclose(np.asarray(out_b[4][k], float), np.asarray(out_a[4][k], float), rtol=0, atol=1e-9)


@pytest.mark.parametrize("n,extra", CASES)
def test_compiled_step_equals_numpy_along_trajectories_with_resets_and_spoofing(n, extra):
    a, b = _pair(n, extra)
    (obs_a, info_a), (obs_b, info_b) = a.reset(seed=5), b.reset(seed=5)
    _assert_same((obs_a, 0, 0, 0, info_a), (obs_b, 0, 0, 0, info_b))
    rng = np.random.default_rng(n)
    for t in range(300):  # past max_steps: autoreset rows too
        act = rng.uniform(-1.5, 1.5, (a.num_envs, 3))
        if t % 3 == 0:
            bias = rng.normal(0.0, 0.6, (a.num_envs, 3))
            a.spoof_bias, b.spoof_bias = bias, bias
        _assert_same(a.step(act), b.step(act))


@pytest.mark.parametrize("n,extra", CASES[:4])
def test_compiled_step_equals_numpy_on_and_inside_obstacles(n, extra):
    a, b = _pair(n, extra, rows=32)
    a.reset(seed=0)
    b.reset(seed=0)
    rng = np.random.default_rng(1)
    # each row at an obstacle's centre, on its surface scale, or just outside, with a random past step
    scale = rng.choice([0.0, 1e-9, 0.5, 1.0, 1.01, 3.0], size=(a.num_envs, 1))
    pos = a._centres[:, 0] + scale * rng.normal(size=(a.num_envs, 3))
    prev = rng.normal(0.0, 0.3, (a.num_envs, 3))
    for env in (a, b):
        env._pos, env._prev_step, env._has_prev[:] = pos.copy(), prev.copy(), True
        env._true_clearance = None
    act = rng.uniform(-1, 1, (a.num_envs, 3))
    _assert_same(a.step(act), b.step(act))


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="backend"):
        UAVDeconflictionVectorEnv(2, config=EnvConfig(), backend="cuda")


def test_the_compiled_step_is_the_default_and_the_variable_picks_the_reference(monkeypatch):
    from envs.vector_env import BACKEND_VARIABLE

    monkeypatch.delenv(BACKEND_VARIABLE, raising=False)
    assert UAVDeconflictionVectorEnv(2, config=EnvConfig())._backend == "numba"
    monkeypatch.setenv(BACKEND_VARIABLE, "numpy")
    assert UAVDeconflictionVectorEnv(2, config=EnvConfig())._backend == "numpy"
    assert UAVDeconflictionVectorEnv(2, config=EnvConfig(), backend="numba")._backend == "numba"  # explicit wins
    monkeypatch.setenv(BACKEND_VARIABLE, "cuda")
    with pytest.raises(ValueError, match="CERTIFY_ENV_BACKEND must be one of numpy, numba"):
        UAVDeconflictionVectorEnv(2, config=EnvConfig())
