"""Verifiable DDPG (agents/verifiable.py): its bound holds every action the moved positions give,
follows the running normaliser, keeps the verifier's correlation, and its penalty narrows it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.verifiable import VerifiableConfig, VerifiableDDPG

GOAL = np.array([10.0, 10.0, 5.5])


def _observations(pos: np.ndarray, centre: np.ndarray, vel: np.ndarray) -> torch.Tensor:
    """The env's observation (goal - P̃, c - P̃, v) for perceived positions pos (N, 3)."""
    n = pos.shape[0]
    return torch.as_tensor(
        np.concatenate([GOAL - pos, centre - pos, np.broadcast_to(vel, (n, 3))], 1), dtype=torch.float32
    )


def _learner(seed: int = 0, **cfg) -> VerifiableDDPG:
    learner = VerifiableDDPG(9, 3, VerifiableConfig(**cfg), torch.Generator().manual_seed(seed))
    learner.normalizer.update(np.random.default_rng(seed).normal(2.0, 3.0, (500, 9)))
    return learner


@pytest.mark.parametrize("radius", [0.05, 0.3, 1.0])
def test_bound_holds_every_action_of_the_moved_positions(radius):
    torch.manual_seed(1)
    learner = _learner(1)
    rng = np.random.default_rng(2)
    for _ in range(4):
        pos, centre, vel = rng.uniform(0, 10, 3), rng.uniform(0, 10, 3), rng.normal(0, 1, 3)
        lb, ub = learner.action_bounds(_observations(pos[None], centre, vel), radius)
        moves = np.concatenate([rng.uniform(-radius, radius, (2000, 3)), radius * rng.choice([-1.0, 1.0], (200, 3))])
        with torch.no_grad():
            act = learner.actor(_observations(pos + moves, centre, vel))
        assert torch.all(act <= ub + 1e-5) and torch.all(act >= lb - 1e-5)


def test_bound_follows_the_running_normaliser():
    learner = _learner(3)
    obs = _observations(np.array([[1.0, 2.0, 5.0]]), np.array([4.0, 4.0, 5.0]), np.zeros(3))
    before = learner.action_bounds(obs, 0.3)
    learner.normalizer.update(np.random.default_rng(4).normal(-5.0, 20.0, (5000, 9)))
    lb, ub = learner.action_bounds(obs, 0.3)
    assert not torch.allclose(before[0], lb)
    moves = np.random.default_rng(5).uniform(-0.3, 0.3, (2000, 3))
    with torch.no_grad():
        act = learner.actor(_observations(np.array([1.0, 2.0, 5.0]) + moves, np.array([4.0, 4.0, 5.0]), np.zeros(3)))
    assert torch.all(act <= ub + 1e-5) and torch.all(act >= lb - 1e-5)


def test_bound_keeps_the_correlation_of_the_two_relative_positions():
    # a box on the six moved entries independently holds observations no position gives: wider
    learner = _learner(6)
    obs = _observations(np.array([[2.0, 3.0, 5.0], [6.0, 6.0, 5.0]]), np.array([5.0, 5.0, 5.0]), np.ones(3))
    lb, ub = learner.action_bounds(obs, 0.5)
    al = learner._al
    z = learner.actor.normalizer(obs)
    half = torch.cat([0.5 / learner.normalizer.std[:6], torch.zeros(3)]).expand_as(z)
    ptb = al.PerturbationLpNorm(norm=float("inf"), x_L=z - half, x_U=z + half)
    bounded = al.BoundedModule(learner.actor.body, torch.zeros(1, 9), verbose=False)
    blo, bhi = bounded.compute_bounds(x=(al.BoundedTensor(z, ptb),), method="CROWN-IBP")
    assert torch.all(ub - lb <= bhi - blo + 1e-6)
    assert torch.any(ub - lb < bhi - blo - 1e-3)


def test_penalty_gradient_reaches_the_actor_and_never_moves_the_fold():
    learner = _learner(7, kappa_start=0, kappa_ramp=0, reg_every=1)
    obs = torch.randn(8, 9) * 3
    learner.width_penalty(obs, 0.3).mean().backward()
    assert sum(float(p.grad.abs().sum()) for p in learner.actor.body.parameters()) > 0
    fold = learner._net.fold.weight.detach().clone()
    learner.update(_batch(np.random.default_rng(7)))
    assert torch.equal(learner._net.fold.weight, fold)  # the normaliser did not move either


def _batch(rng: np.random.Generator, n: int = 64) -> dict[str, torch.Tensor]:
    obs = torch.as_tensor(rng.normal(2.0, 3.0, (n, 9)), dtype=torch.float32)
    return {
        "obs": obs,
        "act": torch.as_tensor(rng.uniform(-1, 1, (n, 3)), dtype=torch.float32),
        "rew": torch.as_tensor(rng.normal(0, 1, n), dtype=torch.float32),
        "next_obs": obs + 0.1,
        "done": torch.zeros(n),
    }


def test_penalty_narrows_the_bound_against_plain_ddpg():
    widths = {}
    for kappa in (0.0, 50.0):
        torch.manual_seed(8)
        learner = _learner(8, kappa=kappa, kappa_start=0, kappa_ramp=0, radius_ramp=0, reg_every=1, tube_radius=0.5)
        rng = np.random.default_rng(9)
        for _ in range(150):
            learner.update(_batch(rng))
        probe = _batch(np.random.default_rng(10), 128)["obs"]
        widths[kappa] = float(learner.width_penalty(probe, 0.5).mean())
    assert widths[50.0] < 0.5 * widths[0.0]


def test_schedule_ramps_kappa_and_radius_after_the_warm_up():
    cfg = VerifiableConfig(kappa=2.0, tube_radius=0.4, kappa_start=10, kappa_ramp=10, radius_ramp=20)
    assert cfg.kappa_at(9) == 0.0 and cfg.kappa_at(14) == pytest.approx(1.0) and cfg.kappa_at(100) == 2.0
    assert (
        cfg.radius_at(0) == pytest.approx(0.02) and cfg.radius_at(19) == pytest.approx(0.2) and cfg.radius_at(50) == 0.4
    )


def test_train_cli_records_kappa_radius_and_planner_margin_in_the_sidecar(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "run"
    argv = ["train", "verifiable", "--preset", "smoke", "--kappa", "3", "--tube-radius", "0.4",
            "--planner-margin", "0.5", "--out", str(out), "--quiet"]  # fmt: skip
    r = subprocess.run([sys.executable, "-m", "certify", *argv], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1], timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "policy.json").read_text())
    assert meta["algorithm"] == "verifiable"
    assert meta["algo_config"]["kappa"] == 3.0 and meta["algo_config"]["tube_radius"] == 0.4
    assert meta["env_config"]["planner_margin"] == 0.5
