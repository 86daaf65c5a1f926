"""Pins of checkpoint loading at its edges (agents/checkpoint.py): digests on either side, bounded
echoes, dimensions either way, each env_config error by its type, a missing half of the pair, a
parse error's own words, metadata NaN, exactly one tensors file per save, exact depth limits."""

from __future__ import annotations

import json

import pytest
import torch
from checkpoint_helpers import resave, state_tree

from agents import checkpoint as ck
from agents.networks import Actor, Normalizer
from envs import EnvConfig


def test_a_path_of_any_other_suffix_names_the_safetensors_pair():
    # suffixes on both sides of ".safetensors" in string order: the rule is "not .safetensors", not an order
    for name in ("p.txt", "p.zzz", "p.a", "p"):
        assert ck.checkpoint_files(f"/x/{name}") == [ck.Path("/x/p.safetensors"), ck.Path("/x/p.json")], name


@pytest.mark.parametrize("digest", ["0" * 64, "f" * 64])  # the true digest above and below the recorded one
def test_a_recorded_digest_other_than_the_files_is_refused_on_either_side(saved, digest):
    path, _ = saved
    resave(path, weights_sha256=digest)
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
    resave(path, **{field: value})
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
    resave(path, weights_sha256=ck.sha256(blob), weights_size=len(blob))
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
    ck.save_train_state(tmp_path, state_tree())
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
