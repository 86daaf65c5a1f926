"""Hostile or broken checkpoint files: every field is checked by type and range before anything is
allocated, non-regular files are refused without blocking, and training states are checked field
by field before a resume changes anything."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from agents.checkpoint import CheckpointError, load_policy, load_train_state, save_train_state
from agents.trainer import Trainer, config_from_args
from common.run_dir import state_tensor_files

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def policy_copy(tmp_path):
    dst = tmp_path / "pol"
    shutil.copytree(ROOT / "policies" / "ddpg", dst)
    return dst


def _edit(folder: Path, **changes):
    side = folder / "policy.json"
    meta = json.loads(side.read_text())
    for k, v in changes.items():
        if v is _DROP:
            meta.pop(k)
        else:
            meta[k] = v
    side.write_text(json.dumps(meta))


_DROP = object()


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"hidden": [1_000_000_000, 128]}, "hidden[0]"),
        ({"hidden": "128"}, "hidden"),
        ({"hidden": [128] * 50}, "hidden"),
        ({"obs_dim": 9.7}, "obs_dim"),
        ({"obs_dim": True}, "obs_dim"),
        ({"algo_config": {"gamma": "x"}}, "gamma"),
        ({"algo_config": {"gamma": 1.5}}, "gamma"),
        ({"stage_eps": -3}, "stage_eps"),
        ({"stage_log": [{"stage": 1, "eps": 2.0}]}, "beta"),
        ({"stage_log": "not a list"}, "stage_log"),
        ({"alpha": 7}, "alpha"),
        ({"seed": -1}, "seed"),
        ({"algorithm": "ddpg\n![x](/etc/hostname)"}, "algorithm"),
        ({"command": "x" * 20_000}, "command"),
        ({"weights_sha256": _DROP}, "weights_sha256"),
        ({"modules": ["actor", "actor"]}, "modules"),
        ({"normalizer": {"mean": [0.0] * 9, "std": [0.0] * 9}}, "normalizer.std"),
    ],
)
def test_every_sidecar_field_is_checked_before_anything_is_built(policy_copy, changes, field):
    _edit(policy_copy, **changes)
    t0 = time.perf_counter()
    with pytest.raises(CheckpointError) as e:
        load_policy(policy_copy)
    assert field in str(e.value) and "\n" not in str(e.value)
    assert time.perf_counter() - t0 < 2.0  # refused before allocating anything large


def test_deeply_nested_json_is_refused_before_parsing_even_with_a_raised_recursion_limit(policy_copy):
    (policy_copy / "policy.json").write_text('{"a": "[[[[", "b": ' + "[" * 1_000_000 + "]" * 1_000_000 + "}")
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(10**6)  # as some libraries do: the C decoder would then overflow the stack
    try:
        with pytest.raises(CheckpointError, match="nested more than 64 levels"):
            load_policy(policy_copy)
    finally:
        sys.setrecursionlimit(limit)


def test_json_depth_ignores_brackets_inside_strings():
    from common.files import json_depth

    assert json_depth('{"x": "[[[{{{", "y": [1, [2]]}') == 3
    assert json_depth("") == 0


def test_an_oversized_file_is_refused_by_size_even_through_a_symlink(tmp_path, policy_copy):
    huge = tmp_path / "huge.bin"
    with open(huge, "wb") as f:
        f.truncate(2 * 1024**3)  # sparse: 2 GiB of size, no disk
    (policy_copy / "policy.safetensors").unlink()
    os.symlink(huge, policy_copy / "policy.safetensors")
    with pytest.raises(CheckpointError, match="MiB allowed"):
        load_policy(policy_copy)


def test_a_fifo_or_a_device_is_refused_without_blocking(tmp_path, policy_copy):
    fifo = policy_copy / "policy.json"
    fifo.unlink()
    os.mkfifo(fifo)
    result: dict = {}

    def load():
        try:
            load_policy(policy_copy)
        except CheckpointError as e:
            result["err"] = str(e)

    t = threading.Thread(target=load, daemon=True)
    t.start()
    t.join(5.0)
    assert not t.is_alive(), "loading a FIFO blocked"
    assert "FIFO" in result["err"]
    fifo.unlink()
    os.symlink("/dev/zero", fifo)
    with pytest.raises(CheckpointError, match="not a regular file"):
        load_policy(policy_copy)


def test_the_cli_reports_a_fifo_policy_in_one_line(tmp_path):
    fifo = tmp_path / "p.safetensors"
    os.mkfifo(fifo)
    os.mkfifo(tmp_path / "p.json")
    r = subprocess.run([sys.executable, "-m", "certify", "evaluate", "--policy", str(fifo), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "FIFO" in r.stderr


# -- training states --------------------------------------------------------------------------------


@pytest.fixture
def saved_run(tmp_path):
    acfg, tcfg = config_from_args("ddpg", "smoke", 0, None, None)
    out = tmp_path / "run"
    trainer = Trainer("ddpg", acfg, tcfg, out)
    trainer.save()
    return out, acfg, tcfg


def _resume(out, acfg, tcfg, algorithm="ddpg"):
    return Trainer(algorithm, acfg, tcfg, out).restore()


def test_an_intact_state_resumes(saved_run):
    _resume(*saved_run)


@pytest.mark.parametrize(
    "tamper,field",
    [
        (lambda st: st.pop("counters"), "counters"),
        (lambda st: st["counters"].update(step="many"), "counters.step"),
        (lambda st: st["modules"]["critic"].update({"body.0.weight": torch.zeros(5, 5)}), "modules.critic.body.0.weight"),
        (lambda st: st["replay"].update(obs=np.zeros((3, 4), np.float32)), "replay.obs"),
        (lambda st: st["replay"].update(pos=-4), "replay.pos"),
        (lambda st: st["rng"].update(torch=torch.zeros(3, dtype=torch.uint8)), "rng.torch"),
        (lambda st: st["train_config"].update(total_steps=123), "total_steps"),
    ],
)
def test_a_tampered_state_is_refused_at_load_with_the_field_named(saved_run, tamper, field):
    out, acfg, tcfg = saved_run
    st = load_train_state(out)
    tamper(st)
    save_train_state(out, st)
    with pytest.raises(CheckpointError) as e:
        _resume(out, acfg, tcfg)
    assert field in str(e.value)


def test_a_state_whose_tensors_changed_under_its_json_is_refused(saved_run):
    out, acfg, tcfg = saved_run
    (tensors,) = state_tensor_files(out)
    data = bytearray(tensors.read_bytes())
    data[-3] ^= 0x10
    tensors.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_train_state(out)


def test_a_state_killed_between_its_two_writes_loads_as_the_previous_one(saved_run, monkeypatch):
    import agents.checkpoint as ck

    out, _, _ = saved_run
    before = load_train_state(out)
    changed = {**before, "log": [*before["log"], {"step": -1}]}

    def killed(*args, **kwargs):  # the process dies after the new tensors, before the JSON naming them
        raise SystemExit(137)

    monkeypatch.setattr(ck, "atomic_write_text", killed)
    changed["counters"] = {**before["counters"], "step": before["counters"]["step"] + 1}
    mod = next(iter(before["modules"]))
    key = next(iter(before["modules"][mod]))
    changed["modules"] = {**before["modules"], mod: {**before["modules"][mod], key: before["modules"][mod][key] + 1}}
    with pytest.raises(SystemExit):
        save_train_state(out, changed)
    assert len(state_tensor_files(out)) == 2  # the new tensors exist beside the old ones
    again = load_train_state(out)
    assert again["counters"] == before["counters"] and again["log"] == before["log"]
    monkeypatch.undo()
    save_train_state(out, again)  # the next save leaves one tensors file
    assert len(state_tensor_files(out)) == 1


def test_resume_with_another_algorithm_or_preset_is_refused(saved_run):
    out, acfg, tcfg = saved_run
    with pytest.raises(CheckpointError, match="ddpg run, not ar"):
        a2, t2 = config_from_args("ar", "smoke", 0, None, None)
        _resume(out, a2, t2, algorithm="ar")
    a3, t3 = config_from_args("ddpg", "quick", 0, None, None)
    with pytest.raises(CheckpointError, match="another preset"):
        _resume(out, a3, t3)
