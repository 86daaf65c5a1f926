"""Hostile files and envs on the foreign-policy path, classes 1-4: zip members, tensors that are not
plain, work that grows with a tiny input, inputs that never end. Each member ends in one line and a
non-zero exit within 10 s and 2 GiB, never a traceback or a hang."""

from __future__ import annotations

import io
import json
import os
import shutil  # noqa: F401
import time
import zipfile
from pathlib import Path

import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[sb3]')")

from hostile_helpers import (  # noqa: E402, F401  (fixtures are used by name)
    CERTIFY,
    ROOT,
    Hung,
    _cli,
    _flip_in_member,
    _members,
    _patch_headers,
    _refused_fast,
    _with_tensors,
    _write,
    deadline,
    envs_module,
    sac_sde,
    td3,
)

from certify.cli.main import main  # noqa: E402
from certify.foreign.sb3_zip import ForeignModelError  # noqa: E402
from certify.foreign.vecnormalize import load_vecnormalize  # noqa: E402

# ---- class 1: zip members ------------------------------------------------------------------------


def test_zip_members_that_cannot_be_decompressed_are_refused_in_one_line(td3, tmp_path):
    stored = _write(tmp_path / "stored.zip", _members(td3), zipfile.ZIP_STORED)
    cases = {
        "bad CRC": _flip_in_member(stored, "data", tmp_path / "crc.zip", at=7),
        "corrupt deflate": _flip_in_member(td3, "data", tmp_path / "deflate.zip", at=20, n=12),
        "corrupt policy.pth": _flip_in_member(td3, "policy.pth", tmp_path / "pth.zip", at=40, n=12),
        "method 99": _patch_headers(td3, "data", tmp_path / "m99.zip", method=99),
        "method 12 on a deflate stream": _patch_headers(td3, "policy.pth", tmp_path / "m12.zip", method=12),
        "encrypted data": _patch_headers(td3, "data", tmp_path / "enc.zip", flag=1),
        "encrypted policy.pth": _patch_headers(td3, "policy.pth", tmp_path / "enc2.zip", flag=1),
        "truncated zip": tmp_path / "trunc.zip",
    }
    (tmp_path / "trunc.zip").write_bytes(td3.read_bytes()[: td3.stat().st_size // 2])
    for what, path in cases.items():
        msg = _refused_fast(path)
        assert str(path) in msg, what


@pytest.mark.parametrize("data", [b"[" * 200_000 + b"]" * 200_000, b'{"a":' * 100_000 + b"1" + b"}" * 100_000,
                                  b'{"policy_kwargs": ' + b"[" * 40 + b"]" * 40 + b"}", b"\xff\xfe not utf-8"],
                         ids=["deep-list", "deep-dict", "deep-kwargs", "not-utf8"])  # fmt: skip
def test_a_data_member_nested_deep_or_not_text_is_refused_before_parsing(td3, tmp_path, data):
    bad = _write(tmp_path / "n.zip", {**_members(td3), "data": data})
    assert "'data'" in _refused_fast(bad)


def test_a_member_inflating_far_beyond_its_compressed_size_is_refused_before_it_is_inflated(td3, tmp_path):
    bomb = _write(tmp_path / "bomb.zip", {**_members(td3), "policy.pth": b"\0" * (64 << 20)})
    assert bomb.stat().st_size < 1 << 20
    assert "compression bomb" in _refused_fast(bomb)
    code, err = _cli(["evaluate", "--policy", str(bomb), "--env", "Pendulum-v1", "--episodes", "1", "--out", str(tmp_path / "o")])
    assert code == 2 and "Traceback" not in err and "compression bomb" in err


# ---- class 2: tensors that are not plain ---------------------------------------------------------



def test_tensors_that_are_not_dense_cpu_floats_are_refused_before_any_operation(td3, tmp_path):
    w = torch.load(io.BytesIO(_members(td3)["policy.pth"]), weights_only=True)["actor.mu.0.weight"]
    cases = {"sparse": w.to_sparse(), "sparse_csr": w.to_sparse_csr(), "meta": torch.empty(w.shape, device="meta"),
             "nested": torch.nested.nested_tensor([w[0], w[1]]), "complex": w.to(torch.complex64),
             "integer": w.to(torch.int32), "quantized": torch.quantize_per_tensor(w, 0.1, 0, torch.qint8),
             "nan": w.clone().fill_(float("nan"))}  # fmt: skip
    for what, t in cases.items():
        msg = _refused_fast(_with_tensors(td3, tmp_path / f"{what}.zip", **{"actor.mu.0.weight": t}))
        assert "actor.mu.0.weight" in msg, what


def test_a_tensor_larger_than_its_storage_is_refused_before_it_is_copied(td3, tmp_path):
    big = {"actor.mu.0.weight": torch.zeros(1, 1).expand(65536, 65536), "actor.mu.0.bias": torch.zeros(1).expand(65536)}
    expanded = _with_tensors(td3, tmp_path / "expand.zip", **big)
    strided = _with_tensors(td3, tmp_path / "strided.zip", **{"actor.mu.0.weight": torch.as_strided(torch.zeros(40000), (40000, 40000), (0, 1))})
    views = _with_tensors(td3, tmp_path / "views.zip", **{f"extra.{i}": s for i, s in enumerate(torch.zeros(4096, 64).unsqueeze(0).expand(3000, 4096, 64).unbind(0))})  # noqa: E501
    for path in (expanded, strided, views):
        assert path.stat().st_size < 1 << 20 or path is views
        _refused_fast(path)
    code, err = _cli(["evaluate", "--policy", str(expanded), "--env", "Pendulum-v1", "--episodes", "1", "--out", str(tmp_path / "o")])
    assert code == 2 and "Traceback" not in err and "larger than its file" in err


# ---- class 3: work that grows with a tiny input ---------------------------------------------------


def _pickle_with_key(key_ops: bytes) -> bytes:
    """A protocol-4 pickle of {KEY: 1}, KEY built by `key_ops` (which leave one object on the stack)."""
    return b"\x80\x04}" + key_ops + b"K\x01s."


def _shared_nested_list(levels: int) -> bytes:
    ops = b"]\x940"  # EMPTY_LIST MEMOIZE POP: memo 0 = []
    for k in range(levels):  # memo k+1 = [memo k, memo k]
        ops += b"](h" + bytes([k]) + b"h" + bytes([k]) + b"e\x940"
    return ops + b"h" + bytes([levels])


@pytest.mark.parametrize("key_ops", [_shared_nested_list(60), b"]" * 300_000 + b"a" * 299_999,
                                     b"(" * 1 + b"]" * 50_000 + b"a" * 49_999 + b"t"],
                         ids=["shared-nested-list", "deep-list", "deep-list-in-tuple"])  # fmt: skip
def test_a_vecnormalize_key_that_is_not_plain_data_costs_linear_time(tmp_path, key_ops):
    p = tmp_path / "vn.pkl"
    p.write_bytes(_pickle_with_key(key_ops))
    assert p.stat().st_size < 1 << 20
    t0 = time.perf_counter()
    with deadline(), pytest.raises(ForeignModelError) as e:
        load_vecnormalize(p)
    assert time.perf_counter() - t0 < 10.0 and "\n" not in str(e.value)


# ---- class 4: inputs that never end ---------------------------------------------------------------


@pytest.mark.parametrize("flag", ["--policy", "--vecnormalize"])
def test_a_fifo_or_a_device_is_refused_without_blocking(td3, tmp_path, flag):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for special in (fifo, Path("/dev/zero"), tmp_path):
        argv = ["evaluate", "--env", "Pendulum-v1", "--episodes", "1", "--out", str(tmp_path / "o")]
        argv += [flag, str(special)] + (["--policy", str(td3)] if flag == "--vecnormalize" else [])
        if flag == "--vecnormalize" and special == tmp_path:
            continue
        with deadline():
            assert main(argv) == 2


@pytest.mark.parametrize("command", ["evaluate", "attack", "monitor", "report"])
def test_an_env_without_a_time_limit_is_refused_by_every_command(td3, envs_module, tmp_path, capsys, command):
    argv = [command, "--policy", str(td3), "--env", f"{envs_module}:no_limit", "--episodes", "2", "--out", str(tmp_path / "o")]
    with deadline(30):
        assert main(argv) == 2
    assert "no time limit" in capsys.readouterr().err


def test_an_env_whose_truncation_is_hidden_under_its_time_limit_is_stopped(td3, envs_module, tmp_path, capsys):
    argv = ["evaluate", "--policy", str(td3), "--env", f"{envs_module}:hidden_truncation", "--episodes", "1",
            "--out", str(tmp_path / "o")]  # fmt: skip
    with deadline():
        assert main(argv) == 2
    assert "ran past its time limit of 12" in capsys.readouterr().err


def test_a_time_limit_from_a_wrapper_counts_as_the_envs_own(td3, envs_module, tmp_path):
    argv = ["evaluate", "--policy", str(td3), "--env", f"{envs_module}:own_limit", "--episodes", "2", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["length_mean"] == 12


def test_the_bomb_rule_refuses_over_fifty_times_beyond_eight_mib_and_nothing_below(td3, tmp_path):
    """Random bytes do not compress: a 9 MiB member of them passes, and so does one half zeros
    (about 2x); the same size of zeros (about 1,000x) is refused; under 8 MiB any ratio passes."""
    import zipfile as zf

    import numpy as np

    from certify.foreign.zip_members import RATIO_FREE, read_member

    noise = np.random.default_rng(0).bytes(RATIO_FREE + (1 << 20))
    ok = _write(tmp_path / "noise.zip", {"data": b"{}", "blob": noise})
    with zf.ZipFile(ok) as z:
        assert len(read_member(z, "blob", ok, 64 << 20)) == len(noise)
    mixed = _write(tmp_path / "mixed.zip", {"blob": noise[: len(noise) // 2] + b"\0" * (len(noise) // 2)})  # about 2x
    with zf.ZipFile(mixed) as z:
        assert len(read_member(z, "blob", mixed, 64 << 20)) == 2 * (len(noise) // 2)
    zeros = _write(tmp_path / "zeros.zip", {"blob": b"\0" * (RATIO_FREE + (1 << 20))})
    with zf.ZipFile(zeros) as z, pytest.raises(ForeignModelError, match="compression bomb"):
        read_member(z, "blob", zeros, 64 << 20)
    small = _write(tmp_path / "small.zip", {"blob": b"\0" * (RATIO_FREE - 1)})  # under 8 MiB: any ratio passes
    with zf.ZipFile(small) as z:
        assert len(read_member(z, "blob", small, 64 << 20)) == RATIO_FREE - 1
