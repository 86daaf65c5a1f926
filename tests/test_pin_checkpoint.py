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
from safetensors.torch import save as st_save

from agents import checkpoint as ck
from agents.networks import Actor, Critic, Normalizer
from envs import EnvConfig


@pytest.fixture()
def saved(tmp_path):
    torch.manual_seed(0)
    cfg = EnvConfig()
    norm = Normalizer(cfg.obs_dim)
    norm.mean.copy_(torch.linspace(-1, 1, cfg.obs_dim))
    norm.std.copy_(torch.linspace(0.5, 2, cfg.obs_dim))
    mods = {"actor": Actor(cfg.obs_dim, 3, (8, 6), norm), "critic": Critic(cfg.obs_dim, 3, (8, 6), norm)}
    ck.save_policy(tmp_path / "p", mods, norm, {"algorithm": "ddpg", "seed": 3}, cfg)
    return tmp_path / "p", mods


def _resave(path, tensors=None, **meta_changes):
    """Rewrite the pair with other tensors and/or sidecar fields, the digest recomputed (a
    consistent pair that lies about its contents)."""
    weights, side = path.with_suffix(".safetensors"), path.with_suffix(".json")
    meta = json.loads(side.read_text())
    if tensors is not None:
        blob = st_save(tensors)
        weights.write_bytes(blob)
        meta["weights_sha256"], meta["weights_size"] = ck.sha256(blob), len(blob)
    meta.update(meta_changes)
    side.write_text(json.dumps(meta))


def _tensors(path):
    from safetensors.torch import load

    return dict(load(path.with_suffix(".safetensors").read_bytes()))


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
    _resave(path, change(_tensors(path)))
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
    _resave(path, weights_size=len(good) + 1)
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
    _resave(path, **{field: value})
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
    _resave(path, normalizer={**meta["normalizer"], **norm})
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


def _state():
    return {"step": 7, "ratio": float("inf"), "nan": float("nan"), "pair": (1, 2.5), "flag": True, "none": None,
            "np": np.float32(1.5), "arr": np.arange(6, dtype=np.float32).reshape(2, 3), "t": torch.ones(2, 2),
            "opt": {"state": {"0": {"m": torch.zeros(3)}}, "param_groups": [{"lr": 0.1}]}}  # fmt: skip


def test_a_training_state_round_trips(tmp_path):
    ck.save_train_state(tmp_path, _state())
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
    ck.save_train_state(tmp_path, _state())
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
    _resave(path, weights_sha256=ck.sha256(blob), weights_size=len(blob))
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
    ck.save_train_state(tmp_path, _state())
    doc = json.loads((tmp_path / "train_state.json").read_text())
    for edit in ({"format": "certify-rl/policy"}, {"version": 3}, {"format": None}):
        (tmp_path / "train_state.json").write_text(json.dumps({**doc, **edit}))
        with pytest.raises(ck.CheckpointError, match="is not a certify-rl/train-state v2 file"):
            ck.load_train_state(tmp_path)
    (tmp_path / "train_state.json").write_text(json.dumps(doc))
    assert ck.load_train_state(tmp_path)["step"] == 7


def test_a_mismatch_names_at_most_three_missing_and_three_extra_tensors(saved):
    path, _ = saved
    t = _tensors(path)
    critic = sorted(k for k in t if k.startswith("critic."))
    kept = {k: v for k, v in t.items() if not k.startswith("critic.")}
    kept.update({f"z.extra{i}": torch.zeros(1) for i in range(5)})
    _resave(path, kept)
    with pytest.raises(ck.CheckpointError) as e:
        ck.load_policy(path)
    assert len(critic) > 3
    assert str(e.value).endswith(f"tensors do not match the architecture (missing {critic[:3]}, "
                                 f"extra {['z.extra0', 'z.extra1', 'z.extra2']})")  # fmt: skip


def test_a_path_of_any_other_suffix_names_the_safetensors_pair():
    # suffixes on both sides of ".safetensors" in string order: the rule is "not .safetensors", not an order
    for name in ("p.txt", "p.zzz", "p.a", "p"):
        assert ck.checkpoint_files(f"/x/{name}") == [ck.Path("/x/p.safetensors"), ck.Path("/x/p.json")], name


@pytest.mark.parametrize("digest", ["0" * 64, "f" * 64])  # the true digest above and below the recorded one
def test_a_recorded_digest_other_than_the_files_is_refused_on_either_side(saved, digest):
    path, _ = saved
    _resave(path, weights_sha256=digest)
    with pytest.raises(ck.CheckpointError, match="does not match the SHA-256 and size"):
        ck.load_policy(path)


@pytest.mark.parametrize("field, value, message", [
    ("format", "a/policy", r"is not a certify-rl/policy sidecar \(format='a/policy'\)"),  # sorts before FORMAT
    ("format", "x" * 100, "format='" + "x" * 40 + "'\\)"),  # the echo is cut at 40 characters
    ("version", 3, "unsupported checkpoint version '3'"),  # a newer version, not only an older one
    ("version", "9" * 50, "unsupported checkpoint version '" + "9" * 20 + "' "),  # cut at 20
])  # fmt: skip
def test_a_sidecar_of_another_format_or_version_is_refused_echoing_a_bounded_part(saved, field, value, message):
    path, _ = saved
    _resave(path, **{field: value})
    with pytest.raises(ck.CheckpointError, match=message):
        ck.load_policy(path)


@pytest.mark.parametrize("obs, act", [(-1, 0), (0, 1), (0, -1)], ids=["obs-smaller", "act-larger", "act-smaller"])
def test_dimensions_off_the_env_either_way_are_refused_by_the_dimension_check(tmp_path, obs, act):
    cfg = EnvConfig()
    norm = Normalizer(cfg.obs_dim)
    ck.save_policy(tmp_path / "p", {"actor": Actor(cfg.obs_dim, 3, (4,), norm)}, norm, {"algorithm": "ddpg", "seed": 0}, cfg)
    side = json.loads((tmp_path / "p.json").read_text())
    n = cfg.obs_dim + obs
    side.update(obs_dim=n, act_dim=3 + act, normalizer={"mean": [0.0] * n, "std": [1.0] * n})
    (tmp_path / "p.json").write_text(json.dumps(side))
    with pytest.raises(ck.CheckpointError, match=f"dimensions obs={n} act={3 + act} hidden=\\[4\\] do not fit"):
        ck.load_policy(tmp_path / "p")


@pytest.mark.parametrize("env_config, message", [
    ({"no_such_field": 1}, "bad env_config: unknown EnvConfig field"),
    ({"goal": ["a", "b", "c"]}, r"missing or malformed field \(ValueError: could not convert"),
    ({"patterns": 5}, r"missing or malformed field \(TypeError: 'int' object is not iterable"),
    (None, r"missing or malformed field \(KeyError"),  # no env_config at all
], ids=["unknown-field", "value", "type", "absent"])  # fmt: skip
def test_an_env_config_that_cannot_be_built_is_named(saved, env_config, message):
    path, _ = saved
    side = json.loads(path.with_suffix(".json").read_text())
    if env_config is None:
        del side["env_config"]
    else:
        side["env_config"] = {**side["env_config"], **env_config}
    path.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(ck.CheckpointError, match=message):
        ck.load_policy(path)


def test_weights_without_their_sidecar_or_the_reverse_name_the_missing_file(saved):
    path, _ = saved
    w, s = path.with_suffix(".safetensors"), path.with_suffix(".json")
    blob = w.read_bytes()
    w.unlink()
    with pytest.raises(ck.CheckpointError) as e:
        ck.load_policy(path)
    assert "no checkpoint at" not in str(e.value) and "p.safetensors" in str(e.value)
    w.write_bytes(blob)
    s.unlink()
    with pytest.raises(ck.CheckpointError) as e:
        ck.load_policy(path)
    assert "no checkpoint at" not in str(e.value) and "p.json" in str(e.value)


def test_unreadable_weights_are_a_checkpoint_error(saved):
    path, _ = saved
    w = path.with_suffix(".safetensors")
    w.unlink()
    w.mkdir()  # a folder where the weights should be
    with pytest.raises(ck.CheckpointError, match="policy weights"):
        ck.load_policy(path)


def test_a_parse_error_names_the_parsers_first_line(saved):
    path, _ = saved
    blob = b"\xff" * 16
    path.with_suffix(".safetensors").write_bytes(blob)
    _resave(path, weights_sha256=ck.sha256(blob), weights_size=len(blob))
    with pytest.raises(ck.CheckpointError) as e:
        ck.load_policy(path)
    inner = str(e.value).split("is not a valid safetensors file (", 1)[1]
    assert inner != "SafetensorError)" and "rror" in inner  # the parser's own words, not only its type


def test_the_normalizers_running_statistics_load_with_their_count(saved):
    path, mods = saved
    side = json.loads(path.with_suffix(".json").read_text())
    n = len(side["normalizer"]["mean"])
    side["normalizer"].update(count=12.0, m=[0.5] * n, m2=[3.0] * n)
    path.with_suffix(".json").write_text(json.dumps(side))
    b = ck.load_policy(path)
    assert b.normalizer.count == 12.0 and b.normalizer.frozen
    assert torch.equal(b.normalizer.std, mods["actor"].normalizer.std)  # the sidecar's std, not recomputed


def test_nan_in_metadata_is_refused_at_save_not_written(tmp_path):
    cfg = EnvConfig()
    norm = Normalizer(cfg.obs_dim)
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        ck.save_policy(tmp_path / "p", {"actor": Actor(cfg.obs_dim, 3, (4,), norm)}, norm,
                       {"algorithm": "ddpg", "seed": 0, "stage_eps": float("nan")}, cfg)  # fmt: skip
    assert not (tmp_path / "p.json").exists()


def test_each_save_of_a_training_state_leaves_exactly_its_own_tensors_file(tmp_path):
    names = []
    for step in range(8):  # eight digests: some sort below the one before, some above
        ck.save_train_state(tmp_path, {"step": step, "t": torch.full((2,), float(step))})
        files = [p.name for p in ck.state_tensor_files(tmp_path)]
        assert len(files) == 1 and files[0] == json.loads((tmp_path / "train_state.json").read_text())["tensors_file"]
        names.append(files[0])
    pairs = list(zip(names, names[1:], strict=False))
    assert any(b < a for a, b in pairs) and any(b > a for a, b in pairs)
    assert ck.load_train_state(tmp_path)["step"] == 7


def test_optimizer_state_restores_integer_keys_in_nested_sgld_and_base():
    sd = {"state": {"0": {"m": 1}, "x": 2}, "sgld": {"state": {"1": {}}, "base": {"state": {"2": {}}}}}
    out = ck.optimizer_state(sd)
    assert set(out["state"]) == {0, "x"} and set(out["sgld"]["state"]) == {1} and set(out["sgld"]["base"]["state"]) == {2}
    assert ck.optimizer_state({"param_groups": []}) == {"param_groups": []}  # no state: nothing to convert


@pytest.mark.parametrize("name", ["train_state.zzz.safetensors", "train_state.safetensorz", "tz"])
def test_a_tensors_file_sorting_after_the_legacy_name_is_refused(tmp_path, name):
    ck.save_train_state(tmp_path, _state())
    doc = json.loads((tmp_path / "train_state.json").read_text())
    (tmp_path / "train_state.json").write_text(json.dumps({**doc, "tensors_file": name}))
    with pytest.raises(ck.CheckpointError, match="tensors_file must name"):
        ck.load_train_state(tmp_path)


def test_sidecar_and_state_depth_limits_are_exact(tmp_path, saved):
    from common.files import json_depth

    path, _ = saved
    side = json.loads(path.with_suffix(".json").read_text())
    nest = lambda k: json.loads("[" * k + "]" * k)  # noqa: E731
    for depth, ok in ((64, True), (65, False)):
        doc = {**side, "train_config": {"deep": nest(depth - 2)}}  # the sidecar object and its dict take 2
        assert json_depth(json.dumps(doc)) == depth
        path.with_suffix(".json").write_text(json.dumps(doc))
        if ok:
            ck.load_policy(path)
        else:
            with pytest.raises(ck.CheckpointError, match="nested more than 64 levels"):
                ck.load_policy(path)
    (tmp_path / "s").mkdir()
    ck.save_train_state(tmp_path / "s", {"step": 1})
    doc = json.loads((tmp_path / "s" / "train_state.json").read_text())
    for depth, ok in ((400, True), (401, False)):
        d = {**doc, "pad": nest(depth - 1)}
        assert json_depth(json.dumps(d)) == depth
        (tmp_path / "s" / "train_state.json").write_text(json.dumps(d))
        if ok:
            ck.load_train_state(tmp_path / "s")
        else:
            with pytest.raises(ck.CheckpointError, match="nested more than 400 levels"):
                ck.load_train_state(tmp_path / "s")
