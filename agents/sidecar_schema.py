"""Type and range checks of a policy sidecar, before anything is allocated or run.

Every size a file can set is bounded here (layer widths and depth, list lengths, string lengths),
so a hostile sidecar cannot make the loader allocate gigabytes or a report fail late on a field it
reads at the end. Errors name the field: `CheckpointError("policy.json: hidden[0] must be ...")`.
"""

from __future__ import annotations

import math
from typing import Any

MAX_WIDTH = 4096  # neurons per hidden layer
MAX_DEPTH = 8  # hidden layers
MAX_TEXT = 10_000  # characters of a free-text field (command lines)
MAX_STAGES = 1_000
ALGORITHMS = ("ddpg", "ar", "curad", "sa", "meta", "fixed", "verifiable")
VARIANTS = ("nr", "pr", "mne")


class SchemaError(ValueError):
    """A field of the sidecar with the wrong type or range; the message names it."""


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_num(v: Any) -> bool:
    return (isinstance(v, int | float)) and not isinstance(v, bool) and math.isfinite(v)


def int_field(d: dict, key: str, lo: int, hi: int, where: str = "") -> int:
    v = d.get(key)
    if not is_int(v) or not lo <= v <= hi:
        raise SchemaError(f"{where}{key} must be an integer in {lo}..{hi}, got {_short(v)}")
    return v


def num_field(d: dict, key: str, lo: float, hi: float, where: str = "", optional: bool = False) -> float | None:
    v = d.get(key)
    if v is None and optional:
        return None
    if not is_num(v) or not lo <= v <= hi:
        raise SchemaError(f"{where}{key} must be a finite number in [{lo:g}, {hi:g}], got {_short(v)}")
    return float(v)


def text_field(d: dict, key: str, where: str = "", optional: bool = True) -> str | None:
    v = d.get(key)
    if v is None and optional:
        return None
    if not isinstance(v, str) or len(v) > MAX_TEXT:
        raise SchemaError(f"{where}{key} must be a string of at most {MAX_TEXT} characters, got {_short(v)}")
    return v


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def number_list(v: Any, name: str, length: int) -> list[float]:
    if not isinstance(v, list) or len(v) != length or not all(is_num(x) for x in v):
        raise SchemaError(f"{name} must be a list of {length} finite numbers")
    return [float(x) for x in v]


def check_policy_sidecar(meta: dict, module_kinds) -> None:
    """Validate every field the toolkit reads from a policy sidecar (raises SchemaError)."""
    alg = meta.get("algorithm")
    if alg not in ALGORITHMS:
        raise SchemaError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {_short(alg)}")
    if meta.get("variant") is not None and meta["variant"] not in VARIANTS:
        raise SchemaError(f"variant must be null or one of {', '.join(VARIANTS)}, got {_short(meta['variant'])}")
    num_field(meta, "alpha", 0.0, 1.0, optional=True)
    int_field(meta, "obs_dim", 1, 1000)
    int_field(meta, "act_dim", 1, 100)
    int_field(meta, "seed", 0, 2**63 - 1)
    hidden = meta.get("hidden")
    if not isinstance(hidden, list) or not 1 <= len(hidden) <= MAX_DEPTH:
        raise SchemaError(f"hidden must be a list of 1..{MAX_DEPTH} layer widths, got {_short(hidden)}")
    for i, h in enumerate(hidden):
        if not is_int(h) or not 1 <= h <= MAX_WIDTH:
            raise SchemaError(f"hidden[{i}] must be an integer in 1..{MAX_WIDTH}, got {_short(h)}")
    mods = meta.get("modules")
    if not isinstance(mods, list) or not mods or len(set(map(str, mods))) != len(mods) or \
            any(m not in module_kinds for m in mods) or "actor" not in mods:  # fmt: skip
        raise SchemaError(f"modules must be distinct names from {sorted(module_kinds)} including 'actor'")
    for key in ("command", "source_policy", "created"):
        text_field(meta, key)
    num_field(meta, "stage_eps", 0.0, 1000.0, optional=True)
    if meta.get("stage_log") is not None:
        check_stage_log(meta["stage_log"], "stage_log")
    for key in ("algo_config", "train_config", "curad_config", "env_config", "normalizer"):
        if key in meta and not isinstance(meta[key], dict):
            raise SchemaError(f"{key} must be a JSON object, got {_short(meta[key])}")
    algo = meta.get("algo_config") or {}
    num_field(algo, "gamma", 1e-6, 1.0 - 1e-9, "algo_config.", optional=True)
    norm = meta.get("normalizer")
    if not isinstance(norm, dict):
        raise SchemaError("normalizer must be a JSON object")
    n = meta["obs_dim"]
    number_list(norm.get("mean"), "normalizer.mean", n)
    std = number_list(norm.get("std"), "normalizer.std", n)
    if not all(s > 0 for s in std):
        raise SchemaError("normalizer.std must be positive")
    if "count" in norm:
        num_field(norm, "count", 0.0, 1e15, "normalizer.")
        number_list(norm.get("m"), "normalizer.m", n)
        number_list(norm.get("m2"), "normalizer.m2", n)
    size = meta.get("weights_size")
    if not is_int(size) or size < 0:
        raise SchemaError("weights_size must be a non-negative integer (sidecar of an older version?)")
    digest = meta.get("weights_sha256")
    if not isinstance(digest, str) or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
        raise SchemaError("weights_sha256 must be 64 lowercase hex digits (sidecar of an older version?)")


def check_stage_log(log: Any, name: str) -> None:
    """A curriculum stage log: a list of {stage, eps, beta, w1_loss, ...} with finite numbers."""
    if not isinstance(log, list) or len(log) > MAX_STAGES:
        raise SchemaError(f"{name} must be a list of at most {MAX_STAGES} stages")
    for i, e in enumerate(log):
        where = f"{name}[{i}]."
        if not isinstance(e, dict):
            raise SchemaError(f"{name}[{i}] must be a JSON object")
        int_field(e, "stage", 1, MAX_STAGES, where)
        num_field(e, "eps", 0.0, 1000.0, where)
        num_field(e, "beta", 0.0, 1e12, where)
        v = e.get("w1_loss")  # null: a stage that ran no update round
        if v is not None and not (isinstance(v, int | float) and not isinstance(v, bool)):
            raise SchemaError(f"{where}w1_loss must be a number or null, got {_short(v)}")
