"""Hostile options, promises, text and numbers on the foreign-policy path (classes 5-8), and the SB3
user's path: the VecNormalize statistics saved beside a model are found and used, saying so."""

from __future__ import annotations

import json
import shutil  # noqa: F401

import numpy as np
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
from certify.foreign.sb3_zip import load_sb3  # noqa: E402
from certify.foreign.vecnormalize import load_vecnormalize  # noqa: E402

# ---- class 5: options the code does not expect ------------------------------------------------------


@pytest.mark.parametrize("factory,message", [("needs_arg", "TypeError"), ("raises", "RuntimeError: boom"),
                                             ("not_an_env", "not a gymnasium.Env"), ("nan_reset", "non-finite observation"),
                                             ("nan_later", "non-finite observation"),
                                             ("wrong_shape", "its step raised"), ("raises_midway", "its step raised KeyError")])  # fmt: skip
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
