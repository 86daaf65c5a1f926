"""SB3 model zips read without unpickling: the rebuilt actor and critic equal SB3's own
predict(deterministic=True) and Q; planted payloads in the zip's pickled fields, its policy.pth
and a VecNormalize file are never run; unsupported models get a one-line error naming why."""

from __future__ import annotations

import base64
import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[sb3]')")

from certify.foreign.sb3_zip import ForeignModelError, load_sb3  # noqa: E402
from certify.foreign.vecnormalize import load_vecnormalize  # noqa: E402

CASES = [("TD3", {}), ("DDPG", {}), ("SAC", {}), ("SAC", {"use_sde": True}), ("PPO", {}), ("PPO", {"use_sde": True}),
         ("A2C", {}), ("TD3", {"policy_kwargs": {"activation_fn": torch.nn.Tanh, "net_arch": [16, 8]}}),
         ("PPO", {"policy_kwargs": {"activation_fn": torch.nn.ReLU, "net_arch": [32]}})]  # fmt: skip


def _saved(tmp_path: Path, algo: str, kw: dict, env: str = "Pendulum-v1", seed: int = 3):
    model = getattr(sb3, algo)("MlpPolicy", env, seed=seed, **kw)
    path = tmp_path / f"{algo}.zip"
    model.save(path)
    return model, path


@pytest.mark.parametrize(("algo", "kw"), CASES, ids=[f"{a}-{i}" for i, (a, _) in enumerate(CASES)])
@pytest.mark.parametrize("env", ["Pendulum-v1", "MountainCarContinuous-v0"])
def test_rebuilt_actor_equals_sb3_predict(tmp_path, algo, kw, env):
    model, path = _saved(tmp_path, algo, kw, env)
    policy = load_sb3(path)
    assert policy.algorithm == algo
    obs = np.random.default_rng(0).uniform(-4, 4, (512, model.observation_space.shape[0])).astype(np.float32)
    want, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(policy.act(obs), want, rtol=0, atol=1e-6)
    if algo in ("TD3", "DDPG", "SAC"):  # the first Q head at SB3's own (scaled) action
        with torch.no_grad():
            q_ref = model.critic(torch.as_tensor(obs), torch.as_tensor(model.policy.scale_action(want)))[0].squeeze(-1)
            q = policy.critic(torch.as_tensor(obs), torch.as_tensor(want))
        np.testing.assert_allclose(q.numpy(), q_ref.numpy(), rtol=0, atol=1e-5)
    else:
        assert policy.critic is None


def test_vecnormalize_statistics_apply_as_sb3s(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0), clip_obs=3.0)
    venv.reset()
    for _ in range(40):
        venv.step(np.random.default_rng(1).uniform(-2, 2, (2, 1)))
    model = sb3.TD3("MlpPolicy", venv, seed=0)
    model.save(tmp_path / "m.zip")
    venv.save(str(tmp_path / "vn.pkl"))
    policy = load_sb3(tmp_path / "m.zip", load_vecnormalize(tmp_path / "vn.pkl"))
    obs = np.random.default_rng(2).uniform(-8, 8, (256, 3)).astype(np.float32)  # some beyond clip_obs
    want, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(policy.act(obs), want, rtol=0, atol=1e-5)
    np.testing.assert_allclose(policy.normalizer.std.numpy(), np.sqrt(venv.obs_rms.var + venv.epsilon), rtol=1e-6)


class _Touch:
    """Unpickling this creates the file: the payload a planted pickle would run."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _rewrite(src: Path, dst: Path, **members: bytes) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, members.get(name, zin.read(name)))


def test_planted_payload_in_the_pickled_fields_is_never_run(tmp_path):
    _, path = _saved(tmp_path, "TD3", {})
    marker = tmp_path / "ran"
    payload = base64.b64encode(pickle.dumps(_Touch(marker))).decode()
    data = json.loads(zipfile.ZipFile(path).read("data"))
    for key in ("policy_class", "lr_schedule", "action_noise", "policy_kwargs"):
        data[key] = {":type:": "<class 'object'>", ":serialized:": payload}
    _rewrite(path, tmp_path / "evil.zip", data=json.dumps(data).encode())
    policy = load_sb3(tmp_path / "evil.zip")
    assert policy.algorithm == "TD3" and not marker.exists()
    pickle.loads(base64.b64decode(payload))  # the control: the payload is live when unpickled
    assert marker.exists()


def test_planted_payload_in_policy_pth_is_refused_not_run(tmp_path):
    _, path = _saved(tmp_path, "SAC", {})
    marker = tmp_path / "ran"
    buf = io.BytesIO()
    torch.save({"actor.latent_pi.0.weight": _Touch(marker)}, buf)
    _rewrite(path, tmp_path / "evil.zip", **{"policy.pth": buf.getvalue()})
    with pytest.raises(ForeignModelError, match=r"policy\.pth is not a plain state dict of tensors"):
        load_sb3(tmp_path / "evil.zip")
    assert not marker.exists()


def test_planted_payload_in_a_vecnormalize_file_is_never_run(tmp_path):
    marker = tmp_path / "ran"
    (tmp_path / "vn.pkl").write_bytes(pickle.dumps({"obs_rms": _Touch(marker)}))
    with pytest.raises(ForeignModelError, match="not an SB3 VecNormalize file read as plain data"):
        load_vecnormalize(tmp_path / "vn.pkl")
    assert not marker.exists()


def test_unsupported_models_get_one_line_naming_why(tmp_path):
    dqn = sb3.DQN("MlpPolicy", "CartPole-v1", seed=0)
    dqn.save(tmp_path / "dqn.zip")
    with pytest.raises(ForeignModelError, match="unsupported policy .*supported are TD3, DDPG, SAC, PPO and A2C") as e:
        load_sb3(tmp_path / "dqn.zip")
    assert "\n" not in str(e.value)
    (tmp_path / "x.zip").write_bytes(b"not a zip")
    with pytest.raises(ForeignModelError, match="not a zip"):
        load_sb3(tmp_path / "x.zip")
    _, path = _saved(tmp_path, "TD3", {})
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(tmp_path / "nopth.zip", "w") as zout:
        zout.writestr("data", zin.read("data"))
    with pytest.raises(ForeignModelError, match="no 'policy.pth' inside"):
        load_sb3(tmp_path / "nopth.zip")
    with pytest.raises(ForeignModelError, match="--activation Swish: choose from"):
        load_sb3(path, activation="Swish")
