"""EnvConfig.planner_margin / UAVDeconflictionEnv.navigation_margin: the flow field avoids each
obstacle as if it were larger, while the clearance, the reward and the observation keep the true
obstacle. Every implementation of the step honours it alike (the single env, the batched numpy and
compiled steps, the verifier's torch port and its set arithmetic), and it changes the flight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from reach_port_check import assert_port_follows_env

from agents.checkpoint import load_policy
from envs import EnvConfig, UAVDeconflictionEnv
from envs.config import ConfigError
from envs.vector_env import UAVDeconflictionVectorEnv

DDPG = load_policy(Path(__file__).resolve().parents[1] / "policies" / "ddpg")


def _flight(env, steps, action=(0.0, 0.0, 0.0), placed=True):
    env.reset(seed=3, options={"start_position": [0.5, 2.5, 5.5], "patterns": [4, 5]} if placed else None)
    out = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(np.array(action))
        out.append((info["true_position"], r, obs, info["clearance_true"]))
        if term or trunc:
            break
    return out


def test_the_single_env_and_the_batched_steps_agree_under_a_margin_and_the_margin_moves_the_uav():
    cfg = EnvConfig(num_obstacles=2, planner_margin=0.7, spoof_planner=True)
    for backend in ("numpy", "numba"):
        v = UAVDeconflictionVectorEnv(1, config=cfg, backend=backend)
        v.reset(seed=3)  # the single env's episode of seed 3 (tests/test_env.py: the two forms agree)
        for pos, r, obs, clear in _flight(UAVDeconflictionEnv(config=cfg), 80, placed=False):
            o, rr, term, trunc, info = v.step(np.zeros((1, 3)))
            np.testing.assert_allclose(info["true_position"][0], pos, atol=1e-9, rtol=0)
            np.testing.assert_allclose(rr[0], r, atol=1e-9, rtol=0)
            np.testing.assert_allclose(o[0], obs, atol=1e-9, rtol=0)
            np.testing.assert_allclose(info["clearance_true"][0], clear, atol=1e-9, rtol=0)
    single = _flight(UAVDeconflictionEnv(config=cfg), 80)
    plain = _flight(UAVDeconflictionEnv(config=EnvConfig(num_obstacles=2, spoof_planner=True)), 80)
    gaps = [np.linalg.norm(a[0] - b[0]) for a, b in zip(single, plain, strict=False)]
    assert max(gaps) > 0.05  # the margin changed the path (it would be vacuous otherwise)
    mins = min(c for *_, c in single), min(c for *_, c in plain)
    assert mins[0] > mins[1]  # and kept the UAV farther from the true obstacles


def test_navigation_margin_overrides_the_config_until_reset_and_refuses_bad_values():
    env = UAVDeconflictionEnv(config=EnvConfig(num_obstacles=2, spoof_planner=True))
    with_cfg = _flight(UAVDeconflictionEnv(config=EnvConfig(num_obstacles=2, spoof_planner=True, planner_margin=0.7)), 30)
    env.reset(seed=3, options={"start_position": [0.5, 2.5, 5.5], "patterns": [4, 5]})
    env.navigation_margin(0.7)
    got = [env.step(np.zeros(3))[4]["true_position"] for _ in range(30)]
    np.testing.assert_allclose(np.array(got), np.array([x[0] for x in with_cfg]), atol=0, rtol=0)
    plain = _flight(UAVDeconflictionEnv(config=EnvConfig(num_obstacles=2, spoof_planner=True)), 30)
    assert np.abs(np.array(got) - np.array([x[0] for x in plain])).max() > 1e-6  # the override acted
    env.reset(seed=3)
    assert env.nav_margin is None
    for bad in (-0.1, float("nan"), 1e4):
        with pytest.raises(ValueError, match="navigation margin"):
            env.navigation_margin(bad)
    with pytest.raises(ConfigError, match="planner_margin"):
        EnvConfig(planner_margin=-1.0)


def test_the_verifiers_port_follows_the_env_under_a_margin():
    from certify.reach.scenario import Scenario

    for pattern, others in ((3, ()), (4, (5,))):
        cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (pattern, *others),
                                   "num_obstacles": 1 + len(others), "spoof_planner": True, "planner_margin": 0.6})
        sc = Scenario(cfg, pattern, (0.5, 2.5, 5.5), 0.05, 0.3, 40, others=others)
        assert sc.field_radius == 2.1 and sc.radius == 1.5
        env = UAVDeconflictionVectorEnv(16, config=cfg)
        env.reset(seed=pattern)
        assert_port_follows_env(sc, env, DDPG.actor, steps=40, seed=pattern, beta=0.3)


@pytest.mark.parametrize("horizon", [12, pytest.param(40, marks=pytest.mark.slow)])
def test_a_verified_run_under_a_margin_holds_its_samples(horizon):
    """The set arithmetic uses the margin's radius for the field: sampled flights (the env's own,
    with the margin) stay inside the boxes; boxes computed for the field without the margin do not
    hold them."""
    from dataclasses import replace

    from certify.reach.actor_bounds import ActorBounds
    from certify.reach.sampling import sampled
    from certify.reach.scenario import Scenario
    from certify.reach.verifier import verify

    cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (1,), "spoof_planner": True,
                               "planner_margin": 1.0})  # fmt: skip
    sc = Scenario(cfg, 1, (0.5, 2.5, 5.5), 0.0, 0.0, horizon)
    bounds = ActorBounds(DDPG.actor, DDPG.env_config.goal)
    s = sampled(sc, DDPG.actor, 50, seed=0)
    res = verify(sc, bounds, max_splits=0)
    assert res.certified_steps >= 0.75 * horizon

    def inside(r):
        ok = True
        for k in range(r.certified_steps + 1):
            box, x = r.run.pos[k], s["positions"][:, k]
            ok &= bool(np.all((x >= box.lo[0]) & (x <= box.hi[0])))
        return ok

    assert inside(res)
    blind = verify(replace(sc, env=EnvConfig.from_dict({**cfg.to_dict(), "planner_margin": 0.0})), bounds, max_splits=0)
    assert not inside(blind)


@pytest.mark.slow
def test_certify_verify_flies_the_ifds_fallback_with_its_margin(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "v"
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--policy", "ifds:2,3,1.5", "--planner-margin", "1.0",
                        "--patterns", "4", "--horizon", "12", "--bias", "0.25", "--bias-rate", "0", "--samples", "100",
                        "--search-restarts", "2", "--search-iterations", "2", "--splits", "0", "--quiet", "--out",
                        str(out)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "verify.json").read_text())
    assert doc["policy"] == "ifds:2,3,1.5" and doc["planner_margin"] == 1.0
    assert doc["scenario"]["env_config"]["planner_margin"] == 1.0
    p = doc["patterns"]["4"]
    assert p["soundness"]["outside_boxes"] == 0 and p["soundness"]["below_bound"] == 0 and p["certified_steps"] == 12
    for argv, needle in ((["--policy", "ifds:5,3,1"], "lies outside the env's"), (["--policy", "ifds:1,2"], "3 numbers")):
        bad = subprocess.run([sys.executable, "-m", "certify", "verify", *argv, "--out", str(tmp_path / "w")],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert bad.returncode == 2 and needle in bad.stderr and bad.stderr.count("\n") == 1
