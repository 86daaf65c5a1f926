"""Algorithm 3 as its text reads it, beside the shipped reading (agents/curad_config.py,
ALGORITHM3_CHOICES): `while ε < ε_max` runs no stage at ε_max; eq. B.8's gradient taken at the
minibatch's action is the default step's gradient when that action is the players' own; Algorithm
2's squared TD errors; the expert's TD errors from the trained critic at PGD ε = 1.0; and
`certify train curad --as-written` sets all four."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from curad_helpers import tiny

from agents.curad import CurAd, CurAdConfig
from agents.curad_config import AS_WRITTEN, stage_schedule

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def models():
    from agents.checkpoint import load_policy

    return load_policy(ROOT / "policies" / "mne_alpha0.1"), load_policy(ROOT / "policies" / "ddpg")


def test_while_eps_below_eps_max_runs_no_stage_at_eps_max():
    assert stage_schedule(CurAdConfig()) == [2.0, 2.25, 2.5, 2.75, 3.0, 3.25, 3.5, 3.75, 4.0]
    assert stage_schedule(CurAdConfig(stage_rule="below")) == [2.0, 2.25, 2.5, 2.75, 3.0, 3.25, 3.5, 3.75]
    assert stage_schedule(CurAdConfig(eps0=2.0, eps_max=2.0, stage_rule="below")) == [2.0]  # one stage at least
    with pytest.raises(ValueError, match="stage_rule"):
        stage_schedule(CurAdConfig(stage_rule="sometimes"))


def test_b8_at_the_players_own_action_is_the_default_players_step(models):
    """The sampled-action step (eq. B.8) and the default step move the agent identically when the
    minibatch's action is the mixture the players would take: same gradient, same SGLD draw (the
    default adversary then steps at the moved agent's action, B.8 at the minibatch's: they differ)."""
    from agents.action_robust import ActionRobust, ARConfig

    src = models[0]
    learners = []
    for _ in range(2):
        gen = torch.Generator().manual_seed(5)
        L = ActionRobust(src.actor.obs_dim, 3, ARConfig(alpha=0.1, variant="mne", hidden=tuple(src.meta["hidden"])), gen)
        for name in ("actor", "critic", "adversary"):
            getattr(L, name).load_state_dict(src.modules[name].state_dict())
        L.normalizer.load_state_dict(src.normalizer.state_dict())
        learners.append(L)
    s = torch.randn(32, src.actor.obs_dim) * src.normalizer.std + src.normalizer.mean
    with torch.no_grad():
        own = learners[1].mixture(learners[1].actor(s), learners[1].adversary(s))
    learners[0].player_steps(s, 0.0, rounds=True)
    learners[1].player_steps(s, 0.0, rounds=True, at=own)
    for p, q in zip(learners[0].actor.parameters(), learners[1].actor.parameters(), strict=True):
        assert torch.allclose(p, q, atol=1e-6)


def test_b8_at_another_action_takes_the_gradient_there(models):
    from agents.action_robust import ActionRobust, ARConfig

    src = models[0]
    gen = torch.Generator().manual_seed(5)
    L = ActionRobust(src.actor.obs_dim, 3, ARConfig(alpha=0.1, variant="mne", hidden=tuple(src.meta["hidden"])), gen)
    for name in ("actor", "critic", "adversary"):
        getattr(L, name).load_state_dict(src.modules[name].state_dict())
    L.normalizer.load_state_dict(src.normalizer.state_dict())
    before = copy.deepcopy(L.actor.state_dict())
    s = torch.randn(32, src.actor.obs_dim) * src.normalizer.std + src.normalizer.mean
    other = torch.rand(32, 3) * 2 - 1
    a = other.clone().requires_grad_(True)
    g = torch.autograd.grad(L.critic(s, a).sum(), a)[0]
    with torch.no_grad():
        expect = -(0.9) * (L.actor(s) * g).sum(-1).mean()  # the surrogate at the pre-step actor, ∇_a Q at `other`
    actor_loss, _ = L.player_steps(s, 0.0, rounds=True, at=other)
    assert torch.isfinite(actor_loss.detach()) and any(not torch.equal(v, L.actor.state_dict()[k]) for k, v in before.items())
    assert abs(float(actor_loss.detach()) - float(expect)) <= 1e-5 * (1 + abs(float(expect)))


def test_the_squared_expert_td_is_algorithm_2s_normalised_square(models, tmp_path):
    from agents.td import Expert

    runner = CurAd(*models, tiny(eps_max=2.0), tmp_path)
    e = Expert(runner.learner, runner.alpha, runner.gamma)
    n = 20
    batch = {"obs": torch.randn(n, models[0].actor.obs_dim) * models[0].normalizer.std + models[0].normalizer.mean,
             "act": torch.rand(n, 3) * 2 - 1, "rew": torch.randn(n), "done": torch.zeros(n)}  # fmt: skip
    batch["next_obs"] = batch["obs"] + 0.1
    signed, squared = e.td(batch), e.td(batch, squared=True)
    assert torch.allclose(squared, signed**2 / signed.var(), rtol=1e-5)


def test_the_expert_pool_is_the_trained_critics_td_at_eps_one(models, tmp_path, monkeypatch):
    runner = CurAd(*models, tiny(expert_td="trained-eps1", eps_max=3.0), tmp_path)
    eps_seen: list[float] = []
    collect = runner._collect

    def spy(eps, n_steps=None):
        eps_seen.append(eps)
        return collect(eps, n_steps)

    monkeypatch.setattr(runner, "_collect", spy)
    runner.run(progress=False)
    assert eps_seen == [1.0, 1.0]  # one pool per stage, both at ε = 1.0
    assert runner.expert_pool.ndim == 1 and len(runner.expert_pool) == 96 // 4
    log = json.loads((tmp_path / "stage_log.json").read_text())
    assert log["config"]["expert_td"] == "trained-eps1" and len(log["stages"]) == 2


@pytest.mark.slow  # a smoke curriculum through the CLI (about 10 s)
def test_as_written_sets_the_papers_reading_of_all_four(tmp_path):
    out = tmp_path / "aw"
    r = subprocess.run([sys.executable, "-m", "certify", "train", "curad", "--preset", "smoke", "--as-written",
                        "--stage-rule", "through", "--out", str(out), "--quiet"], capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "stage_log.json").read_text())["config"]
    assert {k: cfg[k] for k in AS_WRITTEN} == {**AS_WRITTEN, "stage_rule": "through"}  # an explicit flag wins
    r = subprocess.run([sys.executable, "-m", "certify", "train", "ddpg", "--as-written", "--out", str(tmp_path / "d")],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode != 0 and "Traceback" not in r.stderr


def test_the_offline_flow_draws_the_expert_td_from_a_pool_smaller_than_the_stage(models, tmp_path):
    runner = CurAd(*models, tiny(data_flow="offline", expert_td="trained-eps1", eps_max=2.0), tmp_path)
    log = runner.run(progress=False)  # the pool holds steps_per_stage / 4 errors, the stage steps_per_stage
    assert len(runner.expert_pool) < log[0]["transitions"] and np.isfinite(log[0]["w1_loss"])
