"""Checkpoints: round trip, and refusal of corrupted, truncated, wrong-shaped or pickled files."""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from agents.action_robust import ActionRobust, ARConfig
from agents.checkpoint import CheckpointError, load_policy, load_train_state, save_policy, save_train_state
from envs import EnvConfig


@pytest.fixture
def saved(tmp_path):
    learner = ActionRobust(9, 3, ARConfig(alpha=0.1), torch.Generator().manual_seed(0))
    learner.normalizer.update(np.random.default_rng(0).normal(2.0, 3.0, (500, 9)))
    path = save_policy(tmp_path / "p.safetensors", learner.policy_modules(), learner.normalizer,
                       {"algorithm": "ar", "alpha": 0.1, "variant": "nr", "seed": 0}, EnvConfig())  # fmt: skip
    return learner, path


def test_round_trip_gives_the_same_functions(saved):
    learner, path = saved
    bundle = load_policy(path)
    x = torch.randn(64, 9) * 5
    a = torch.rand(64, 3) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(bundle.actor(x), learner.actor(x), rtol=0, atol=0)
        torch.testing.assert_close(bundle.critic(x, a), learner.critic(x, a), rtol=0, atol=0)
        torch.testing.assert_close(bundle.modules["adversary"](x), learner.adversary(x), rtol=0, atol=0)
    assert bundle.meta["alpha"] == 0.1 and bundle.env_config == EnvConfig()
    assert bundle.normalizer.frozen
    # loading by folder-less sidecar path works too
    assert load_policy(path.with_suffix(".json")).meta["algorithm"] == "ar"


def rehash(path):
    """What an attacker who also edits the sidecar would do: record the new weights' hash, so the
    checks behind the hash (format, shapes, finiteness) are exercised."""
    import hashlib

    side = path.with_suffix(".json")
    meta = json.loads(side.read_text())
    blob = path.read_bytes()
    meta["weights_sha256"], meta["weights_size"] = hashlib.sha256(blob).hexdigest(), len(blob)
    side.write_text(json.dumps(meta))


def test_truncated_weights_are_refused(saved):
    _, path = saved
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_policy(path)
    rehash(path)
    with pytest.raises(CheckpointError, match="not a valid safetensors"):
        load_policy(path)


def test_a_flipped_bit_is_refused(saved):
    _, path = saved
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x01  # inside the last tensor: still a valid safetensors file
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_policy(path)


def test_weights_and_sidecar_from_two_saves_are_refused(tmp_path, saved):
    learner, path = saved
    with torch.no_grad():
        learner.actor.body[0].weight.add_(1.0)
    other = save_policy(tmp_path / "q.safetensors", learner.policy_modules(), learner.normalizer,
                        {"algorithm": "ar", "alpha": 0.1, "variant": "nr", "seed": 0}, EnvConfig())  # fmt: skip
    shutil.copy(other, path)  # new weights beside the old sidecar, as a kill between two renames leaves them
    with pytest.raises(CheckpointError, match="two different saves"):
        load_policy(path)


def test_corrupted_header_is_refused(saved):
    _, path = saved
    data = bytearray(path.read_bytes())
    data[8:20] = b"\xff" * 12
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError):
        load_policy(path)


def test_wrong_shaped_tensor_is_refused(saved):
    _, path = saved
    tensors = load_file(path)
    tensors["actor.body.0.weight"] = torch.zeros(128, 10)
    save_file(tensors, path)
    rehash(path)
    with pytest.raises(CheckpointError, match="shape"):
        load_policy(path)


def test_non_finite_weights_are_refused(saved):
    _, path = saved
    tensors = load_file(path)
    tensors["critic.body.2.bias"][0] = float("nan")
    save_file(tensors, path)
    rehash(path)
    with pytest.raises(CheckpointError, match="NaN"):
        load_policy(path)


def test_missing_tensor_and_bad_sidecar_are_refused(saved):
    _, path = saved
    side = path.with_suffix(".json")
    meta = json.loads(side.read_text())
    side.write_text(json.dumps({**meta, "hidden": [64, 64]}))
    with pytest.raises(CheckpointError, match="shape"):
        load_policy(path)
    side.write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_policy(path)
    side.write_text(json.dumps({**meta, "format": "something-else"}))
    with pytest.raises(CheckpointError, match="format"):
        load_policy(path)
    side.write_text(json.dumps({**meta, "env_config": {**meta["env_config"], "num_obstacles": 12}}))
    with pytest.raises(CheckpointError, match="num_obstacles"):
        load_policy(path)


def test_pickle_based_files_are_refused_and_never_unpickled(tmp_path, saved):
    _, path = saved
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    pkl = tmp_path / "evil.safetensors"
    pkl.write_bytes(pickle.dumps(Evil()))
    shutil.copy(path.with_suffix(".json"), pkl.with_suffix(".json"))
    with pytest.raises(CheckpointError):
        load_policy(pkl)
    rehash(pkl)
    with pytest.raises(CheckpointError, match="not a valid safetensors"):
        load_policy(pkl)
    torch_file = tmp_path / "model.pt"
    torch.save({"w": torch.zeros(3)}, torch_file)
    with pytest.raises(CheckpointError):
        load_policy(torch_file)
    assert not marker.exists()


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_policy(tmp_path / "nothing")


def test_train_state_round_trip(tmp_path):
    opt_net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(opt_net.parameters())
    opt_net(torch.randn(4, 3)).sum().backward()
    opt.step()
    state = {"opt": opt.state_dict(), "arr": np.arange(5.0), "n": 3, "rng": np.random.default_rng(1).bit_generator.state,
             "nested": [1, {"x": torch.ones(2)}], "inf": float("inf")}  # fmt: skip
    save_train_state(tmp_path, state)
    back = load_train_state(tmp_path)
    np.testing.assert_array_equal(back["arr"], np.arange(5.0))
    assert back["n"] == 3 and back["inf"] == float("inf")
    assert back["rng"] == state["rng"]
    opt2 = torch.optim.Adam(opt_net.parameters())
    opt2.load_state_dict(back["opt"])
    torch.testing.assert_close(opt2.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])


def test_cli_reports_a_bad_checkpoint_in_one_line(tmp_path):
    bad = tmp_path / "x.safetensors"
    bad.write_bytes(b"garbage")
    (tmp_path / "x.json").write_text("{}")
    r = subprocess.run([sys.executable, "-m", "certify", "evaluate", "--policy", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("certify: error:")
    assert "Traceback" not in r.stderr
