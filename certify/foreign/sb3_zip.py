"""Read a Stable-Baselines3 model zip without unpickling any of it.

An SB3 zip (`model.save`) holds `data` (JSON in which every value JSON cannot hold is a
cloudpickle under ":serialized:"), `policy.pth` (the policy's state dict, torch.save) and
optimizer states. Only `data`'s plain JSON and `policy.pth` are read: the tensors through
`torch.load(weights_only=True)` (torch's restricted loader: tensors and containers, no code),
never a ":serialized:" field. The network is rebuilt from the tensors' names and shapes and the
algorithm's known layout (SB3 2.x, MlpPolicy with the flatten features extractor):

- TD3 / DDPG: `actor.mu` = Linear, act, ..., Linear, Tanh; action = unscale(mu(s)) to the
  action box. Critic: `critic.qf0(cat(s, scale(a)))`.
- SAC: `actor.latent_pi` (Linear, act, ...), `actor.mu` (Linear; with gSDE Linear then
  Hardtanh(±clip_mean)); action = unscale(tanh(mu(latent_pi(s)))). Critic as TD3's.
- PPO / A2C (continuous): `mlp_extractor.policy_net`, `action_net`; the deterministic action is
  the Gaussian mean, clipped to the action box (tanh then unscale with `squash_output`); no
  Q-function (the value net V(s) is not a critic of actions).

The activation comes from `policy_kwargs.activation_fn` when the JSON names a torch.nn class,
else SB3's default for the algorithm (ReLU for TD3/DDPG/SAC, Tanh for PPO/A2C); `--activation`
overrides it. Observations enter as float32 (SB3's preprocessing of a Box), through the
VecNormalize statistics when given (certify.foreign.vecnormalize).
"""

from __future__ import annotations

import hashlib
import io
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from common.files import UnreadableFile, loads_bounded, read_bytes_checked
from common.shown_text import first_line, shown

from .zip_members import ForeignModelError, check_plain_tensors, open_zip, read_member

__all__ = ["ForeignModelError", "ForeignPolicy", "ObsNormalizer", "load_sb3"]

MiB = 1 << 20
MAX_ZIP = 2048 * MiB
MAX_MEMBER = {"data": 64 * MiB, "policy.pth": 1024 * MiB}
ACTIVATIONS = {"ReLU": nn.ReLU, "Tanh": nn.Tanh, "ELU": nn.ELU, "LeakyReLU": nn.LeakyReLU, "SiLU": nn.SiLU,
               "GELU": nn.GELU, "Sigmoid": nn.Sigmoid, "Softplus": nn.Softplus, "Identity": nn.Identity}  # fmt: skip
DEFAULT_ACTIVATION = {"TD3": "ReLU", "DDPG": "ReLU", "SAC": "ReLU", "PPO": "Tanh", "A2C": "Tanh"}


@dataclass
class ObsNormalizer:
    """VecNormalize's observation transform: clip((s - mean) / sqrt(var + epsilon), ±clip_obs)."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float = 1e-8
    clip_obs: float = 10.0

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + self.epsilon)


class Normalize(nn.Module):
    def __init__(self, norm: ObsNormalizer | None, dim: int) -> None:
        super().__init__()
        mean = np.zeros(dim) if norm is None else norm.mean
        std = np.ones(dim) if norm is None else norm.std
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        self.clip = None if norm is None else float(norm.clip_obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs.to(torch.float32) - self.mean) / self.std
        return x if self.clip is None else torch.clamp(x, -self.clip, self.clip)


class SB3Actor(nn.Module):
    """obs (B, d) -> the action SB3's predict(deterministic=True) takes, (B, m), in env units."""

    def __init__(self, normalize: Normalize, body: nn.Module, squash: bool, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.normalize, self.body, self.squash = normalize, body, squash
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))
        self.obs_dim, self.act_dim = int(normalize.mean.numel()), int(self.low.numel())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        a = self.body(self.normalize(obs))
        if self.squash:  # the policy's output is in [-1, 1]; SB3's unscale_action
            return self.low + 0.5 * (a + 1.0) * (self.high - self.low)
        return torch.clamp(a, self.low, self.high)


class SB3Critic(nn.Module):
    """Q(obs (B, d), action (B, m) in env units) -> (B,): the first Q head, fed the action scaled
    to [-1, 1] as SB3 stores it for a squashed policy."""

    def __init__(self, normalize: Normalize, q: nn.Sequential, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.normalize, self.q = normalize, q
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        scaled = 2.0 * (act.to(torch.float32) - self.low) / (self.high - self.low) - 1.0
        return self.q(torch.cat([self.normalize(obs), scaled], dim=-1)).squeeze(-1)


@dataclass
class ForeignPolicy:
    """An SB3 policy rebuilt as torch modules. `normalizer.std` is the σ of the attack budgets
    (VecNormalize's std when given, else 1: raw observation units)."""

    algorithm: str
    actor: SB3Actor
    critic: SB3Critic | None
    normalizer: Normalize
    low: np.ndarray
    high: np.ndarray
    meta: dict = field(default_factory=dict)

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.actor(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).double().numpy()


def _member(z: zipfile.ZipFile, name: str, path: Path) -> bytes:
    return read_member(z, name, path, MAX_MEMBER[name])


def _plain(value) -> object:
    """A `data` entry's plain part: a ":serialized:" dict keeps only its repr-string fields."""
    if isinstance(value, dict) and ":serialized:" in value:
        return {k: v for k, v in value.items() if k not in (":serialized:",)}
    return value


def _algorithm(data: dict, keys: set[str], path: Path) -> str:
    """The algorithm from the tensors' names and plain settings of `data` (the zip names no class
    outside its pickles): SAC has latent_pi; TD3 and DDPG share a layout and DDPG is TD3 with
    policy_delay 1 and no target-noise clip; PPO records a clip_range, A2C does not."""
    if "actor.latent_pi.0.weight" in keys:
        return "SAC"
    if "actor.mu.0.weight" in keys:
        return "DDPG" if data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0 else "TD3"
    if "action_net.weight" in keys:
        return "PPO" if "clip_range" in data else "A2C"
    raise ForeignModelError(f"{path}: unsupported policy (tensors {shown(', '.join(sorted(keys)[:4]))[:200]}...): supported are "
                            "TD3, DDPG, SAC, PPO and A2C MlpPolicy models with continuous actions")  # fmt: skip


def _setting(data: dict, name: str, default):
    """policy_kwargs[name] from the JSON (a plain value, or the repr string SB3 writes beside a
    pickled dict), else default."""
    kw = _plain(data.get("policy_kwargs", {}))
    if not isinstance(kw, dict) or name not in kw:
        return default
    return kw[name]


def _activation(data: dict, algorithm: str, override: str | None) -> tuple[type[nn.Module], str]:
    if override:
        if override not in ACTIVATIONS:
            raise ForeignModelError(f"--activation {override}: choose from {', '.join(ACTIVATIONS)}")
        return ACTIVATIONS[override], "given by --activation"
    named = _setting(data, "activation_fn", None)
    if named is None:
        return ACTIVATIONS[DEFAULT_ACTIVATION[algorithm]], f"SB3's default for {algorithm}"
    m = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(named))
    if not m or m.group(1) not in ACTIVATIONS:
        raise ForeignModelError(f"the model's activation {shown(named)[:80]} is not one this reader builds; name one with "
                                f"--activation ({', '.join(ACTIVATIONS)})")  # fmt: skip
    return ACTIVATIONS[m.group(1)], "from the model's policy_kwargs"


def _mlp(sd: dict[str, torch.Tensor], prefix: str, act: type[nn.Module], final: nn.Module | None, path: Path) -> nn.Sequential:
    """Linear layers at prefix.0, prefix.2, ... (SB3's create_mlp: Linear, act, Linear, act, ...,
    Linear) with `final` appended; the weights copied in."""
    idx = sorted(int(m.group(1)) for k in sd if (m := re.fullmatch(re.escape(prefix) + r"\.(\d+)\.weight", k)))
    if not idx or idx != list(range(0, 2 * len(idx), 2)):
        raise ForeignModelError(f"{path}: '{prefix}' is not an MLP of SB3's layout (layers at {idx})")
    layers: list[nn.Module] = []
    for j, i in enumerate(idx):
        w, b = sd[f"{prefix}.{i}.weight"], sd.get(f"{prefix}.{i}.bias")
        if w.ndim != 2 or b is None or b.shape != (w.shape[0],):
            raise ForeignModelError(f"{path}: '{prefix}.{i}' is not a linear layer (shapes {tuple(w.shape)})")
        if j and w.shape[1] != layers[-2].out_features:
            raise ForeignModelError(f"{path}: '{prefix}.{i}' takes {w.shape[1]} inputs after {layers[-2].out_features}")
        lin = nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(w.to(torch.float32))
            lin.bias.copy_(b.to(torch.float32))
        layers += [lin, act()]
    layers = layers[:-1]
    return nn.Sequential(*layers, *([final] if final is not None else []))


def _linear(sd, name: str, path: Path) -> nn.Linear:
    w, b = sd.get(f"{name}.weight"), sd.get(f"{name}.bias")
    if w is None or b is None or w.ndim != 2:
        raise ForeignModelError(f"{path}: no linear layer '{name}'")
    lin = nn.Linear(w.shape[1], w.shape[0])
    with torch.no_grad():
        lin.weight.copy_(w.to(torch.float32))
        lin.bias.copy_(b.to(torch.float32))
    return lin


def load_sb3(path: str | Path, obs_norm: ObsNormalizer | None = None, low=None, high=None,
             activation: str | None = None) -> ForeignPolicy:  # fmt: skip
    """The SB3 model at `path` as a ForeignPolicy. `low`/`high`: the env's action box (default:
    the zip's JSON, when its repr holds every value). Raises ForeignModelError (one line)."""
    path = Path(path)
    try:
        return _load(path, obs_norm, low, high, activation)
    except (RecursionError, MemoryError) as e:  # a structure no check above bounded: still one line, no traceback
        raise ForeignModelError(f"{path}: too deeply nested or too large to read ({type(e).__name__})") from None


def _load(path: Path, obs_norm, low, high, activation) -> ForeignPolicy:
    try:  # a regular file of bounded size, opened without blocking (a FIFO or /dev/zero is refused)
        raw = read_bytes_checked(path, "model", MAX_ZIP)
    except UnreadableFile as e:
        raise ForeignModelError(str(e)) from None
    z = open_zip(raw, path)
    try:
        data = loads_bounded(_member(z, "data", path).decode("utf-8"), f"{path}: its 'data'", max_depth=32)
    except ForeignModelError:
        raise
    except UnreadableFile as e:
        raise ForeignModelError(str(e)) from None
    except (ValueError, UnicodeDecodeError):
        raise ForeignModelError(f"{path}: its 'data' is not JSON") from None
    if not isinstance(data, dict):
        raise ForeignModelError(f"{path}: its 'data' is not a JSON object")
    try:  # torch's restricted unpickler: tensors and plain containers only, nothing imported or run
        sd = torch.load(io.BytesIO(_member(z, "policy.pth", path)), map_location="cpu", weights_only=True)
    except ForeignModelError:
        raise
    except Exception as e:  # noqa: BLE001 - any refusal of the weights-only loader is the file's fault
        raise ForeignModelError(f"{path}: policy.pth is not a plain state dict of tensors ({first_line(e, 160)})") from None
    if not isinstance(sd, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in sd.items()):
        raise ForeignModelError(f"{path}: policy.pth is not a state dict of named tensors")
    check_plain_tensors(sd, path)
    if any(k.startswith(("features_extractor.", "actor.features_extractor.", "pi_features_extractor.")) for k in sd):
        raise ForeignModelError(f"{path}: a features extractor with weights (CNN or custom) is not supported; "
                                "only MlpPolicy's flatten extractor")  # fmt: skip
    algorithm = _algorithm(data, set(sd), path)
    act_cls, act_source = _activation(data, algorithm, activation)
    low, high = _action_box(data, low, high, path)
    if _setting(data, "squash_output", "False") in (True, "True") and algorithm in ("PPO", "A2C"):
        squash = True
    else:
        squash = algorithm in ("TD3", "DDPG", "SAC")
    if algorithm in ("TD3", "DDPG"):
        mu = _mlp(sd, "actor.mu", act_cls, nn.Tanh(), path)
        body, obs_dim = mu, mu[0].in_features
    elif algorithm == "SAC":
        latent = _mlp(sd, "actor.latent_pi", act_cls, act_cls(), path)
        if "actor.mu.0.weight" in sd:  # gSDE: mu is Linear then Hardtanh(±clip_mean)
            clip_mean = _positive(_setting(data, "clip_mean", 2.0), "policy_kwargs clip_mean", path)
            head = nn.Sequential(_linear(sd, "actor.mu.0", path), nn.Hardtanh(-clip_mean, clip_mean))
        else:
            head = _linear(sd, "actor.mu", path)
        body, obs_dim = nn.Sequential(latent, head, nn.Tanh()), latent[0].in_features
    else:
        if not any(k.startswith("mlp_extractor.policy_net.") for k in sd):  # net_arch=[]: the mean is linear in s
            body = nn.Sequential(_linear(sd, "action_net", path))
        else:
            body = nn.Sequential(_mlp(sd, "mlp_extractor.policy_net", act_cls, act_cls(), path), _linear(sd, "action_net", path))
        if squash:
            body.append(nn.Tanh())
        obs_dim = body[0][0].in_features if isinstance(body[0], nn.Sequential) else body[0].in_features
    out_dim = _out_features(body)
    if out_dim != low.size:
        raise ForeignModelError(f"{path}: the actor gives {out_dim} actions, the action box has {low.size}")
    if obs_norm is not None and obs_norm.mean.size != obs_dim:
        raise ForeignModelError(f"--vecnormalize holds {obs_norm.mean.size} observation statistics, the model takes {obs_dim}")
    normalize = Normalize(obs_norm, obs_dim)
    actor = SB3Actor(normalize, body, squash, low, high).eval()
    critic = None
    if algorithm in ("TD3", "DDPG", "SAC"):
        q = _mlp(sd, "critic.qf0", act_cls, None, path)
        if q[0].in_features != obs_dim + low.size or q[-1].out_features != 1:
            raise ForeignModelError(f"{path}: critic.qf0 takes {q[0].in_features} inputs, not obs {obs_dim} + action {low.size}")
        critic = SB3Critic(normalize, q, low, high).eval()
    for p in [*actor.parameters(), *(critic.parameters() if critic else [])]:
        p.requires_grad_(False)
    meta = {"algorithm": algorithm, "format": "stable-baselines3 zip", "sha256": hashlib.sha256(raw).hexdigest(),
            "activation": f"{act_cls.__name__} ({act_source})", "obs_dim": obs_dim, "act_dim": int(low.size),
            "sb3_version": _text(z, "_stable_baselines3_version", path), "vecnormalize": obs_norm is not None,
            "squash_output": squash,
            "gamma": float(data["gamma"]) if isinstance(data.get("gamma"), int | float) and 0 < data["gamma"] <= 1 else None}  # fmt: skip
    return ForeignPolicy(algorithm, actor, critic, normalize, low, high, meta)


def _out_features(body: nn.Module) -> int:
    return [m for m in body.modules() if isinstance(m, nn.Linear)][-1].out_features


def _positive(value, name: str, path: Path) -> float:
    """A setting that must be a finite positive number: a JSON number or the repr string SB3 writes
    beside a pickled dict ('2.0'); anything else is refused in one line."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ForeignModelError(f"{path}: {name} is a {type(value).__name__}, not a number")
    try:
        x = float(value)
    except (ValueError, OverflowError):
        raise ForeignModelError(f"{path}: {name} {shown(value)[:40]!r} is not a number") from None
    if not (math.isfinite(x) and x > 0):
        raise ForeignModelError(f"{path}: {name} is {x!r}; it must be finite and positive")
    return x


_VERSION = re.compile(r"[0-9A-Za-z.+_-]{1,32}")


def _text(z: zipfile.ZipFile, name: str, path: Path) -> str:
    """A short version string from the zip, or '' where it is absent or is not one (text from the
    file reaches the terminal and the report: only a version's characters are kept)."""
    try:
        raw = read_member(z, name, path, 4096, required=False)
    except ForeignModelError:
        return ""
    text = (raw or b"").decode("utf-8", "replace").strip()
    return text if _VERSION.fullmatch(text) else ("(not a version string)" if text else "")


def _box_values(entry, key: str) -> np.ndarray | None:
    """A Box bound from SB3's repr string ('[-2.]'), when it lists every value (numpy elides long arrays)."""
    if not isinstance(entry, dict) or key not in entry or "..." in str(entry[key]):
        return None
    try:
        return np.array([float(t) for t in str(entry[key]).strip("[]").split()], dtype=np.float64)
    except ValueError:
        return None


def _action_box(data: dict, low, high, path: Path) -> tuple[np.ndarray, np.ndarray]:
    space = data.get("action_space")
    if isinstance(space, dict) and "Box" not in str(space.get(":type:", "Box")):
        raise ForeignModelError(f"{path}: the action space is {space.get(':type:')}; only continuous (Box) actions are supported")
    if low is None or high is None:
        low, high = _box_values(space, "low"), _box_values(space, "high")
        if low is None or high is None:
            raise ForeignModelError(f"{path}: the action box is not readable from the zip's JSON; give --env")
    low, high = np.asarray(low, dtype=np.float64).reshape(-1), np.asarray(high, dtype=np.float64).reshape(-1)
    if low.shape != high.shape or not (np.isfinite(low).all() and np.isfinite(high).all() and (low < high).all()):
        raise ForeignModelError(f"{path}: the action box must be finite with low < high (got {low} .. {high})")
    return low, high
