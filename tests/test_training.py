"""Training runs end to end: smoke presets learn, a killed run resumes, shipped policies fly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy
from envs import EnvConfig
from envs.rollout import run_episodes

ROOT = Path(__file__).resolve().parents[1]


def certify(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=ROOT, **kw)


def random_policy_return(episodes: int, seed: int) -> float:
    rng = np.random.default_rng(123)
    m = run_episodes(lambda obs: rng.uniform(-1, 1, (len(obs), 3)), EnvConfig(), episodes, seed=seed)
    return float(m.reward.mean())


@pytest.mark.slow
@pytest.mark.parametrize(
    "args", [["ddpg"], ["ar", "--alpha", "0.1"], ["ar", "--variant", "pr"], ["ar", "--variant", "mne"]]
)
def test_smoke_preset_learns_better_than_the_random_policy(tmp_path, args):
    r = certify("train", *args, "--preset", "smoke", "--out", str(tmp_path), "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "train_summary.json").read_text())
    # the trainer evaluates on seeds 10_000 + seed, the same episodes as here
    assert summary["eval"]["reward"]["mean"] > random_policy_return(summary["eval"]["episodes"], 10_000)
    assert (tmp_path / "policy.safetensors").exists() and (tmp_path / "policy.json").exists()
    meta = json.loads((tmp_path / "policy.json").read_text())
    assert meta["command"].startswith("certify train") and meta["seed"] == 0


@pytest.mark.slow
def test_same_seed_gives_the_same_policy(tmp_path):
    for d in ("a", "b"):
        assert certify("train", "ddpg", "--preset", "smoke", "--out", str(tmp_path / d), "--quiet").returncode == 0
    a = (tmp_path / "a" / "policy.safetensors").read_bytes()
    b = (tmp_path / "b" / "policy.safetensors").read_bytes()
    assert a == b


@pytest.mark.slow
def test_a_killed_run_resumes_and_finishes(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "certify", "train", "ddpg", "--preset", "smoke", "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.time() + 120
    while not (out / "train_state.json").exists():
        assert time.time() < deadline and proc.poll() is None, "no checkpoint before the run ended"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "train_summary.json").exists()
    refused = certify("train", "ddpg", "--preset", "smoke", "--out", str(out), "--quiet")
    assert refused.returncode == 2 and "--resume" in refused.stderr
    r = certify("train", "ddpg", "--preset", "smoke", "--out", str(out), "--quiet", "--resume")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["steps"] >= 6000
    load_policy(out)


def test_bad_training_arguments_get_one_line_errors(tmp_path):
    for args in (["train", "ddpg", "--alpha", "0.2", "--out", str(tmp_path)],
                 ["train", "ar", "--alpha", "1.5", "--preset", "smoke", "--out", str(tmp_path)],
                 ["train", "sac", "--out", str(tmp_path)]):  # fmt: skip
        r = certify(*args)
        assert r.returncode == 2 and r.stderr.startswith("certify: error:") and r.stderr.count("\n") == 1, r.stderr


SHIPPED = sorted((ROOT / "policies").glob("*/policy.safetensors"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.parent.name for p in SHIPPED])
def test_shipped_policies_load_and_reach_the_goal(path):
    bundle = load_policy(path)
    assert bundle.meta["command"].startswith("certify train")
    m = run_episodes(NumpyPolicy(bundle.actor), bundle.env_config, 50, seed=2024)
    assert m.success.mean() >= 0.95


def test_the_two_shipped_policies_are_there():
    names = {p.parent.name for p in SHIPPED}
    assert {"ddpg", "ar_alpha0.1", "curad"} <= names


@pytest.mark.slow
def test_evaluate_writes_csv_and_summary(tmp_path):
    policy = ROOT / "policies" / "ddpg"
    r = certify("evaluate", "--policy", str(policy), "--attack", "fixed", "--bias", "0.5", "--densities", "1,2",
                "--episodes", "6", "--out", str(tmp_path), "--jobs", "2")  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "episodes.csv").read_text().splitlines()
    assert len(lines) == 1 + 12 and lines[0].startswith("density,episode,reward,success")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["densities"]) == {"1", "2"} and s["attack"] == "fixed" and s["bias"] == 0.5
    for bad in (["--attack", "laser"], ["--episodes", "0"], ["--densities", "0,3"]):
        r = certify("evaluate", "--policy", str(policy), "--out", str(tmp_path / "x"), *bad)
        assert r.returncode == 2 and r.stderr.count("\n") == 1


@pytest.mark.slow
def test_resume_on_a_finished_run_does_not_train_or_evaluate_again(tmp_path, monkeypatch):
    from agents.trainer import Trainer, config_from_args

    acfg, tcfg = config_from_args("ddpg", "smoke", 0, None, None)
    tcfg.total_steps, tcfg.learning_starts, tcfg.eval_episodes = 1_200, 400, 4
    first = Trainer("ddpg", acfg, tcfg, tmp_path).train(progress=False)
    stamp = (tmp_path / "train_summary.json").stat().st_mtime_ns

    def no(*a, **k):
        raise AssertionError("a finished run was evaluated again")

    monkeypatch.setattr(Trainer, "evaluate", no)
    again = Trainer("ddpg", acfg, tcfg, tmp_path).train(resume=True, progress=False)
    assert again == first and (tmp_path / "train_summary.json").stat().st_mtime_ns == stamp


@pytest.mark.parametrize("algorithm", ["sa", "meta"])
def test_a_resumed_run_continues_its_learners_schedule_where_it_stopped(tmp_path, algorithm):
    """SA-DDPG's κ and the meta-adversarial tasks' ε follow the update count: a restored run
    must continue it, not restart the warm-up."""
    from agents.trainer import Trainer, config_from_args

    acfg, tcfg = config_from_args(algorithm, "smoke", 0, None, None)
    first = Trainer(algorithm, acfg, tcfg, tmp_path)
    first.updates = first.learner.n_updates = 2_345  # as a run interrupted mid-warm-up leaves them
    first.save()
    again = Trainer(algorithm, acfg, tcfg, tmp_path)
    assert again.learner.n_updates == 0
    again.restore()
    assert again.updates == again.learner.n_updates == 2_345


@pytest.mark.slow
def test_curad_refuses_to_write_over_a_shipped_policy(tmp_path):
    import shutil

    dst = tmp_path / "curad"
    shutil.copytree(ROOT / "policies" / "curad", dst)
    r = certify("train", "curad", "--from", "policies/ar_alpha0.1", "--preset", "smoke", "--out", str(dst), "--quiet")
    assert r.returncode == 2 and "not a certify training run" in r.stderr
    r = certify("train", "curad", "--from", str(dst), "--preset", "smoke", "--out", str(dst), "--quiet")
    assert r.returncode == 2 and "folder of input" in r.stderr


@pytest.mark.slow
def test_building_and_training_a_policy_or_a_curriculum_leaves_the_callers_global_rng_alone(tmp_path):
    """The networks' initialisation and training draw from a private, seeded copy of torch's
    global stream: the caller's stream is where it was, and the policy is the same whatever it
    was (the CLI's byte-identical runs depend on the latter)."""
    import dataclasses

    import torch

    from agents.checkpoint import load_policy as load
    from agents.curad import CurAd, CurAdConfig
    from agents.trainer import Trainer, config_from_args

    acfg, tcfg = config_from_args("ddpg", "smoke", 0, None, None)
    tcfg = dataclasses.replace(tcfg, total_steps=800, learning_starts=200, eval_episodes=2)
    blobs = []
    for i, outer in enumerate((1, 2)):
        torch.manual_seed(outer)
        expected = torch.rand(3)
        torch.manual_seed(outer)
        Trainer("ddpg", acfg, tcfg, tmp_path / f"t{i}").train(progress=False)
        assert torch.equal(torch.rand(3), expected)
        blobs.append((tmp_path / f"t{i}" / "policy.safetensors").read_bytes())
    assert blobs[0] == blobs[1]
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    cfg = dataclasses.replace(CurAdConfig(), eps0=2.0, eps_max=2.0, updates_per_stage=5, steps_per_stage=64, num_envs=4,
                              batch_size=32)
    CurAd(load(ROOT / "policies" / "ar_alpha0.1"), load(ROOT / "policies" / "ddpg"), cfg, tmp_path / "c").run(progress=False)
    assert torch.equal(torch.rand(3), expected)
