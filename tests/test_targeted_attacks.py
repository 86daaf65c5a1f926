"""Momentum critic PGD and action-targeted PGD: inside the ball at every step (a planted missing
projection turns the check red), the analytic worst case reached on a linear victim, the best
iterate never worse than the last, the target search finding the known worst target on episodes
disjoint from the evaluation, and the cached target refused when tampered with."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents import obs_attacks as oa
from agents import targeted_pgd as tp
from certify.attacks.threats import Threat, kind_named


def _linear_victim(w: np.ndarray, std: np.ndarray, low=-30.0, high=30.0):
    """μ(s) = W s (W: (k, d)), Q(s, a) = -|a|²."""
    wt = torch.as_tensor(np.atleast_2d(w), dtype=torch.float32)
    return SimpleNamespace(actor=lambda s: s @ wt.T, critic=lambda s, a: -(a**2).sum(dim=1),
                           normalizer=SimpleNamespace(std=torch.as_tensor(std, dtype=torch.float32)),
                           low=np.full(wt.shape[0], low), high=np.full(wt.shape[0], high))  # fmt: skip


def _inside(adv: torch.Tensor, obs: torch.Tensor, radius: torch.Tensor) -> bool:
    return bool(torch.all((adv - obs).abs() <= radius * (1 + 1e-6)))


def _attacks():
    target = tp.Target(1, (1,))
    return {"momentum": oa.MomentumCriticPGD(0.5), "targeted": tp.TargetedPGD(0.5, target)}


@pytest.mark.parametrize("name", ["momentum", "targeted"])
def test_each_new_attack_stays_in_its_ball_and_a_missing_projection_is_caught(name, monkeypatch):
    rng = np.random.default_rng(0)
    w, std = rng.normal(size=6), rng.uniform(0.5, 2.0, size=6)
    victim = _linear_victim(w, std)
    obs = torch.as_tensor(rng.normal(size=(64, 6)) * 3, dtype=torch.float32)
    radius = 0.5 * torch.as_tensor(std, dtype=torch.float32)[None]
    attack = _attacks()[name]
    assert _inside(attack.perturb(obs, victim, radius, torch.Generator().manual_seed(1)), obs, radius)
    monkeypatch.setattr(oa, "_project", lambda x, lo, hi: x)  # the planted violation: no projection
    assert not _inside(attack.perturb(obs, victim, radius, torch.Generator().manual_seed(1)), obs, radius)


def test_momentum_pgd_reaches_the_analytic_worst_case_of_a_linear_victim():
    rng = np.random.default_rng(3)
    w, std = rng.normal(size=6), rng.uniform(0.5, 2.0, size=6)
    obs = torch.as_tensor(rng.normal(size=(64, 6)) * 3, dtype=torch.float32)
    radius = 0.5 * torch.as_tensor(std, dtype=torch.float32)[None]
    adv = oa.MomentumCriticPGD(0.5).perturb(obs, _linear_victim(w, std), radius, torch.Generator().manual_seed(1))
    best = (obs.double() @ torch.as_tensor(w)).abs() + 0.5 * np.sum(np.abs(w) * std)  # |w·s| + ε Σ|w|σ
    np.testing.assert_allclose((adv.double() @ torch.as_tensor(w)).abs(), best, rtol=1e-5)


@pytest.mark.parametrize("pattern,sign", [((1,), -1.0), ((2,), 1.0)], ids=["low", "high"])
def test_targeted_pgd_moves_the_action_as_far_toward_its_target_as_the_ball_allows(pattern, sign):
    rng = np.random.default_rng(4)
    w, std = rng.normal(size=5), rng.uniform(0.5, 2.0, size=5)
    obs = torch.as_tensor(rng.normal(size=(32, 5)), dtype=torch.float32)
    radius = 0.3 * torch.as_tensor(std, dtype=torch.float32)[None]
    victim = _linear_victim(w, std, low=-100.0, high=100.0)  # a box far away: the ball binds, not the target
    adv = tp.TargetedPGD(0.3, tp.Target(1, pattern)).perturb(obs, victim, radius, torch.Generator().manual_seed(2))
    reached = adv.double() @ torch.as_tensor(w)
    want = obs.double() @ torch.as_tensor(w) + sign * 0.3 * np.sum(np.abs(w) * std)
    np.testing.assert_allclose(reached, want, rtol=1e-5, atol=1e-5)


def test_the_opposite_mode_targets_the_far_end_from_the_clean_action_and_free_outputs_are_not_pulled():
    clean = torch.tensor([[0.5, -0.2, 0.1], [-0.7, 0.3, 0.0]])
    low, high = torch.tensor([[-1.0, -2.0, -1.0]]), torch.tensor([[1.0, 2.0, 3.0]])
    target, mask = tp.target_actions((3, 3, 0), clean, low, high)
    np.testing.assert_array_equal(target[:, :2], [[-1.0, 2.0], [1.0, -2.0]])
    np.testing.assert_array_equal(mask, [[1, 1, 0], [1, 1, 0]])
    assert len(tp.candidates(3)) == 63 and len(set(tp.candidates(3))) == 63 and (0, 0, 0) not in tp.candidates(3)
    assert len(tp.candidates(5)) == 3 * 5 + 3


def test_the_best_iterate_is_never_worse_than_the_last_from_the_same_starts():
    rng = np.random.default_rng(5)
    obs = torch.as_tensor(rng.normal(size=(40, 4)), dtype=torch.float32)
    radius = torch.full((1, 4), 0.8)
    loss = lambda x, s: torch.sin(5 * x).sum(dim=1) - (x**2).sum(dim=1)  # noqa: E731 - many local maxima
    last = oa.pgd(obs, radius, loss, 6, 3, torch.Generator().manual_seed(7), momentum=0.9)
    best = oa.pgd(obs, radius, loss, 6, 3, torch.Generator().manual_seed(7), momentum=0.9, best_iterate=True)
    assert torch.all(loss(best, obs) >= loss(last, obs) - 1e-6) and torch.any(loss(best, obs) > loss(last, obs) + 1e-4)


class _ToyVectorEnv(gym.vector.VectorEnv):
    """Two action outputs in [-1, 1]; reward -(a_0 - 0.5)² - (a_1 + 0.5)²; 6 steps an episode. The
    observation is noise around (1, -1), which a linear victim maps to its best action (0.5, -0.5):
    the worst target is output 0 low and output 1 high. Seeds are recorded."""

    seeds: list = []

    def __init__(self, n: int) -> None:
        self.num_envs, self.limit = n, 6
        self.single_observation_space = gym.spaces.Box(-10, 10, (2,))
        self.single_action_space = gym.spaces.Box(-1, 1, (2,))
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, n)

    def _obs(self):
        return np.array([1.0, -1.0]) + 0.1 * self.rng.standard_normal((self.num_envs, 2))

    def reset(self, *, seed=None, options=None):
        type(self).seeds.append(seed)
        self.rng, self.t = np.random.default_rng(seed), 0
        return self._obs(), {}

    def step(self, actions):
        self.t += 1
        a = np.clip(np.asarray(actions), -1, 1)
        r = -((a[:, 0] - 0.5) ** 2) - (a[:, 1] + 0.5) ** 2
        done = np.full(self.num_envs, self.t >= self.limit)
        return self._obs(), r, np.zeros(self.num_envs, bool), done, {}


def test_the_target_search_finds_the_known_worst_target_on_episodes_disjoint_from_the_evaluation():
    victim = _linear_victim(np.array([[0.5, 0.0], [0.0, 0.5]]), np.array([1.0, 1.0]), low=-1.0, high=1.0)
    _ToyVectorEnv.seeds = []
    cfg = tp.TargetedConfig(search_episodes=4, confirm_episodes=4, keep=6)  # past the 4 equal worst: a max would show
    target, record = tp.search(victim, _ToyVectorEnv, 1.0, cfg)
    t, mask = tp.target_actions(target.pattern, torch.tensor([[0.5, -0.5]]), torch.tensor([[-1.0, -1.0]]), torch.tensor([[1.0, 1.0]]))
    np.testing.assert_array_equal(t, [[-1.0, 1.0]])
    np.testing.assert_array_equal(mask, [[1.0, 1.0]])
    assert len(record) == 15  # every pattern of two outputs, 4^2 - 1
    assert all(s >= cfg.seed for s in _ToyVectorEnv.seeds)  # never an evaluation seed (all below 10^7)


def test_a_cached_target_round_trips_and_a_tampered_one_is_refused(tmp_path):
    from agents.checkpoint import load_policy

    victim = load_policy("policies/ddpg")
    side = tmp_path / "t.json"
    target = tp.Target(3, (2, 1, 0))
    from safetensors.torch import save as st_save

    from agents import learned_cache

    def write(modes):
        blob = st_save({"modes": torch.tensor(modes, dtype=torch.float32)})
        learned_cache.save(side, blob, tp.FORMAT, victim.meta["weights_sha256"], "policies/ddpg", 1.0, {}, "test")

    write(list(target.pattern))
    assert tp.load(side, victim).pattern == (2, 1, 0)
    for bad in ([0.0, 0.0, 0.0], [4.0, 1.0, 0.0], [0.5, 1.0, 0.0], [-1.0, 1.0, 0.0]):
        write(bad)
        with pytest.raises(ValueError, match="not a target"):
            tp.load(side, victim)


def test_both_new_kinds_are_registered_causal_and_refuse_what_they_cannot_run():
    for name in ("momentum", "targeted"):
        t = Threat.parse(f"{name}:0.5")
        assert Threat.parse(t.spec()) == t and t.attacker_model == "causal"
    assert kind_named("momentum").needs_q and not kind_named("targeted").needs_q
    assert kind_named("targeted").learned and not kind_named("momentum").learned
