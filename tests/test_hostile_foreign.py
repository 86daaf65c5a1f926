"""Hostile and malformed inputs on the foreign-policy path (SB3 zips, VecNormalize files, --env
factories, options), class by class: each member ends in one line and a non-zero exit within
10 s and 2 GiB (or the run completes correctly), never a traceback or a hang. And the SB3 user's
path: the VecNormalize statistics saved beside a model are found and used, saying so."""

from __future__ import annotations

import contextlib
import io
import json
import os
import resource
import signal
import struct
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[sb3]')")

from certify.cli.main import main  # noqa: E402
from certify.foreign.sb3_zip import ForeignModelError, load_sb3  # noqa: E402
from certify.foreign.vecnormalize import load_vecnormalize  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CERTIFY = [sys.executable, "-m", "certify"]


@pytest.fixture(scope="module")
def td3(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("td3")
    sb3.TD3("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs={"net_arch": [16, 16]}).save(d / "m.zip")
    return d / "m.zip"


@pytest.fixture(scope="module")
def sac_sde(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sac")
    sb3.SAC("MlpPolicy", "Pendulum-v1", seed=0, use_sde=True, policy_kwargs={"net_arch": [16, 16]}).save(d / "m.zip")
    return d / "m.zip"


@pytest.fixture(scope="module")
def envs_module(tmp_path_factory):
    """A user's module of env factories: some fine, some hostile."""
    d = tmp_path_factory.mktemp("envs")
    (d / "hostile_envs.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        import numpy as np
        from gymnasium.envs.classic_control.pendulum import PendulumEnv

        def short():
            return gym.make("Pendulum-v1", max_episode_steps=12)
        def no_limit():
            return PendulumEnv()
        def own_limit():
            return gym.wrappers.TimeLimit(PendulumEnv(), 12)
        def needs_arg(x):
            return gym.make("Pendulum-v1")
        def raises():
            raise RuntimeError("boom\\nsecond line")
        def not_an_env():
            return 3
        class NanReset(PendulumEnv):
            def reset(self, **kw):
                o, i = super().reset(**kw)
                o[1] = np.nan
                return o, i
        class NanLater(PendulumEnv):
            def step(self, a):
                o, r, te, tr, i = super().step(a)
                return o * np.nan, r, te, tr, i
        class HiddenTruncation(gym.Wrapper):  # under the TimeLimit: swallows its truncation
            def step(self, a):
                o, r, te, tr, i = self.env.step(a)
                return o, r, te, False, i
        def nan_reset():
            return gym.wrappers.TimeLimit(NanReset(), 12)
        def nan_later():
            return gym.wrappers.TimeLimit(NanLater(), 12)
        def hidden_truncation():
            return HiddenTruncation(gym.wrappers.TimeLimit(PendulumEnv(), 12))
    """))
    sys.path.insert(0, str(d))
    yield "hostile_envs"
    sys.path.remove(str(d))


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def _write(path: Path, members: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", method) as z:
        for n, b in members.items():
            z.writestr(n, b)
    return path


def _patch_headers(path: Path, member: str, dst: Path, *, flag: int = 0, method: int | None = None) -> Path:
    """A copy whose local and central headers of `member` have `flag` or-ed in / the compression method set."""
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    off = info.header_offset
    struct.pack_into("<H", raw, off + 6, struct.unpack_from("<H", raw, off + 6)[0] | flag)
    if method is not None:
        struct.pack_into("<H", raw, off + 8, method)
    cd = raw.find(b"PK\x01\x02")
    while cd != -1:
        n = struct.unpack_from("<H", raw, cd + 28)[0]
        if bytes(raw[cd + 46:cd + 46 + n]) == member.encode():
            struct.pack_into("<H", raw, cd + 8, struct.unpack_from("<H", raw, cd + 8)[0] | flag)
            if method is not None:
                struct.pack_into("<H", raw, cd + 10, method)
        cd = raw.find(b"PK\x01\x02", cd + 4)
    dst.write_bytes(bytes(raw))
    return dst


def _flip_in_member(path: Path, member: str, dst: Path, at: int, n: int = 1) -> Path:
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    for k in range(n):
        raw[start + at + k] ^= 0xFF
    dst.write_bytes(bytes(raw))
    return dst


class Hung(BaseException):
    """Raised by `deadline` in the test's own thread: past any `except Exception` of the code under test."""


@contextlib.contextmanager
def deadline(seconds: float = 10.0):
    """Fail, rather than hang the suite, when the code under test blocks or loops (SIGALRM)."""
    def fire(*_):
        raise Hung(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _refused_fast(path, **kw) -> str:
    t0 = time.perf_counter()
    with deadline(), pytest.raises(ForeignModelError) as e:
        load_sb3(path, **kw)
    assert time.perf_counter() - t0 < 10.0
    msg = str(e.value)
    assert "\n" not in msg and "Traceback" not in msg
    return msg


def _cli(argv: list[str], timeout: float = 10.0, mem_gib: float = 2.0, env: dict | None = None):
    """The command in a fresh process under a 2 GiB address-space limit and a 10 s clock (past the
    import of torch, which is timed apart): (exit code, stderr)."""
    def limit():
        lim = int(mem_gib * (1 << 30))
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))

    t0 = time.perf_counter()
    r = subprocess.run([*CERTIFY, *argv], capture_output=True, text=True, timeout=timeout + 15, preexec_fn=limit,
                       env={**os.environ, **(env or {})}, cwd=ROOT)  # fmt: skip
    assert time.perf_counter() - t0 < timeout + 15
    return r.returncode, r.stderr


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


def _with_tensors(td3: Path, dst: Path, **changes) -> Path:
    m = _members(td3)
    sd = torch.load(io.BytesIO(m["policy.pth"]), weights_only=True)
    sd.update(changes)
    buf = io.BytesIO()
    torch.save(sd, buf)
    return _write(dst, {**m, "policy.pth": buf.getvalue()})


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


# ---- class 5: options the code does not expect ------------------------------------------------------


@pytest.mark.parametrize("factory,message", [("needs_arg", "TypeError"), ("raises", "RuntimeError: boom"),
                                             ("not_an_env", "not a gymnasium.Env"), ("nan_reset", "non-finite observation"),
                                             ("nan_later", "non-finite observation")])  # fmt: skip
def test_a_factory_that_fails_or_returns_nan_is_one_line(td3, envs_module, tmp_path, capsys, factory, message):
    argv = ["evaluate", "--policy", str(td3), "--env", f"{envs_module}:{factory}", "--episodes", "1", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("spec", ["Hopper-v3", "NoSuchEnv-v0", "no_such_module:make"])
def test_an_env_that_cannot_be_made_is_one_line(td3, tmp_path, capsys, spec):
    assert main(["evaluate", "--policy", str(td3), "--env", spec, "--episodes", "1", "--out", str(tmp_path / "o")]) == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["attack", "--env", "Pendulum-v1"], ["report", "--env", "Pendulum-v1"]])
def test_threats_none_is_refused_where_the_command_has_nothing_to_run(td3, tmp_path, capsys, argv):
    assert main([*argv, "--policy", str(td3), "--threats", "none", "--episodes", "2", "--out", str(tmp_path / "o")]) == 2
    assert "--threats none" in capsys.readouterr().err


def test_threats_none_on_the_uavs_attack_is_refused_in_one_line(tmp_path, capsys):
    assert main(["attack", "--policy", str(ROOT / "policies" / "ddpg"), "--threats", "none", "--episodes", "2",
                 "--out", str(tmp_path / "o")]) == 2  # fmt: skip
    assert "--threats none" in capsys.readouterr().err


@pytest.mark.parametrize("clip_mean", [-1, 0, "abc", [1], {"a": 1}, True, float("nan"), float("inf"), "1e999"])
def test_a_clip_mean_that_is_not_a_positive_number_is_refused(sac_sde, tmp_path, clip_mean):
    m = _members(sac_sde)
    data = json.loads(m["data"])
    data["policy_kwargs"]["clip_mean"] = clip_mean
    bad = _write(tmp_path / "sac.zip", {**m, "data": json.dumps(data).encode()})
    assert "clip_mean" in _refused_fast(bad)


def test_a_clip_mean_written_as_sb3s_repr_string_loads(sac_sde, tmp_path):
    m = _members(sac_sde)
    data = json.loads(m["data"])
    data["policy_kwargs"]["clip_mean"] = "1.5"
    ok = _write(tmp_path / "sac.zip", {**m, "data": json.dumps(data).encode()})
    head = load_sb3(ok).actor.body[1][1]
    assert (head.min_val, head.max_val) == (-1.5, 1.5)


# ---- class 6: a promise the code does not keep --------------------------------------------------------


def test_a_reward_range_that_a_step_contradicts_is_refused_though_every_return_fits(td3, envs_module, tmp_path, capsys):
    # Pendulum pays -16.3..0 a step: over 12 steps every return lies in [-240, 0] = 12 x [-20, -2] widened
    # to 0, but steps near upright pay more than -2
    argv = ["report", "--policy", str(td3), "--env", f"{envs_module}:short", "--episodes", "4", "--threats", "random",
            "--reward-range=-20,-2", "--no-lipsdp", "--smoothing-episodes", "100", "--out", str(tmp_path / "o"), "--quiet"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--reward-range [-20, -2] is contradicted" in err and "step paid" in err


# ---- class 7: text from a file into the report ----------------------------------------------------------


def test_text_from_the_zip_never_reaches_the_report_or_terminal_raw(td3, envs_module, tmp_path, capsys):
    hostile = "# H\n<img src=x onerror=alert(1)>\u202e\x1b[31mRED"
    bad = _write(tmp_path / "v.zip", {**_members(td3), "_stable_baselines3_version": hostile.encode()})
    argv = ["report", "--policy", str(bad), "--env", f"{envs_module}:short", "--episodes", "4", "--threats", "random",
            "--no-lipsdp", "--smoothing-episodes", "100", "--out", str(tmp_path / "o"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    md = (tmp_path / "o" / "report.md").read_text()
    out = capsys.readouterr()
    for raw in ("<img", "\u202e", "\x1b", "# H"):
        assert raw not in md and raw not in out.out and raw not in out.err
    assert "(not a version string)" in md


def test_a_tensor_name_with_escapes_is_written_out_in_the_error(td3, tmp_path, capsys):
    bad = _with_tensors(td3, tmp_path / "k.zip", **{"\x1b[31m\u202ename": torch.tensor([float("nan")])})
    assert main(["evaluate", "--policy", str(bad), "--env", "Pendulum-v1", "--episodes", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\u202e" not in err and "<U+202E>" in err


# ---- class 8: the run-time API ----------------------------------------------------------------------------


def test_a_nan_observation_never_reaches_the_env_through_the_monitor_wrapper():
    import gymnasium as gym

    import envs
    from agents.checkpoint import load_policy
    from certify.monitor.runtime import TDGapFallback, TDGapMonitor

    class NanAtReset(gym.Wrapper):
        def reset(self, **kw):
            o, i = self.env.reset(**kw)
            return np.full_like(o, np.nan), i

    stepped = []

    class Spy(gym.Wrapper):
        def step(self, a):
            stepped.append(np.asarray(a, dtype=np.float64))
            return self.env.step(a)

    bundle = load_policy(ROOT / "policies" / "ddpg")
    w = TDGapFallback.for_policy(NanAtReset(Spy(envs.UAVDeconflictionEnv())), bundle,
                                 TDGapMonitor([0.0, 0.1], 1e9, 5, min_samples=1), envs.IFDSPlanner())  # fmt: skip
    obs, _ = w.reset(seed=0)
    assert w.monitor.alarm and w.monitor.nonfinite == 1
    _, _, _, _, info = w.step(np.full(3, np.nan))  # the policy's proposal from a NaN observation
    assert info["controller"] == "fallback" and np.isfinite(stepped[-1]).all()
    n_steps = len(stepped)
    reads_its_observation = TDGapFallback.for_policy(NanAtReset(Spy(envs.UAVDeconflictionEnv())), bundle,
                                                     TDGapMonitor([0.0], 1e9, 5, min_samples=1), lambda o: np.asarray(o[:3]))  # fmt: skip
    reads_its_observation.reset(seed=1)
    with pytest.raises(ValueError, match="fallback gave a non-finite action"):
        reads_its_observation.step(np.zeros(3))
    assert len(stepped) == n_steps  # refused before the env was stepped


# ---- the SB3 user's path ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def zoo(tmp_path_factory):
    """rl-zoo3's experiment folder: Pendulum-v1.zip beside Pendulum-v1/vecnormalize.pkl, statistics far from 0/1."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    d = tmp_path_factory.mktemp("zoo") / "ppo" / "Pendulum-v1_1"
    (d / "Pendulum-v1").mkdir(parents=True)
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    venv.obs_rms.mean[:] = [0.5, -0.3, 2.0]
    venv.obs_rms.var[:] = [0.04, 0.09, 4.0]
    sb3.PPO("MlpPolicy", venv, seed=0, policy_kwargs={"net_arch": [16]}).save(d / "Pendulum-v1.zip")
    venv.save(d / "Pendulum-v1" / "vecnormalize.pkl")
    return d


def _evaluate(argv, tmp_path, name) -> tuple[dict, str]:
    out = tmp_path / name
    assert main(["evaluate", "--env", "Pendulum-v1", "--episodes", "3", "--out", str(out), *argv]) == 0
    return json.loads((out / "summary.json").read_text()), ""


def test_the_vecnormalize_saved_beside_the_model_is_found_used_and_said(zoo, tmp_path, capsys):
    given, _ = _evaluate(["--policy", str(zoo / "Pendulum-v1.zip"), "--vecnormalize", str(zoo / "Pendulum-v1" / "vecnormalize.pkl")], tmp_path, "a")  # noqa: E501
    capsys.readouterr()
    found, _ = _evaluate(["--policy", str(zoo / "Pendulum-v1.zip")], tmp_path, "b")
    assert "found beside the model" in capsys.readouterr().err
    folder, _ = _evaluate(["--policy", str(zoo)], tmp_path, "c")  # rl-zoo3's folder as --policy
    refused, _ = _evaluate(["--policy", str(zoo), "--no-vecnormalize"], tmp_path, "d")
    assert "refused by --no-vecnormalize" in capsys.readouterr().err
    assert found["return_mean"] == given["return_mean"] == folder["return_mean"] != refused["return_mean"]
    assert found["model"]["vecnormalize"] and not refused["model"]["vecnormalize"]
    assert found["model"]["vecnormalize_source"] == "found beside the model"


def test_a_hub_layout_vec_normalize_beside_the_zip_is_found(zoo, tmp_path):
    import shutil

    hub = tmp_path / "hub"
    hub.mkdir()
    shutil.copy(zoo / "Pendulum-v1.zip", hub / "ppo-Pendulum-v1.zip")
    shutil.copy(zoo / "Pendulum-v1" / "vecnormalize.pkl", hub / "vec_normalize.pkl")
    s, _ = _evaluate(["--policy", str(hub / "ppo-Pendulum-v1.zip")], tmp_path, "h")
    assert s["model"]["vecnormalize_file"] == str(hub / "vec_normalize.pkl")


def test_a_vecnormalize_without_observation_normalization_is_accepted_as_none(td3, tmp_path, capsys):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    p = tmp_path / "vn.pkl"
    VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_obs=False).save(p)
    assert load_vecnormalize(p) is None
    s, _ = _evaluate(["--policy", str(td3), "--vecnormalize", str(p)], tmp_path, "n")
    plain, _ = _evaluate(["--policy", str(td3)], tmp_path, "p")
    assert s["return_mean"] == plain["return_mean"] and not s["model"]["vecnormalize"]


def test_a_folder_with_several_models_asks_for_one(zoo, tmp_path, capsys):
    import shutil

    d = tmp_path / "two"
    d.mkdir()
    for n in ("a.zip", "b.zip"):
        shutil.copy(zoo / "Pendulum-v1.zip", d / n)
    assert main(["evaluate", "--policy", str(d), "--env", "Pendulum-v1", "--episodes", "1", "--out", str(tmp_path / "o")]) == 2
    assert "2 model zips" in capsys.readouterr().err


def test_the_spread_printed_is_named_and_sb3s_std_comes_first(td3, tmp_path, capsys):
    from certify.spread_text import mean_std_sem, plus_minus

    assert plus_minus(1.5) == "± 1.50 sem" and plus_minus(None, kind="std") == "± n/a std"
    assert mean_std_sem(-190.4, 12.3, 1.23) == "-190.40 ± 12.30 std (sem 1.23)"
    s, _ = _evaluate(["--policy", str(td3)], tmp_path, "s")
    out = capsys.readouterr().out
    assert f"± {s['return_std']:.2f} std (sem {s['return_sem']:.2f})" in out
    assert s["return_std"] == pytest.approx(np.std([float(r.split(",")[2]) for r in (tmp_path / "s" / "episodes.csv").read_text().splitlines()[1:]]))  # noqa: E501


def test_a_learned_attack_is_announced_before_it_trains(tmp_path, capsys):
    from types import SimpleNamespace

    from certify.foreign import attacks

    fake = SimpleNamespace(algorithm="PPO", critic=None)
    with pytest.raises(Exception):  # noqa: B017 - stops at the first flight: the note must be out already
        attacks.run(fake, "Pendulum-v1", ["sarsa"], [0.1], 1, 0, progress=True)
    err = capsys.readouterr().err
    assert "Robust Sarsa" in err and "no Q-function" in err
