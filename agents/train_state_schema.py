"""Checks of a loaded training state against the trainer that will resume from it.

Everything is checked before the first field is applied, so a refused state leaves the trainer as
it was, and the error names the field (`train state: modules.critic.body.0.weight has shape ...`).
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, fields
from typing import Any

import numpy as np
import torch

from .checkpoint import CheckpointError
from .replay import ReplayBuffer


def _fail(field: str, msg: str) -> CheckpointError:
    return CheckpointError(f"train state: {field} {msg}")


def _get(d: Any, key: str, kind: type | tuple, field: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise _fail(f"{field}{key}", "is missing")
    v = d[key]
    if not isinstance(v, kind) or (isinstance(v, bool) and kind in (int, float, (int, float))):
        raise _fail(f"{field}{key}", f"must be {getattr(kind, '__name__', kind)}, got {type(v).__name__}")
    return v


def check_same_tensors(saved: dict, live: dict[str, torch.Tensor], field: str) -> None:
    missing = sorted(set(live) - set(saved))
    extra = sorted(set(saved) - set(live))
    if missing or extra:
        raise _fail(field, f"does not match the networks (missing {missing[:3]}, extra {extra[:3]})")
    for k, ref in live.items():
        t = saved[k]
        if not isinstance(t, torch.Tensor) or t.shape != ref.shape or t.dtype != ref.dtype:
            got = f"{tuple(t.shape)} {t.dtype}" if isinstance(t, torch.Tensor) else type(t).__name__
            raise _fail(f"{field}.{k}", f"is {got}, expected {tuple(ref.shape)} {ref.dtype}")


def check_optimizer(saved: Any, opt: torch.optim.Optimizer, field: str) -> None:
    if not isinstance(saved, dict):
        raise _fail(field, "must be an optimizer state")
    if "base" in saved or "sgld" in saved:  # PreconditionedSGLD wraps a base optimizer
        for k in ("base", "sgld"):
            if k in saved and hasattr(opt, k):
                check_optimizer(saved[k], getattr(opt, k), f"{field}.{k}")
        return
    groups = _get(saved, "param_groups", list, f"{field}.")
    state = _get(saved, "state", dict, f"{field}.")
    live = opt.param_groups
    if len(groups) != len(live):
        raise _fail(f"{field}.param_groups", f"has {len(groups)} groups, expected {len(live)}")
    for gi, (g, lg) in enumerate(zip(groups, live, strict=True)):
        ids = _get(g, "params", list, f"{field}.param_groups[{gi}].")
        if len(ids) != len(lg["params"]):
            raise _fail(f"{field}.param_groups[{gi}].params", f"has {len(ids)} entries, expected {len(lg['params'])}")
        for pid, p in zip(ids, lg["params"], strict=True):
            entry = state.get(pid, state.get(str(pid)))
            if entry is None:
                continue
            if not isinstance(entry, dict):
                raise _fail(f"{field}.state[{pid}]", "must be a mapping")
            for name, v in entry.items():
                if isinstance(v, torch.Tensor) and v.numel() > 1 and v.shape != p.shape:  # not the step count
                    raise _fail(f"{field}.state[{pid}].{name}", f"has shape {tuple(v.shape)}, expected {tuple(p.shape)}")


def check_train_state(st: Any, trainer) -> None:
    """Raise CheckpointError unless `st` can resume `trainer` (same algorithm and configs)."""
    if not isinstance(st, dict):
        raise _fail("", "is not a mapping")
    alg = _get(st, "algorithm", str, "")
    if alg != trainer.algorithm:
        raise CheckpointError(f"{trainer.out} holds a {alg} run, not {trainer.algorithm}; --resume needs the same algorithm")
    for key, live, cfg in (("algo_config", asdict(trainer.algo_cfg), trainer.algo_cfg),
                           ("train_config", asdict(trainer.cfg), trainer.cfg)):  # fmt: skip
        # a field added after the run was saved takes its default (the behaviour the run had)
        added = {f.name: f.default for f in fields(cfg) if f.default is not MISSING}
        saved = {**added, **_get(st, key, dict, "")}
        diff = sorted(k for k in set(saved) | set(live) if _norm(saved.get(k)) != _norm(live.get(k)))
        if diff:
            k = diff[0]
            raise CheckpointError(f"--resume: the run in {trainer.out} was trained with {key}.{k} = "
                                  f"{saved.get(k)!r}, this command asks for {live.get(k)!r} (another preset, "
                                  "algorithm option or seed?)")  # fmt: skip
    modules = _get(st, "modules", dict, "")
    for k, m in trainer.learner.state_modules().items():
        check_same_tensors(_get(modules, k, dict, "modules."), m.state_dict(), f"modules.{k}")
    opts = _get(st, "optimizers", dict, "")
    for k, o in trainer.learner.optimizers().items():
        check_optimizer(_get(opts, k, dict, "optimizers."), o, f"optimizers.{k}")
    rep = _get(st, "replay", dict, "")
    buf = trainer.buffer
    n = None
    for f in ReplayBuffer.FIELDS:
        a = _get(rep, f, np.ndarray, "replay.")
        ref = getattr(buf, f)
        if a.shape[1:] != ref.shape[1:] or a.dtype != ref.dtype or a.shape[0] > buf.capacity:
            raise _fail(f"replay.{f}", f"is {a.shape} {a.dtype}, expected (<= {buf.capacity}, *{ref.shape[1:]}) {ref.dtype}")
        if n is not None and a.shape[0] != n:
            raise _fail(f"replay.{f}", "has another length than replay.obs")
        n = a.shape[0]
    pos = _get(rep, "pos", int, "replay.")
    if not 0 <= pos < buf.capacity:
        raise _fail("replay.pos", f"must be in 0..{buf.capacity - 1}, got {pos}")
    norm = _get(st, "normalizer", dict, "")
    _get(norm, "count", (int, float), "normalizer.")
    for k in ("m", "m2"):
        v = _get(norm, k, list, "normalizer.")
        if len(v) != trainer.env_cfg.obs_dim or not all(isinstance(x, int | float) for x in v):
            raise _fail(f"normalizer.{k}", f"must hold {trainer.env_cfg.obs_dim} numbers")
    c = _get(st, "counters", dict, "")
    for k in ("step", "updates", "episodes"):
        if _get(c, k, int, "counters.") < 0:
            raise _fail(f"counters.{k}", "must be >= 0")
    _get(c, "wall", (int, float), "counters.")
    rng = _get(st, "rng", dict, "")
    _get(rng, "numpy", dict, "rng.")
    for k in ("torch", "torch_global"):
        t = _get(rng, k, torch.Tensor, "rng.")
        if t.dtype != torch.uint8 or t.shape != torch.get_rng_state().shape:
            raise _fail(f"rng.{k}", "is not a torch generator state")
    try:
        np.random.Generator(np.random.PCG64()).bit_generator.state = rng["numpy"]
    except (TypeError, ValueError, KeyError) as e:
        raise _fail("rng.numpy", f"is not a numpy PCG64 state ({e})") from None
    _get(st, "log", list, "")


def _norm(v: Any) -> Any:
    """JSON turns tuples into lists; compare them as equal."""
    if isinstance(v, tuple | list):
        return [_norm(x) for x in v]
    if isinstance(v, dict):
        return {k: _norm(x) for k, x in v.items()}
    return v
