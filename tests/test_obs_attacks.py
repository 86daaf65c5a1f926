"""The observation attack suite: inside its ball, at least as strong as noise where the worst case
is known, specs that round-trip, and `certify attack` end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from agents import obs_attacks as oa
from certify.attacks.threats import Threat, ThreatContext, kind_named, kinds

ROOT = Path(__file__).resolve().parents[1]


def _linear_victim(w: np.ndarray, std: np.ndarray):
    """μ(s) = w·s (one action), Q(s, a) = -a²: the critic attack must maximize |w·(s + δ)|, whose
    maximum over ||δ/σ||∞ <= ε is |w·s| + ε·Σ|w_i|σ_i (δ = ε σ sign(w) sign(w·s))."""
    wt = torch.as_tensor(w, dtype=torch.float32)
    actor = lambda s: (s @ wt)[:, None]  # noqa: E731
    critic = lambda s, a: -(a[:, 0] ** 2)  # noqa: E731
    return SimpleNamespace(actor=actor, critic=critic, normalizer=SimpleNamespace(std=torch.as_tensor(std)))


@pytest.mark.parametrize("attack", [oa.CriticPGD(0.5), oa.MaximalActionDifference(0.5), oa.RandomNoise(0.5)],
                         ids=["critic", "mad", "random"])  # fmt: skip
def test_attacks_stay_in_the_ball_and_white_box_ones_reach_the_analytic_worst_case(attack):
    rng = np.random.default_rng(0)
    w, std = rng.normal(size=6), rng.uniform(0.5, 2.0, size=6)
    victim = _linear_victim(w, std)
    obs = torch.as_tensor(rng.normal(size=(64, 6)) * 3, dtype=torch.float32)
    radius = 0.5 * torch.as_tensor(std, dtype=torch.float32)[None]
    adv = attack.perturb(obs, victim, radius, torch.Generator().manual_seed(1))
    assert torch.all((adv - obs).abs() <= radius * (1 + 1e-6))
    reached = (adv.double() @ torch.as_tensor(w)).abs()
    if attack.name == "mad":  # MAD maximizes |w·δ|: its optimum is ε Σ|w|σ, whatever s
        np.testing.assert_allclose(((adv - obs).double() @ torch.as_tensor(w)).abs(), 0.5 * np.sum(np.abs(w) * std), rtol=1e-5)
        return
    best = (obs.double() @ torch.as_tensor(w)).abs() + 0.5 * np.sum(np.abs(w) * std)
    if attack.name == "critic":
        np.testing.assert_allclose(reached, best, rtol=1e-5)
    else:
        assert torch.all(reached <= best + 1e-5) and torch.mean(best - reached) > 0.1  # noise is weaker


@pytest.mark.slow
def test_every_suite_attack_stays_in_the_victims_ball_on_real_rollouts():
    from agents.checkpoint import load_policy
    from envs import UAVDeconflictionVectorEnv

    victim = load_policy(ROOT / "policies" / "ddpg")
    nominal = victim
    from agents.targeted_pgd import Target

    for kind in ("random", "mad", "critic", "momentum", "targeted", "transfer"):
        ctx = ThreatContext(victim, nominal=nominal, learned=Target(3, (2, 1, 3)) if kind == "targeted" else None)
        env = Threat.parse(f"{kind}:1").wrapper(ctx, seed=0)(UAVDeconflictionVectorEnv(8, num_obstacles=2))
        obs, info = env.reset(seed=0)
        sigma = (nominal if kind == "transfer" else victim).normalizer.std.numpy()
        for _ in range(5):
            dev = np.abs(obs - info["clean_obs"])
            assert np.all(dev <= sigma * (1 + 1e-5) + 1e-5 * np.abs(info["clean_obs"]))
            obs, *_, info = env.step(np.zeros((8, 3)))


def test_threat_specs_round_trip_and_bad_ones_are_refused():
    for kind in kinds():
        t = Threat.parse(f"{kind}:0.75" if kind_named(kind).takes_budget else kind)
        assert Threat.parse(t.spec()) == t
    for bad in ("laser:1", "critic", "critic:x", "critic:-1", "dynamic:2", "fixed:1e9"):
        with pytest.raises(ValueError):
            Threat.parse(bad)


@pytest.mark.slow
def test_certify_attack_end_to_end_names_the_strongest(tmp_path):
    out = tmp_path / "att"
    r = subprocess.run([sys.executable, "-m", "certify", "attack", "--policy", str(ROOT / "policies" / "ddpg"),
                        "--budget", "0.5,1", "--threats", "random,critic,fixed", "--episodes", "3", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, cwd=tmp_path, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "attacks.json").read_text())
    for entry in doc["budgets"].values():
        rows = entry["threats"]
        assert entry["strongest_at_budget"] == min(rows, key=lambda x: x["return_mean"])["spec"]
        assert entry["strongest_selection_return_mean"] <= min(x["return_mean"] for x in rows)
        assert {x["kind"] for x in rows} == {"random", "critic", "fixed"}
    sel = [doc["budgets"][b]["strongest_selection_return_mean"] for b in ("0.5", "1")]
    assert sel[1] <= sel[0]  # monotone
    # the strongest is flown again on seeds no threat was selected on: that is the number reported
    assert doc["fresh_seeds"] == [8_000_009, 8_000_011] and doc["seed"] == 0
    for entry in doc["budgets"].values():
        assert entry["strongest_return_mean"] != entry["strongest_selection_return_mean"]
        assert entry["strongest_return_sem"] > 0
    assert (out / doc["figures"]["return_vs_budget"]).read_bytes()[:4] == b"\x89PNG"


def test_sarsa_attack_on_a_linear_victim_reaches_the_worst_case_of_its_learned_q():
    """With Q known to the attack (here the analytic Q(s, a) = -a², standing in for the learned
    one), SarsaPGD is the critic attack: it reaches |w·s| + ε Σ|w|σ and stays in the ball."""
    from agents.robust_sarsa import SarsaPGD

    rng = np.random.default_rng(3)
    w, std = rng.normal(size=5), rng.uniform(0.5, 2.0, size=5)
    victim = _linear_victim(w, std)
    obs = torch.as_tensor(rng.normal(size=(32, 5)) * 3, dtype=torch.float32)
    radius = 0.5 * torch.as_tensor(std, dtype=torch.float32)[None]
    adv = SarsaPGD(0.5, victim.critic).perturb(obs, victim, radius, torch.Generator().manual_seed(2))
    assert torch.all((adv - obs).abs() <= radius * (1 + 1e-6))
    best = (obs.double() @ torch.as_tensor(w)).abs() + 0.5 * np.sum(np.abs(w) * std)
    np.testing.assert_allclose((adv.double() @ torch.as_tensor(w)).abs(), best, rtol=1e-5)


TINY = dict(envs=8, rollout_steps=30, updates=40, batch=32)


def test_a_learned_adversary_is_reused_only_for_the_same_policy_weights_budget_and_config(tmp_path):
    from agents import robust_sarsa as rs
    from agents.checkpoint import load_policy

    cfg = rs.RobustSarsaConfig(**TINY)
    ddpg, curad = ROOT / "policies" / "ddpg", ROOT / "policies" / "curad"
    first = rs.cached(ddpg, 1.0, tmp_path, cfg)
    stamp = first.with_suffix(".safetensors").stat().st_mtime_ns
    assert rs.cached(ddpg, 1.0, tmp_path, cfg) == first  # reused: not trained again
    assert first.with_suffix(".safetensors").stat().st_mtime_ns == stamp
    others = {rs.cached(ddpg, 0.5, tmp_path, cfg), rs.cached(curad, 1.0, tmp_path, cfg),
              rs.cached(ddpg, 1.0, tmp_path, rs.RobustSarsaConfig(**{**TINY, "seed": 1}))}  # fmt: skip
    assert first not in others and len(others) == 3
    victim = load_policy(ddpg)
    q = rs.load(first, victim)
    assert q(torch.zeros(2, victim.actor.obs_dim), torch.zeros(2, 3)).shape == (2,)
    with pytest.raises(ValueError, match="not a robust-sarsa model of this victim"):
        rs.load(first, load_policy(curad))  # trained on other weights
    doc = json.loads(first.read_text())
    doc["weights_sha256"] = "0" * 64
    first.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="do not match"):
        rs.load(first, victim)


def test_training_a_learned_adversary_leaves_the_global_rng_alone(tmp_path):
    from agents import robust_sarsa as rs

    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    rs.cached(ROOT / "policies" / "ddpg", 1.0, tmp_path, rs.RobustSarsaConfig(**TINY))
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.slow
def test_learned_attacks_stay_in_the_ball_on_real_rollouts_and_are_cached_per_weights(tmp_path):
    from agents import learned_adversary as la
    from agents import robust_sarsa as rs
    from agents.checkpoint import load_policy
    from envs import UAVDeconflictionVectorEnv

    ddpg = ROOT / "policies" / "ddpg"
    victim = load_policy(ddpg)
    tiny_adv = la.AdversaryConfig(envs=8, steps=40, warmup=10, batch=32, buffer=1000)
    side_a = la.cached(ddpg, 1.0, tmp_path, tiny_adv)
    stamp = side_a.with_suffix(".safetensors").stat().st_mtime_ns
    assert la.cached(ddpg, 1.0, tmp_path, tiny_adv) == side_a
    assert side_a.with_suffix(".safetensors").stat().st_mtime_ns == stamp  # reused, not retrained
    assert la.cached(ddpg, 2.0, tmp_path, tiny_adv) != side_a
    with pytest.raises(ValueError, match="not a learned adversary of this victim"):
        la.load(side_a, load_policy(ROOT / "policies" / "curad"))
    models = {"adversary": la.load(side_a, victim),
              "sarsa": rs.load(rs.cached(ddpg, 1.0, tmp_path, rs.RobustSarsaConfig(**TINY)), victim)}  # fmt: skip
    sigma = victim.normalizer.std.numpy()
    for kind, model in models.items():
        env = Threat.parse(f"{kind}:1").wrapper(ThreatContext(victim, learned=model), seed=0)(UAVDeconflictionVectorEnv(8, num_obstacles=2))
        obs, info = env.reset(seed=0)
        for _ in range(5):
            assert np.all(np.abs(obs - info["clean_obs"]) <= sigma * (1 + 1e-5) + 1e-5 * np.abs(info["clean_obs"]))
            obs, *_, info = env.step(np.zeros((8, 3)))
    with pytest.raises(ValueError, match="learned model"):
        Threat.parse("adversary:1").wrapper(ThreatContext(victim), seed=0)


@pytest.mark.slow
def test_the_learned_spoofer_is_cached_per_weights_budget_and_density_and_keeps_the_dynamic_caps(tmp_path):
    from agents import learned_spoofer as lsp
    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from envs import UAVDeconflictionVectorEnv

    ddpg = ROOT / "policies" / "ddpg"
    victim = load_policy(ddpg)
    tiny = lsp.SpooferConfig(density=2, envs=8, steps=60, warmup=10, batch=32, buffer=2000)
    torch.manual_seed(7)
    expected = torch.rand(2)
    torch.manual_seed(7)
    side = lsp.cached(ddpg, 0.8, tmp_path, tiny)
    assert torch.equal(torch.rand(2), expected)  # training left the global RNG alone
    stamp = side.with_suffix(".safetensors").stat().st_mtime_ns
    assert lsp.cached(ddpg, 0.8, tmp_path, tiny) == side
    assert side.with_suffix(".safetensors").stat().st_mtime_ns == stamp  # reused, not retrained
    others = {lsp.cached(ddpg, 0.4, tmp_path, tiny),
              lsp.cached(ddpg, 0.8, tmp_path, lsp.SpooferConfig(**{**tiny.__dict__, "density": 3}))}  # fmt: skip
    assert side not in others and len(others) == 2
    with pytest.raises(ValueError, match="not a learned spoofer of this victim"):
        lsp.load(side, load_policy(ROOT / "policies" / "curad"))
    spoofer = lsp.load(side, victim)
    env = Threat.parse("spoofer:0.8").wrapper(ThreatContext(victim, learned=spoofer))(UAVDeconflictionVectorEnv(8, num_obstacles=2))
    policy = NumpyPolicy(victim.actor)
    obs, info = env.reset(seed=0)
    b_prev, r_prev = info["attack_bias"].copy(), np.zeros((8, 3))
    for _ in range(120):
        obs, *_, info = env.step(policy(obs))
        b, start = info["attack_bias"], info["episode_start"]
        rate = np.where(start[:, None], 0.0, (b - b_prev) / 0.1)
        assert np.all(np.linalg.norm(b, axis=1) <= 0.8 * (1 + 1e-12))
        applied = info["perceived_position"] - info["true_position"]  # receiver noise excluded: the bias alone
        assert np.all(np.linalg.norm(applied, axis=1) <= 0.8 * (1 + 1e-12))
        np.testing.assert_allclose(applied, b, atol=1e-12)
        assert np.all(np.linalg.norm(rate, axis=1) <= 1.2 + 1e-9)
        assert np.all(np.linalg.norm((rate - r_prev)[~start], axis=1) <= 0.085 + 1e-9)
        b_prev, r_prev = b.copy(), rate
    with pytest.raises(ValueError, match="learned model"):
        Threat.parse("spoofer:1").wrapper(ThreatContext(victim))
    assert Threat.parse("spoofer:0").wrapper(ThreatContext(victim)) is not None  # norm cap 0: no attack, no model
