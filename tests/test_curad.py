"""The curriculum trainer and the forgetting command on tiny budgets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents.checkpoint import load_policy
from agents.curad_config import CurAdConfig, stage_schedule

ROOT = Path(__file__).resolve().parents[1]


def certify(*args):
    return subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=ROOT)


def test_stage_schedule_follows_eps0_deps_epsmax():
    assert stage_schedule(CurAdConfig()) == [2.0, 2.25, 2.5, 2.75, 3.0, 3.25, 3.5, 3.75, 4.0]
    assert stage_schedule(CurAdConfig(eps0=2.0, deps=1.0, eps_max=5.0)) == [2.0, 3.0, 4.0, 5.0]
    with pytest.raises(ValueError):
        stage_schedule(CurAdConfig(deps=0.0))


@pytest.mark.slow  # 28 s: a whole (tiny) curriculum; the default run keeps the stage rules' unit tests
def test_a_tiny_curriculum_runs_and_logs_beta_per_stage(tmp_path):
    r = certify(
        "train", "curad", "--from", "policies/ar_alpha0.1", "--preset", "smoke", "--out", str(tmp_path), "--quiet"
    )
    assert r.returncode == 0, r.stderr
    log = json.loads((tmp_path / "stage_log.json").read_text())["stages"]
    assert [e["eps"] for e in log] == [2.0, 3.0]
    for e in log:
        assert e["beta"] >= 0 and e["w1_loss"] >= 0 and e["wall_s"] > 0
    final = load_policy(tmp_path)
    assert final.meta["algorithm"] == "curad" and final.meta["stage_eps"] == 3.0
    assert [s["eps"] for s in final.meta["stage_log"]] == [2.0, 3.0]
    assert load_policy(tmp_path / "stage_01.safetensors").meta["stage_eps"] == 2.0
    assert set(final.modules) == {"actor", "critic", "adversary"}


def test_curad_refuses_a_source_without_an_adversary(tmp_path):
    r = certify("train", "curad", "--from", "policies/ddpg", "--preset", "smoke", "--out", str(tmp_path), "--quiet")
    assert r.returncode == 2 and "action-robust" in r.stderr and r.stderr.count("\n") == 1


@pytest.mark.slow  # about 12 CPU-s: the command end to end (the fast suite keeps its 400 CPU-s budget)
def test_forgetting_command(tmp_path):
    r = certify("forgetting", "--policy", "policies/ar_alpha0.1", "--eps", "0,2", "--episodes", "6", "--repeats", "2",
                "--out", str(tmp_path))  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "forgetting.json").read_text())["rows"]
    assert [row["eps"] for row in rows] == [0.0, 2.0]
    assert rows[1]["mean"] > rows[0]["mean"]  # PGD moves the TD law away from the nominal's
    assert (tmp_path / "forgetting.png").read_bytes()[:4] == b"\x89PNG"
    bad = certify("forgetting", "--policy", "policies/ar_alpha0.1", "--eps", "5:1:1")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


@pytest.mark.slow
@pytest.mark.parametrize("data_flow", ["online", "offline"])
def test_a_curriculum_interrupted_after_a_stage_resumes_to_the_same_policy(tmp_path, monkeypatch, data_flow):
    """Stage-granular --resume: a run stopped right after stage 1's checkpoint, resumed, ends with
    the same bytes as the uninterrupted run; a resume with another config is refused."""
    import dataclasses

    from agents.checkpoint import CheckpointError
    from agents.curad import CurAd, CurAdConfig

    src, att = load_policy(ROOT / "policies" / "ar_alpha0.1"), load_policy(ROOT / "policies" / "ddpg")
    cfg = dataclasses.replace(CurAdConfig(), eps0=2.0, deps=1.0, eps_max=4.0, updates_per_stage=6, steps_per_stage=64,
                              num_envs=4, batch_size=32, data_flow=data_flow, update_every=16, learning_starts=16,
                              explore_episodes=2, buffer_size=1_000, eval_episodes=2)  # fmt: skip
    CurAd(src, att, cfg, tmp_path / "whole").run(progress=False)

    calls = {"n": 0}
    original = CurAd._checkpoint

    def stop_after_first(self, td):
        original(self, td)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt  # killed right after stage 1 was saved

    monkeypatch.setattr(CurAd, "_checkpoint", stop_after_first)
    with pytest.raises(KeyboardInterrupt):
        CurAd(src, att, cfg, tmp_path / "cut").run(progress=False)
    monkeypatch.setattr(CurAd, "_checkpoint", original)
    collected = []
    name = f"_{data_flow}_stage"
    stage = getattr(CurAd, name)
    monkeypatch.setattr(CurAd, name, lambda self, k, eps, *a: collected.append(eps) or stage(self, k, eps, *a))
    log = CurAd(src, att, cfg, tmp_path / "cut").run(progress=False, resume=True)
    assert collected == [3.0, 4.0]  # stage 1 was not run again
    assert [e["stage"] for e in log] == [1, 2, 3]
    for name in ("policy.safetensors", "stage_03.safetensors"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes()
    def strip(entries):
        return [{k: v for k, v in e.items() if k != "wall_s"} for e in entries]

    whole = json.loads((tmp_path / "whole" / "stage_log.json").read_text())["stages"]
    assert strip(log) == strip(whole)
    again = CurAd(src, att, cfg, tmp_path / "whole").run(progress=False, resume=True)  # finished: nothing to do
    assert again == whole and collected == [3.0, 4.0]
    with pytest.raises(CheckpointError, match="another config"):
        CurAd(src, att, dataclasses.replace(cfg, updates_per_stage=7), tmp_path / "cut").run(progress=False, resume=True)
