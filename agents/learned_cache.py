"""The cache of learned attacks (Robust Sarsa's Q, the learned adversary): safetensors weights and
a JSON sidecar naming the victim's weight hash, the budget, the config and the training command.
A model is reused only when all of them match, and loaded only for the victim it was trained on
and when its bytes match their recorded hash (no pickle anywhere)."""

from __future__ import annotations

import contextlib
import hashlib
import json
from pathlib import Path

from common.atomic_io import atomic_write_bytes, atomic_write_json


def read_sidecar(side: Path) -> dict:
    """A cached model's sidecar: a regular file of bounded size and depth, else ValueError."""
    from common.files import UnreadableFile, loads_bounded, read_bytes_checked

    try:
        doc = loads_bounded(read_bytes_checked(side, "learned attack", 1 << 20).decode("utf-8"), str(side))
    except (UnreadableFile, UnicodeDecodeError) as e:
        raise ValueError(str(e)) from None
    except ValueError as e:  # json's own error names no file
        raise ValueError(f"{side} is not a learned-attack sidecar (not JSON: {' '.join(str(e).split())[:80]})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{side} is not a learned-attack sidecar")
    return doc


def matches(side: Path, fmt: str, victim_sha: str, eps: float, config: dict) -> bool:
    try:
        doc = read_sidecar(side)
    except (OSError, ValueError):
        return False
    same_config = doc.get("config") == json.loads(json.dumps(config))  # tuples come back as lists
    return doc.get("format") == fmt and doc.get("victim_weights_sha256") == victim_sha and doc.get("eps") == eps \
        and same_config  # fmt: skip


def save(side: Path, blob: bytes, fmt: str, victim_sha: str, victim_path, eps: float, config: dict,
         command: str) -> None:  # fmt: skip
    side.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(side.with_suffix(".safetensors"), blob)
    atomic_write_json(side, {"format": fmt, "victim_weights_sha256": victim_sha, "victim": str(victim_path),
                             "eps": eps, "config": config, "weights_sha256": hashlib.sha256(blob).hexdigest(),
                             "command": command})  # fmt: skip


def verified_weights(side: Path, fmt: str, victim, what: str) -> tuple[dict, dict]:
    """(sidecar, tensors) of a cached model of `victim`, or ValueError naming why not."""
    from safetensors.torch import load as st_load

    from common.files import UnreadableFile, read_bytes_checked

    doc = read_sidecar(Path(side))
    if doc.get("format") != fmt or doc.get("victim_weights_sha256") != victim.meta["weights_sha256"]:
        raise ValueError(f"{side} is not a {what} of this victim")
    try:
        blob = read_bytes_checked(Path(side).with_suffix(".safetensors"), f"{what} weights", 64 << 20)
    except UnreadableFile as e:
        raise ValueError(str(e)) from None
    if hashlib.sha256(blob).hexdigest() != doc.get("weights_sha256"):
        raise ValueError(f"{side}: the weights do not match their recorded hash")
    try:
        tensors = st_load(blob)
    except Exception as e:  # safetensors' own error type for a damaged header or body
        raise ValueError(f"{side}: the weights are not a safetensors file ({' '.join(str(e).split())[:120]})") from None
    return doc, tensors


def hidden_sizes(doc: dict, side) -> tuple[int, ...]:
    """The hidden layer sizes a sidecar's config names: 1..8 layers of 1..4096 units (checked before
    anything is allocated: a tampered size would otherwise build a network of any size)."""
    hidden = (doc.get("config") or {}).get("hidden") if isinstance(doc.get("config"), dict) else None
    if not (isinstance(hidden, list) and 1 <= len(hidden) <= 8 and
            all(isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= 4096 for h in hidden)):  # fmt: skip
        raise ValueError(f"{side}: its config's hidden sizes are not 1..8 layers of 1..4096 units")
    return tuple(hidden)


def load_checked(side, fmt: str, victim, what: str, build):
    """The cached model of `victim` built by `build(sidecar)` (a module with `.body`) with the
    cached weights, in eval mode; ValueError (one line, naming the file) unless the weights' names,
    shapes and dtypes are exactly the model's and every value is finite."""
    import torch

    doc, tensors = verified_weights(Path(side), fmt, victim, what)
    with torch.random.fork_rng():
        model = build(doc)
    want = model.body.state_dict()
    if set(tensors) != set(want):
        odd = sorted(set(tensors) ^ set(want))
        raise ValueError(f"{side}: its tensors ({', '.join(odd[:3])}{', ...' if len(odd) > 3 else ''}) are not a {what}'s")
    for name, t in tensors.items():
        if t.shape != want[name].shape or t.dtype != want[name].dtype:
            raise ValueError(f"{side}: tensor {name} is {t.dtype} {tuple(t.shape)}, a {what} has "
                             f"{want[name].dtype} {tuple(want[name].shape)}")  # fmt: skip
        if not torch.isfinite(t).all():
            raise ValueError(f"{side}: tensor {name} holds a value that is not finite")
    model.body.load_state_dict(tensors)
    return model.eval()


@contextlib.contextmanager
def isolated(seed: int):
    """Train a learned attack single-threaded (same config, same model, whatever the machine's
    core count) on a private, seeded copy of torch's global stream; the caller's thread count
    and stream are restored."""
    import torch

    from common.torch_threads import single_threaded

    with single_threaded(), torch.random.fork_rng():
        torch.manual_seed(seed)
        yield


def config_digest(cfg) -> str:
    """12 hex digits naming a training config (a dataclass) in its cache file name."""
    from dataclasses import asdict

    return hashlib.sha256(json.dumps(asdict(cfg), sort_keys=True).encode()).hexdigest()[:12]


# a learned attack trains on rows seeded from here (each row s + i), far from every evaluation
# seed range of this toolkit (certify attack / report / compare / monitor: all below 10^7), so
# its training episodes are never the episodes it is then measured on
TRAIN_SEED = 11_000_003


def training_env(env_config, cfg):
    """The env a learned attack trains on: the victim's, at the density and spoofing mode the
    config names (`density`, `faithful`: None keeps the victim's; the suite sets its own)."""
    density, faithful = getattr(cfg, "density", None), getattr(cfg, "faithful", None)
    if callable(env_config) or (density is None and faithful is None):
        return env_config
    over = {"num_obstacles": density} if density is not None else {}
    if faithful is not None:
        over["spoof_planner"] = faithful
    return type(env_config).from_dict({**env_config.to_dict(), **over})


def cached(victim_path, eps: float, cache: Path, cfg, fmt: str, prefix: str, train, progress: bool = False) -> Path:
    """The sidecar of the cached model for (victim weights, eps, cfg), training it with
    `train(victim, env_config, eps, cfg, progress)` (a module with `.body`) if absent."""
    from dataclasses import asdict

    from safetensors.torch import save as st_save

    from .checkpoint import load_policy

    victim = load_policy(victim_path)
    sha = victim.meta["weights_sha256"]
    side = Path(cache) / f"{prefix}-{sha[:16]}-eps{eps:g}-{config_digest(cfg)}.json"
    if side.is_file() and matches(side, fmt, sha, eps, asdict(cfg)):
        return side
    model = train(victim, training_env(victim.env_config, cfg), eps, cfg, progress)
    blob = st_save({k: v.contiguous() for k, v in model.body.state_dict().items()})
    save(side, blob, fmt, sha, victim_path, eps, asdict(cfg), f"{train.__module__}.cached({str(victim_path)!r}, "
         f"eps={eps:g})")  # fmt: skip
    return side


def vector_env(env, n: int):
    """The batched env a learned attack trains on: the UAV env of an EnvConfig, or `env(n)` for a
    factory (a foreign policy's Gymnasium env: certify.foreign.gym_env.env_factory)."""
    if callable(env):
        return env(n)
    from envs.vector_env import UAVDeconflictionVectorEnv

    return UAVDeconflictionVectorEnv(n, config=env)


def action_box(victim) -> tuple:
    """The victim's action bounds: [-1, 1] for this toolkit's policies, the env's box for a foreign one."""
    return getattr(victim, "low", -1.0), getattr(victim, "high", 1.0)

