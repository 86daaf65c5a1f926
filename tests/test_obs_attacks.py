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
from certify.threats import KINDS, Threat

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


def test_every_suite_attack_stays_in_the_victims_ball_on_real_rollouts():
    from agents.checkpoint import load_policy
    from envs import UAVDeconflictionVectorEnv

    victim = load_policy(ROOT / "policies" / "ddpg")
    nominal = victim
    for kind in ("random", "mad", "critic", "transfer"):
        env = Threat.parse(f"{kind}:1").wrapper(victim, nominal, seed=0)(UAVDeconflictionVectorEnv(8, num_obstacles=2))
        obs, info = env.reset(seed=0)
        sigma = (nominal if kind == "transfer" else victim).normalizer.std.numpy()
        for _ in range(5):
            dev = np.abs(obs - info["clean_obs"])
            assert np.all(dev <= sigma * (1 + 1e-5) + 1e-5 * np.abs(info["clean_obs"]))
            obs, *_, info = env.step(np.zeros((8, 3)))


def test_threat_specs_round_trip_and_bad_ones_are_refused():
    for kind in KINDS:
        t = Threat.parse(kind if kind in ("clean", "dynamic") else f"{kind}:0.75")
        assert Threat.parse(t.spec()) == t
    for bad in ("laser:1", "critic", "critic:x", "critic:-1", "dynamic:2", "fixed:1e9"):
        with pytest.raises(ValueError):
            Threat.parse(bad)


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
        assert entry["strongest_return_mean"] <= min(x["return_mean"] for x in rows)
        assert {x["kind"] for x in rows} == {"random", "critic", "fixed"}
    assert doc["budgets"]["1"]["strongest_return_mean"] <= doc["budgets"]["0.5"]["strongest_return_mean"]  # monotone
    assert (out / doc["figures"]["return_vs_budget"]).read_bytes()[:4] == b"\x89PNG"
