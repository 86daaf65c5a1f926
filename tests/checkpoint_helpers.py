"""What the checkpoint pins share (tests/test_pin_checkpoint*.py; the saved policy is conftest.py's
`saved` fixture): a rewrite of a pair that stays consistent while lying, its tensors, and a
training-state tree with every stored type."""

from __future__ import annotations

import json

import numpy as np
import torch
from safetensors.torch import save as st_save

from agents import checkpoint as ck


def resave(path, tensors=None, **meta_changes):
    """Rewrite the pair with other tensors and/or sidecar fields, the digest recomputed (a
    consistent pair that lies about its contents)."""
    weights, side = path.with_suffix(".safetensors"), path.with_suffix(".json")
    meta = json.loads(side.read_text())
    if tensors is not None:
        blob = st_save(tensors)
        weights.write_bytes(blob)
        meta["weights_sha256"], meta["weights_size"] = ck.sha256(blob), len(blob)
    meta.update(meta_changes)
    side.write_text(json.dumps(meta))


def tensors_of(path):
    from safetensors.torch import load

    return dict(load(path.with_suffix(".safetensors").read_bytes()))


def state_tree():
    return {"step": 7, "ratio": float("inf"), "nan": float("nan"), "pair": (1, 2.5), "flag": True, "none": None,
            "np": np.float32(1.5), "arr": np.arange(6, dtype=np.float32).reshape(2, 3), "t": torch.ones(2, 2),
            "opt": {"state": {"0": {"m": torch.zeros(3)}}, "param_groups": [{"lr": 0.1}]}}  # fmt: skip
