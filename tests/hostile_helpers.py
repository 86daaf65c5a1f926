"""Shared by the hostile-input tests (tests/test_hostile_foreign.py, tests/test_hostile_options.py):
small SB3 models, a module of hostile env factories, zip surgery, and a deadline that fails a
test instead of hanging the suite."""

from __future__ import annotations

import contextlib
import io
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

import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[sb3]')")

from certify.foreign.sb3_zip import ForeignModelError, load_sb3  # noqa: E402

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
        class WrongShape(PendulumEnv):
            def step(self, a):
                o, r, te, tr, i = super().step(a)
                return np.zeros(5), r, te, tr, i
        class RaisesMidway(PendulumEnv):
            def step(self, a):
                raise KeyError("a bug in the user's env")
        def wrong_shape():
            return gym.wrappers.TimeLimit(WrongShape(), 12)
        def raises_midway():
            return gym.wrappers.TimeLimit(RaisesMidway(), 12)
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

def _with_tensors(td3: Path, dst: Path, **changes) -> Path:
    m = _members(td3)
    sd = torch.load(io.BytesIO(m["policy.pth"]), weights_only=True)
    sd.update(changes)
    buf = io.BytesIO()
    torch.save(sd, buf)
    return _write(dst, {**m, "policy.pth": buf.getvalue()})
