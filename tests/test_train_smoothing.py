"""Training with the GNSS smoothing noise in the loop (TrainConfig.smoothing_sigma, `certify train
--smoothing-sigma`): the noise is in the collected data, the saved policy's env is the plain one,
the summary holds the smoothed and faithful evaluations, an older run resumes, curad refuses it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents.checkpoint import CheckpointError, load_policy
from agents.trainer import Trainer, config_from_args

ROOT = Path(__file__).resolve().parents[1]


def _tiny(sigma: float):
    acfg, tcfg = config_from_args("ddpg", "smoke", 0, None, None)
    tcfg.total_steps, tcfg.learning_starts, tcfg.eval_episodes, tcfg.checkpoint_every = 320, 160, 4, 10_000
    tcfg.smoothing_sigma = sigma
    return acfg, tcfg


def test_the_noise_is_in_the_collected_observations_and_not_in_the_saved_env(tmp_path):
    acfg, tcfg = _tiny(0.5)
    noisy = Trainer("ddpg", acfg, tcfg, tmp_path / "noisy")
    summary = noisy.train(progress=False)
    plain = Trainer("ddpg", *_tiny(0.0), tmp_path / "plain")
    plain.train(progress=False)
    n = 160  # the random-action phase: the same actions in both runs, so the goal offsets differ by the noise only
    d = noisy.buffer.arrays()["obs"][:n, :3] - plain.buffer.arrays()["obs"][:n, :3]
    assert 0.3 < d.std() < 0.8  # N(0, 0.5²) per coordinate (the goal offset is goal - perceived)
    doc = json.loads((tmp_path / "noisy" / "train_summary.json").read_text())
    assert doc["eval"] == summary and {"smoothed_eval", "faithful_eval"} <= set(doc)
    assert doc["meta"]["train_config"]["smoothing_sigma"] == 0.5
    assert not (tmp_path / "plain" / "train_summary.json").read_text().count("smoothed_eval")
    bundle = load_policy(tmp_path / "noisy")
    assert bundle.env_config.receiver_sigma == 0 and not bundle.env_config.spoof_planner


def test_a_run_saved_before_the_option_existed_resumes(tmp_path, monkeypatch):
    import agents.trainer as T

    acfg, tcfg = _tiny(0.0)
    first = Trainer("ddpg", acfg, tcfg, tmp_path)
    real = T.asdict
    with monkeypatch.context() as m:  # the state as an older toolkit wrote it: no smoothing_sigma
        m.setattr(T, "asdict", lambda c: {k: v for k, v in real(c).items() if k != "smoothing_sigma"})
        first.save()
    again = Trainer("ddpg", acfg, tcfg, tmp_path)
    again.restore()
    _, other = _tiny(0.5)
    with pytest.raises(CheckpointError, match="smoothing_sigma"):
        Trainer("ddpg", acfg, other, tmp_path).restore()


def test_curad_refuses_the_smoothing_option_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "train", "curad", "--smoothing-sigma", "1", "--out",
                        str(tmp_path / "x")], capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode != 0 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "--smoothing-sigma" in r.stderr and not (tmp_path / "x").exists()
