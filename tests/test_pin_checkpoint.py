"""Pins of checkpoint loading (agents/checkpoint.py): a tiny policy saved and reloaded exactly, then
every way a file can lie refused with the project's own message: the weights' dtype, an extra or
a missing tensor, a shape, a NaN, a hash or a size, the sidecar's format, version, dimensions,
modules and normalizer; a training state naming a tensors file outside its folder, its digest's
types, a NaN, a missing tensor; the state tree's round trip. Fast (no training)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from checkpoint_helpers import resave, state_tree, tensors_of

from agents import checkpoint as ck
from agents.networks import Actor, Normalizer
from envs import EnvConfig


def test_a_saved_policy_loads_back_exactly(saved):
    path, mods = saved
    b = ck.load_policy(path)
    assert b.meta["algorithm"] == "ddpg" and b.meta["seed"] == 3 and b.meta["hidden"] == [8, 6]
    for name, m in mods.items():
        for k, v in m.state_dict().items():
            assert torch.equal(b.modules[name].state_dict()[k], v), (name, k)
    assert b.normalizer.frozen and torch.equal(b.normalizer.std, mods["actor"].normalizer.std)
    assert ck.load_policy(path.with_suffix(".json")).meta == b.meta  # by its sidecar's name too
    assert [p.name for p in ck.checkpoint_files(path)] == ["p.safetensors", "p.json"]
    d = path.parent / "dir"
    d.mkdir()
    assert [p.name for p in ck.checkpoint_files(d)] == ["policy.safetensors", "policy.json"]


@pytest.mark.parametrize("change, message", [
    (lambda t: {k: v.double() for k, v in t.items()}, "torch.float64, expected"),
    (lambda t: {**t, "actor.extra": torch.zeros(2)}, "extra \\['actor.extra'\\]"),
    (lambda t: {k: v for k, v in t.items() if k != "critic.body.0.bias"}, "missing \\['critic.body.0.bias'\\]"),
    (lambda t: {**t, "actor.body.0.weight": torch.zeros(8, 3)}, "has shape \\(8, 3\\)"),
    (lambda t: {**t, "actor.body.0.weight": torch.zeros(8, 12)}, "has shape \\(8, 12\\)"),  # larger, not only smaller
    (lambda t: {**t, "actor.body.0.bias": torch.full((8,), float("nan"))}, "NaN or inf"),
    (lambda t: {**t, "critic.body.2.weight": torch.full_like(t["critic.body.2.weight"], float("inf"))}, "NaN or inf"),
])  # fmt: skip
def test_weights_that_are_not_the_declared_networks_are_refused(saved, change, message):
    path, _ = saved
    resave(path, change(tensors_of(path)))
    with pytest.raises(ck.CheckpointError, match=message):
        ck.load_policy(path)


def test_a_flipped_bit_or_a_pair_from_two_saves_is_refused(saved):
    path, _ = saved
    w = path.with_suffix(".safetensors")
    good = w.read_bytes()
    w.write_bytes(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(ck.CheckpointError, match="does not match the SHA-256 and size"):
        ck.load_policy(path)
    w.write_bytes(good)
    resave(path, weights_size=len(good) + 1)
    with pytest.raises(ck.CheckpointError, match="does not match the SHA-256 and size"):
        ck.load_policy(path)


@pytest.mark.parametrize("field, value, message", [
    ("format", "other/policy", "is not a certify-rl/policy sidecar"),
    ("version", 1, "unsupported checkpoint version"),
    ("obs_dim", 8, "normalizer.mean must be a list of 8"),
    ("act_dim", 2, "act=2"),
    ("hidden", [8, 7], "has shape"),
    ("modules", ["critic"], "actor"),
    ("modules", ["actor", "oracle"], "actor"),
])  # fmt: skip
def test_a_sidecar_that_lies_about_the_networks_is_refused(saved, field, value, message):
    path, _ = saved
    resave(path, **{field: value})
    with pytest.raises(ck.CheckpointError, match=message):
        ck.load_policy(path)


@pytest.mark.parametrize("norm, message", [
    ({"std": [1.0] * 8}, "normalizer"),
    ({"std": [0.0] * 9}, "normalizer"),
    ({"std": [-1.0] * 9}, "normalizer"),
    ({"mean": [1e39] * 9}, "normalizer"),
    ({"std": [1e-46] * 9}, "normalizer statistics must be finite with std > 0"),  # > 0 in JSON, 0 in float32
    ({"std": [1e39] * 9}, "normalizer statistics must be finite with std > 0"),  # finite in JSON, inf in float32
])  # fmt: skip
def test_a_normalizer_that_cannot_be_used_is_refused(saved, norm, message):
    path, _ = saved
    meta = json.loads(path.with_suffix(".json").read_text())
    resave(path, normalizer={**meta["normalizer"], **norm})
    with pytest.raises(ck.CheckpointError, match=message):
        ck.load_policy(path)


def test_no_checkpoint_and_a_sidecar_that_is_not_json_are_one_line_errors(tmp_path, saved):
    with pytest.raises(ck.CheckpointError, match="no checkpoint at"):
        ck.load_policy(tmp_path / "absent")
    path, _ = saved
    path.with_suffix(".json").write_text("[1, 2]")
    with pytest.raises(ck.CheckpointError, match="not a JSON object"):
        ck.load_policy(path)
    path.with_suffix(".json").write_text("{nope")
    with pytest.raises(ck.CheckpointError, match="not valid JSON"):
        ck.load_policy(path)
    path.with_suffix(".json").write_bytes(b"\xff\xfe")
    with pytest.raises(ck.CheckpointError, match="not UTF-8"):
        ck.load_policy(path)


def test_a_training_state_round_trips(tmp_path):
    ck.save_train_state(tmp_path, state_tree())
    got = ck.load_train_state(tmp_path)
    assert got["step"] == 7 and got["ratio"] == math.inf and math.isnan(got["nan"]) and got["pair"] == [1, 2.5]
    assert got["flag"] is True and got["none"] is None and got["np"] == 1.5
    assert isinstance(got["arr"], np.ndarray) and np.array_equal(got["arr"], np.arange(6).reshape(2, 3))
    assert isinstance(got["t"], torch.Tensor) and torch.equal(got["t"], torch.ones(2, 2))
    assert 0 in ck.optimizer_state(got["opt"])["state"]  # the JSON's string keys back to ints
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == 2 and files[1] == "train_state.json" and ck.STATE_TENSORS.match(files[0])
    ck.save_train_state(tmp_path, {"step": 8, "t": torch.zeros(1)})
    assert len(list(tmp_path.iterdir())) == 2  # the previous tensors file is gone, the new one named


@pytest.mark.parametrize("edit, message", [
    (lambda d: {**d, "tensors_file": "../train_state.0123456789abcdef.safetensors"}, "tensors_file must name"),
    (lambda d: {**d, "tensors_file": "/etc/passwd"}, "tensors_file must name"),
    (lambda d: {**d, "tensors_file": 5}, "tensors_file must name"),
    (lambda d: {**d, "tensors_sha256": 5}, "tensors_sha256 / tensors_size missing"),
    (lambda d: {**d, "tensors_size": "12"}, "tensors_sha256 / tensors_size missing"),
    (lambda d: {**d, "version": 1}, "is not a certify-rl/train-state"),
    (lambda d: {**d, "tree": {"__tensor__": "s.nope"}}, "missing tensor"),
    (lambda d: {**d, "tree": {"__weird__": 1}}, "malformed"),
])  # fmt: skip
def test_a_training_state_that_lies_is_refused(tmp_path, edit, message):
    ck.save_train_state(tmp_path, state_tree())
    doc = json.loads((tmp_path / "train_state.json").read_text())
    (tmp_path / "train_state.json").write_text(json.dumps(edit(doc)))
    with pytest.raises(ck.CheckpointError, match=message):
        ck.load_train_state(tmp_path)


def test_a_training_state_tensor_with_nan_is_refused(tmp_path):
    ck.save_train_state(tmp_path, {"x": np.array([1.0, np.nan])})
    with pytest.raises(ck.CheckpointError, match="NaN or inf"):
        ck.load_train_state(tmp_path)


def test_an_unstorable_object_is_named():
    with pytest.raises(TypeError, match="cannot store object"):
        ck._flatten(object(), "s", {})
    with pytest.raises(ValueError, match="needs 'seed'"):
        ck.save_policy("/nonexistent/x", {"actor": Actor(9, 3, (4,))}, Normalizer(9), {"algorithm": "x"}, EnvConfig())


def test_every_spelling_of_a_checkpoint_names_the_same_two_files(saved):
    path, _ = saved
    want = [path.with_suffix(".safetensors"), path.with_suffix(".json")]
    for spelling in (path, path.with_suffix(".json"), path.with_suffix(".safetensors"), path.with_suffix(".pt")):
        assert ck.checkpoint_files(spelling) == want, spelling
    meta = ck.load_policy(path.with_suffix(".safetensors")).meta
    assert ck.load_policy(path).meta == meta == ck.load_policy(path.with_suffix(".json")).meta


def test_the_documented_size_limits_and_format(saved):
    from common.files import MiB

    assert (ck.MAX_SIDECAR, ck.MAX_WEIGHTS, ck.MAX_STATE) == (16 * MiB, 1024 * MiB, 4096 * MiB)
    assert (ck.FORMAT, ck.STATE_FORMAT, ck.VERSION) == ("certify-rl/policy", "certify-rl/train-state", 2)
    path, _ = saved
    text = path.with_suffix(".json").read_text()
    meta = json.loads(text)
    # the sidecar is written sorted, indented by two, one trailing newline: same save, same bytes
    assert text == json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n"


def test_a_sidecar_over_its_size_limit_is_refused(saved, monkeypatch):
    path, _ = saved
    size = path.with_suffix(".json").stat().st_size
    monkeypatch.setattr(ck, "MAX_SIDECAR", size)
    ck.load_policy(path)  # exactly at the limit: read
    monkeypatch.setattr(ck, "MAX_SIDECAR", size - 1)
    with pytest.raises(ck.CheckpointError, match="policy sidecar"):
        ck.load_policy(path)


def test_weights_that_hash_right_but_are_not_safetensors_are_refused_naming_the_parser(saved):
    path, _ = saved
    blob = b"\x08\x00\x00\x00\x00\x00\x00\x00{garbage"
    path.with_suffix(".safetensors").write_bytes(blob)
    resave(path, weights_sha256=ck.sha256(blob), weights_size=len(blob))
    with pytest.raises(ck.CheckpointError, match=r"p\.safetensors is not a valid safetensors file \(.+\)$"):
        ck.load_policy(path)


def test_a_width_one_layer_loads_and_dimensions_that_do_not_fit_the_env_are_refused(tmp_path):
    cfg = EnvConfig()
    norm = Normalizer(cfg.obs_dim)
    mods = {"actor": Actor(cfg.obs_dim, 3, (1, 6), norm)}
    ck.save_policy(tmp_path / "w1", mods, norm, {"algorithm": "ddpg", "seed": 0}, cfg)
    assert ck.load_policy(tmp_path / "w1").meta["hidden"] == [1, 6]
    side = json.loads((tmp_path / "w1.json").read_text())
    n = cfg.obs_dim + 1  # a sidecar consistent with itself, not with its env config
    side.update(obs_dim=n, normalizer={"mean": [0.0] * n, "std": [1.0] * n})
    (tmp_path / "w1.json").write_text(json.dumps(side))
    with pytest.raises(ck.CheckpointError, match=f"dimensions obs={n} act=3 hidden=\\[1, 6\\] do not fit"):
        ck.load_policy(tmp_path / "w1")


def test_a_training_state_of_another_format_is_refused(tmp_path):
    ck.save_train_state(tmp_path, state_tree())
    doc = json.loads((tmp_path / "train_state.json").read_text())
    for edit in ({"format": "certify-rl/policy"}, {"version": 3}, {"format": None}):
        (tmp_path / "train_state.json").write_text(json.dumps({**doc, **edit}))
        with pytest.raises(ck.CheckpointError, match="is not a certify-rl/train-state v2 file"):
            ck.load_train_state(tmp_path)
    (tmp_path / "train_state.json").write_text(json.dumps(doc))
    assert ck.load_train_state(tmp_path)["step"] == 7


def test_a_mismatch_names_at_most_three_missing_and_three_extra_tensors(saved):
    path, _ = saved
    t = tensors_of(path)
    critic = sorted(k for k in t if k.startswith("critic."))
    kept = {k: v for k, v in t.items() if not k.startswith("critic.")}
    kept.update({f"z.extra{i}": torch.zeros(1) for i in range(5)})
    resave(path, kept)
    with pytest.raises(ck.CheckpointError) as e:
        ck.load_policy(path)
    assert len(critic) > 3
    assert str(e.value).endswith(f"tensors do not match the architecture (missing {critic[:3]}, "
                                 f"extra {['z.extra0', 'z.extra1', 'z.extra2']})")  # fmt: skip

