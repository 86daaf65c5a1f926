"""The observation attacks' two savings keep every number (agents/obs_attacks.py `pgd`,
agents/pgd.py, envs/rollout.py `fly`): PGD's restarts run as one batch and choose exactly what
restarts run one after another choose, and a flight attacks only the rows still in their episode,
its trajectories bitwise those of attacking every row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agents import obs_attacks as oa
from agents.checkpoint import load_policy
from agents.pgd import pgd_attack

ROOT = Path(__file__).resolve().parents[1]


def sequential_pgd(obs, radius, loss_fn, steps, restarts, generator, step_frac=0.3):
    """The reference: restarts one after another, a strictly better loss replacing the best."""
    lo, hi = obs - radius, obs + radius
    best = obs.clone()
    best_loss = torch.full((obs.shape[0],), -torch.inf, dtype=obs.dtype)
    step = step_frac * radius
    for _ in range(restarts):
        u = torch.rand(obs.shape, generator=generator, dtype=obs.dtype)
        x = oa._project(obs + (2 * u - 1) * radius, lo, hi)
        for _ in range(steps):
            x.requires_grad_(True)
            (g,) = torch.autograd.grad(loss_fn(x).sum(), x)
            with torch.no_grad():
                x = oa._project(x + step * g.sign(), lo, hi)
        with torch.no_grad():
            val = loss_fn(x)
            better = val > best_loss
            best[better], best_loss[better] = x[better], val[better]
    return best


@pytest.fixture(scope="module")
def victim():
    return load_policy(ROOT / "policies" / "ddpg")


def _states(n: int, seed: int) -> torch.Tensor:
    from envs import UAVDeconflictionVectorEnv

    env = UAVDeconflictionVectorEnv(n, num_obstacles=3)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        obs, *_ = env.step(rng.uniform(-1, 1, (n, 3)))
    return torch.as_tensor(obs, dtype=torch.float32)


@pytest.mark.parametrize("restarts", [1, 3, 16])
def test_batched_restarts_choose_what_sequential_restarts_choose(victim, restarts):
    x = _states(24, restarts)
    radius = 0.7 * victim.normalizer.std.to(torch.float32).reshape(1, -1)
    ref = sequential_pgd(x, radius, lambda z: -victim.critic(x, victim.actor(z)), 5, restarts, torch.Generator().manual_seed(9))
    got = oa.pgd(x, radius, lambda z, s: -victim.critic(s, victim.actor(z)), 5, restarts, torch.Generator().manual_seed(9))
    assert torch.equal(ref, got)


def test_a_row_mask_attacks_those_rows_as_the_full_batch_would_and_leaves_the_rest(victim):
    x = _states(30, 4)
    radius = victim.normalizer.std.to(torch.float32).reshape(1, -1)
    rows = torch.zeros(30, dtype=torch.bool)
    rows[[0, 7, 8, 29]] = True
    for attack in (oa.CriticPGD(1.0, steps=4, restarts=5), oa.MaximalActionDifference(1.0, steps=4, restarts=3),
                   oa.SmoothedCriticPGD(1.0, np.full(9, 0.1), samples=3, steps=3, restarts=2)):  # fmt: skip
        full = attack.perturb(x, victim, radius, torch.Generator().manual_seed(2))
        part = attack.perturb(x, victim, radius, torch.Generator().manual_seed(2), rows=rows)
        assert torch.equal(part[rows], full[rows]) and torch.equal(part[~rows], x[~rows]), attack.name
    full = pgd_attack(x, victim.actor, victim.critic, 1.0, victim.normalizer.std, 5, torch.Generator().manual_seed(3))
    part = pgd_attack(x, victim.actor, victim.critic, 1.0, victim.normalizer.std, 5, torch.Generator().manual_seed(3),
                      rows=rows)  # fmt: skip
    assert torch.equal(part[rows], full[rows]) and torch.equal(part[~rows], x[~rows])


def test_a_nan_loss_never_wins_a_restart():
    x = torch.zeros((4, 2))
    radius = torch.ones((1, 2))

    def loss(z, s):  # NaN on rows 0 and 1 (every restart), finite elsewhere
        v = -((z - 0.5) ** 2).sum(dim=1)
        return torch.where(torch.arange(z.shape[0]) % 4 < 2, torch.full_like(v, torch.nan), v)

    got = oa.pgd(x, radius, loss, 3, 4, torch.Generator().manual_seed(0))
    assert torch.equal(got[:2], x[:2]) and not torch.equal(got[2:], x[2:])


@pytest.mark.parametrize("spec", ["pgd:2", "critic:1"])
def test_a_flight_attacks_live_rows_only_and_its_trajectories_do_not_change(victim, spec, monkeypatch):
    import envs.rollout as R
    from certify.attacks.threats import Threat, ThreatContext
    from certify.runner.collect import collect
    from envs import EnvConfig

    cfg = EnvConfig.from_dict({**victim.env_config.to_dict(), "num_obstacles": 4, "max_steps": 150})
    ctx = ThreatContext(victim=victim, nominal=victim)
    seen = []
    real = oa.CriticPGD.perturb

    def counting(self, obs, v, radius, gen, rows=None):
        seen.append(obs.shape[0] if rows is None else int(rows.sum()))
        return real(self, obs, v, radius, gen, rows=rows)

    from common.torch_threads import single_threaded

    monkeypatch.setattr(oa.CriticPGD, "perturb", counting)
    with single_threaded():  # one thread: the suite's other worker has the other core
        live = collect(victim.actor, cfg, Threat.parse(spec), 8, seed=1, context=ctx)
        attacked_live = list(seen)
        monkeypatch.setattr(R, "_one_episode_wrappers", lambda env: [])
        seen.clear()
        every = collect(victim.actor, cfg, Threat.parse(spec), 8, seed=1, context=ctx)
    for a, b in zip(live.obs, every.obs, strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(live.rew, every.rew, strict=True):
        assert np.array_equal(a, b)
    if spec == "critic:1":
        lengths = sorted(len(r) for r in live.rew)
        assert lengths[0] < lengths[-1]  # some rows ended early: there was something to skip
        assert sum(attacked_live) < sum(seen) and max(attacked_live) == 8


def test_fly_leaves_the_wrappers_as_it_found_them(victim):
    from agents.obs_attacks import ObservationAttack
    from envs import EnvConfig, UAVDeconflictionVectorEnv
    from envs.rollout import MetricsRecorder, fly

    env = ObservationAttack(UAVDeconflictionVectorEnv(3, config=EnvConfig(max_steps=5)), oa.RandomNoise(1.0), victim)
    fly(env, lambda o: np.zeros((3, 3)), 5, [MetricsRecorder()], seed=0)
    assert env.one_episode_per_row is False
