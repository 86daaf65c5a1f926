"""Checkpoints: safetensors weights plus a JSON sidecar. Nothing is ever unpickled.

A policy checkpoint is `NAME.safetensors` (tensors `<module>.<param>`) beside `NAME.json`:
    format, version, algorithm, variant, alpha, obs_dim, act_dim, hidden, modules,
    normalizer {mean, std, count, m, m2}, env_config, seed, command, stage_eps, created.
Loading checks the sidecar's fields, every tensor's name, shape, dtype and finiteness against
the architecture the sidecar declares, and refuses anything else with `CheckpointError` (one
line). Writes are atomic (temp file, then rename), the weights before the sidecar; the sidecar
records the weights' SHA-256 and size, so a pair from two different saves (a kill between the two
renames) or a flipped bit is refused at load. Files are read only if they are regular files of a
bounded size (never a FIFO or a device), and every sidecar field is type- and range-checked
(`agents.sidecar_schema`) before any network is built.

Training state for `--resume` (target networks, optimizer moments, replay contents, generator
states) is stored the same way: tensors in safetensors, everything else in JSON.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.numpy import load as np_load_bytes
from safetensors.numpy import save as np_save_bytes
from safetensors.torch import load as torch_load_bytes
from safetensors.torch import save as torch_save_bytes

from common.atomic_io import atomic_write_bytes, atomic_write_text
from common.files import MiB, UnreadableFile, loads_bounded, read_bytes_checked
from common.run_dir import LEGACY_STATE_TENSORS, STATE_TENSORS, state_tensor_files
from envs import ConfigError, EnvConfig

from .networks import Actor, Critic, Normalizer
from .sidecar_schema import SchemaError, check_policy_sidecar

FORMAT = "certify-rl/policy"
STATE_FORMAT = "certify-rl/train-state"
VERSION = 2  # 2: the sidecar records weights_sha256 and weights_size
MODULE_KINDS = {"actor": Actor, "adversary": Actor, "critic": Critic}
MAX_SIDECAR = 16 * MiB
MAX_WEIGHTS = 1024 * MiB
MAX_STATE = 4096 * MiB  # replay buffers are large


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class CheckpointError(ValueError):
    """A file that is not a valid checkpoint of this toolkit (message: one line)."""


@dataclass
class PolicyBundle:
    """The modules of a trained policy (sharing one frozen normalizer) and its sidecar."""

    meta: dict[str, Any]
    modules: dict[str, torch.nn.Module]
    normalizer: Normalizer
    env_config: EnvConfig = field(default_factory=EnvConfig)

    @property
    def actor(self) -> Actor:
        return self.modules["actor"]

    @property
    def critic(self) -> Critic:
        return self.modules["critic"]


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    if p.is_dir():
        p = p / "policy.safetensors"
    if p.suffix != ".safetensors":  # the sidecar's name (.json) or any other spelling
        p = p.with_suffix(".safetensors")
    return p, p.with_suffix(".json")


def checkpoint_files(path: str | Path) -> list[Path]:
    """The files a checkpoint at `path` (its .safetensors, its .json or their folder) consists of."""
    return list(_paths(path))


def build_modules(meta: dict, normalizer: Normalizer) -> dict[str, torch.nn.Module]:
    obs_dim, act_dim, hidden = meta["obs_dim"], meta["act_dim"], tuple(meta["hidden"])
    return {name: MODULE_KINDS[name](obs_dim, act_dim, hidden, normalizer) for name in meta["modules"]}


def _module_tensors(modules: dict[str, torch.nn.Module]) -> dict[str, torch.Tensor]:
    out = {}
    for name, m in modules.items():
        for k, v in m.state_dict().items():
            if k.startswith("normalizer."):
                continue  # stored once, in the sidecar
            out[f"{name}.{k}"] = v.detach().contiguous().clone()
    return out


def save_policy(
    path: str | Path,
    modules: dict[str, torch.nn.Module],
    normalizer: Normalizer,
    meta: dict[str, Any],
    env_config: EnvConfig,
) -> Path:
    """Write `modules` and the sidecar built from `meta` (algorithm, seed, command, ...)."""
    weights, sidecar = _paths(path)
    first = next(iter(modules.values()))
    full = {
        "format": FORMAT,
        "version": VERSION,
        "obs_dim": first.obs_dim,
        "act_dim": first.act_dim,
        "hidden": list(first.hidden),
        "modules": list(modules),
        "normalizer": {
            "mean": normalizer.mean.tolist(),
            "std": normalizer.std.tolist(),
            **normalizer.stats(),
        },
        "env_config": env_config.to_dict(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        **meta,
    }
    for key in ("algorithm", "seed"):
        if key not in full:
            raise ValueError(f"policy metadata needs {key!r}")
    blob = torch_save_bytes(_module_tensors(modules), metadata={"format": FORMAT})
    full["weights_sha256"], full["weights_size"] = sha256(blob), len(blob)
    atomic_write_bytes(weights, blob)
    atomic_write_text(sidecar, json.dumps(full, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return weights


def _read_json(path: Path, what: str, max_depth: int = 64) -> dict:
    try:
        text = read_bytes_checked(path, f"{what} sidecar", MAX_SIDECAR).decode("utf-8")
    except UnreadableFile as e:
        raise CheckpointError(str(e)) from None
    except UnicodeDecodeError:
        raise CheckpointError(f"{what} sidecar {path} is not UTF-8 text") from None
    try:
        data = loads_bounded(text, f"{what} sidecar {path}", max_depth)
    except UnreadableFile as e:
        raise CheckpointError(str(e)) from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{what} sidecar {path} is not valid JSON ({e.msg}, line {e.lineno})") from None
    except RecursionError:
        raise CheckpointError(f"{what} sidecar {path} is nested too deeply") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{what} sidecar {path} is not a JSON object")
    return data


def _read_safetensors(path: Path, what: str, numpy: bool = False, digest: tuple[str, int] | None = None,
                      max_bytes: int = MAX_WEIGHTS) -> dict:
    """Read and parse a safetensors file; with `digest` = (sha256, size), verify it first."""
    try:
        blob = read_bytes_checked(path, f"{what} weights", max_bytes)
    except UnreadableFile as e:
        raise CheckpointError(str(e)) from None
    if digest is not None and (len(blob) != digest[1] or sha256(blob) != digest[0]):
        raise CheckpointError(f"{path} does not match the SHA-256 and size its sidecar records "
                              "(files from two different saves, or a corrupted file)")  # fmt: skip
    try:
        return np_load_bytes(blob) if numpy else torch_load_bytes(blob)
    except (SafetensorError, ValueError, RuntimeError, OSError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(f"{path} is not a valid safetensors file ({first})") from None


def _check_finite(name: str, t: torch.Tensor, path: Path) -> None:
    if not torch.isfinite(t).all():
        raise CheckpointError(f"{path}: tensor {name!r} holds NaN or inf")


def load_policy(path: str | Path) -> PolicyBundle:
    """Load and validate a policy checkpoint (a .safetensors file, its .json, or their folder)."""
    weights, sidecar = _paths(path)
    if not weights.exists() and not sidecar.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    meta = _read_json(sidecar, "policy")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{sidecar} is not a {FORMAT} sidecar (format={str(meta.get('format'))[:40]!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{sidecar}: unsupported checkpoint version {str(meta.get('version'))[:20]!r} "
                              f"(this toolkit reads version {VERSION})")  # fmt: skip
    try:
        check_policy_sidecar(meta, MODULE_KINDS)
    except SchemaError as e:
        raise CheckpointError(f"{sidecar}: {e}") from None
    try:
        obs_dim, act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
        hidden = [int(h) for h in meta["hidden"]]
        names = list(meta["modules"])
        norm = meta["normalizer"]
        mean = torch.tensor(norm["mean"], dtype=torch.float32)
        std = torch.tensor(norm["std"], dtype=torch.float32)
        env_cfg = EnvConfig.from_dict(meta["env_config"])
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, ConfigError):
            raise CheckpointError(f"{sidecar}: bad env_config: {e}") from None
        raise CheckpointError(f"{sidecar}: missing or malformed field ({type(e).__name__}: {e})") from None
    if not names or any(n not in MODULE_KINDS for n in names) or "actor" not in names:
        raise CheckpointError(f"{sidecar}: modules must include 'actor' and name only {sorted(MODULE_KINDS)}")
    if obs_dim != env_cfg.obs_dim or act_dim != 3 or not hidden or min(hidden) < 1:
        raise CheckpointError(f"{sidecar}: dimensions obs={obs_dim} act={act_dim} hidden={hidden} do not fit")
    if mean.shape != (obs_dim,) or std.shape != (obs_dim,):
        raise CheckpointError(f"{sidecar}: normalizer statistics must have {obs_dim} entries")
    if not (torch.isfinite(mean).all() and torch.isfinite(std).all() and (std > 0).all()):
        raise CheckpointError(f"{sidecar}: normalizer statistics must be finite with std > 0")
    tensors = _read_safetensors(weights, "policy", digest=(meta["weights_sha256"], meta["weights_size"]))
    normalizer = Normalizer(obs_dim)
    normalizer.mean.copy_(mean)
    normalizer.std.copy_(std)
    if "count" in norm:
        normalizer.load_stats(norm)
    normalizer.frozen = True
    with torch.random.fork_rng():  # the fresh layers' initialisation, overwritten below, must not
        modules = build_modules(meta, normalizer)  # consume the caller's global RNG: loading is no draw
    expected = _module_tensors(modules)
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise CheckpointError(
            f"{weights}: tensors do not match the architecture (missing {missing[:3]}, extra {extra[:3]})"
        )
    for name, ref in expected.items():
        t = tensors[name]
        if t.shape != ref.shape or t.dtype != ref.dtype:
            raise CheckpointError(
                f"{weights}: tensor {name!r} has shape {tuple(t.shape)} {t.dtype}, expected {tuple(ref.shape)} {ref.dtype}"
            )
        _check_finite(name, t, weights)
    for mname, m in modules.items():
        sd = {k[len(mname) + 1 :]: v for k, v in tensors.items() if k.startswith(mname + ".")}
        sd.update({f"normalizer.{k}": v for k, v in normalizer.state_dict().items()})
        m.load_state_dict(sd)
        m.eval()
    return PolicyBundle(meta=meta, modules=modules, normalizer=normalizer, env_config=env_cfg)


# -- training state -------------------------------------------------------------------------


def _flatten(obj: Any, prefix: str, tensors: dict[str, np.ndarray]) -> Any:
    """Replace tensors/arrays in a nested structure by references; collect them in `tensors`."""
    if isinstance(obj, torch.Tensor | np.ndarray):
        key = prefix
        arr = obj.detach().cpu().numpy() if isinstance(obj, torch.Tensor) else obj
        tensors[key] = np.ascontiguousarray(arr)
        return {"__tensor__": key, "torch": isinstance(obj, torch.Tensor)}
    if isinstance(obj, dict):
        return {"__dict__": [[_flatten(k, f"{prefix}.k{i}", tensors), _flatten(v, f"{prefix}.{i}", tensors)]
                             for i, (k, v) in enumerate(obj.items())]}  # fmt: skip
    if isinstance(obj, list | tuple):
        return {"__list__": [_flatten(v, f"{prefix}.{i}", tensors) for i, v in enumerate(obj)]}
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"__float__": repr(obj)}
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if isinstance(obj, np.integer | np.floating | np.bool_):
        return obj.item()
    raise TypeError(f"cannot store {type(obj).__name__} in a training state")


def _unflatten(obj: Any, tensors: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, dict):
        if "__tensor__" in obj:
            arr = tensors[obj["__tensor__"]]
            return torch.from_numpy(arr.copy()) if obj.get("torch") else arr.copy()
        if "__dict__" in obj:
            return {_unflatten(k, tensors): _unflatten(v, tensors) for k, v in obj["__dict__"]}
        if "__list__" in obj:
            return [_unflatten(v, tensors) for v in obj["__list__"]]
        if "__float__" in obj:
            return float(obj["__float__"])
        raise CheckpointError("malformed training state entry")
    return obj


def optimizer_state(sd: dict) -> dict:
    """An optimizer's state dict as saved in a training state, with the integer parameter keys
    that the JSON tree turned into strings restored (nested for SGLD's "sgld"/"base")."""
    out = dict(sd)
    if "state" in out and isinstance(out["state"], dict):
        out["state"] = {int(k) if isinstance(k, str) and k.isdigit() else k: v for k, v in out["state"].items()}
    for k in ("sgld", "base"):
        if k in out:
            out[k] = optimizer_state(out[k])
    return out


def save_train_state(directory: str | Path, state: dict[str, Any]) -> None:
    """Write a nested dict of tensors, arrays and JSON values as train_state.json and the tensors
    file it names. The tensors go to a new file named by their hash before the JSON is replaced, and
    the old file is removed only after: a kill at any instant leaves a JSON whose tensors exist."""
    d = Path(directory)
    tensors: dict[str, np.ndarray] = {}
    tree = _flatten(state, "s", tensors)
    blob = np_save_bytes(tensors)
    digest = sha256(blob)
    name = f"train_state.{digest[:16]}.safetensors"
    atomic_write_bytes(d / name, blob)
    doc = {"format": STATE_FORMAT, "version": VERSION, "tree": tree, "tensors_sha256": digest,
           "tensors_size": len(blob), "tensors_file": name}  # fmt: skip
    atomic_write_text(d / "train_state.json", json.dumps(doc, allow_nan=False) + "\n")
    for old in state_tensor_files(d):
        if old.name != name:
            old.unlink(missing_ok=True)


def load_train_state(directory: str | Path) -> dict[str, Any]:
    d = Path(directory)
    doc = _read_json(d / "train_state.json", "training-state", max_depth=400)
    if doc.get("format") != STATE_FORMAT or doc.get("version") != VERSION:
        raise CheckpointError(f"{d / 'train_state.json'} is not a {STATE_FORMAT} v{VERSION} file")
    digest = (doc.get("tensors_sha256"), doc.get("tensors_size"))
    if not isinstance(digest[0], str) or not isinstance(digest[1], int):
        raise CheckpointError(f"{d / 'train_state.json'}: tensors_sha256 / tensors_size missing")
    name = doc.get("tensors_file", LEGACY_STATE_TENSORS)
    if not isinstance(name, str) or not (STATE_TENSORS.match(name) or name == LEGACY_STATE_TENSORS):
        raise CheckpointError(f"{d / 'train_state.json'}: tensors_file must name a train_state.<hash>.safetensors file")
    tensors = _read_safetensors(d / name, "training-state", numpy=True, digest=digest, max_bytes=MAX_STATE)
    try:
        state = _unflatten(doc["tree"], tensors)
    except KeyError as e:
        raise CheckpointError(f"{d}: training state references a missing tensor {e}") from None
    except (TypeError, ValueError, AttributeError, RecursionError):
        raise CheckpointError(f"{d / 'train_state.json'}: malformed training-state tree") from None
    for k, v in tensors.items():
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            raise CheckpointError(f"{d}: training-state tensor {k!r} holds NaN or inf")
    return state
