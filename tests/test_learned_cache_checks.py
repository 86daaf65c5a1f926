"""A cached learned attack is checked whole before it is used: its sidecar, its bytes against
their hash, its tensors' names, shapes and dtypes against the model, every value finite, its
hidden sizes bounded. A tampered entry is one ValueError naming the file (the CLI's one line,
status 2), never a traceback and never a NaN attack."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from safetensors.torch import save as st_save

from agents import learned_adversary as la
from agents import learned_cache
from agents.checkpoint import load_policy
from agents.networks import Actor
from certify.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DDPG = ROOT / "policies" / "ddpg"


@pytest.fixture(scope="module")
def victim():
    return load_policy(DDPG)


def _entry(folder: Path, victim, tensors=None, cfg=None) -> Path:
    """A cache entry as `learned_cache.cached` names and writes it (the default config, or `cfg`),
    with untrained weights."""
    cfg = cfg if cfg is not None else la.AdversaryConfig()
    d = victim.actor.obs_dim
    if tensors is None:
        torch.manual_seed(0)
        tensors = Actor(d, d, cfg.hidden, victim.normalizer).body.state_dict()
    blob = st_save({k: v.contiguous() for k, v in tensors.items()})
    sha = victim.meta["weights_sha256"]
    side = folder / f"adversary-{sha[:16]}-eps1-{learned_cache.config_digest(cfg)}.json"
    learned_cache.save(side, blob, la.FORMAT, sha, DDPG, 1.0, asdict(cfg), "test")
    return side


def _rehash(side: Path) -> None:
    doc = json.loads(side.read_text())
    doc["weights_sha256"] = hashlib.sha256(side.with_suffix(".safetensors").read_bytes()).hexdigest()
    side.write_text(json.dumps(doc))


def _tensors(victim, **change):
    torch.manual_seed(0)
    d = victim.actor.obs_dim
    t = dict(Actor(d, d, la.AdversaryConfig().hidden, victim.normalizer).body.state_dict())
    t.update(change)
    return t


def _nan(victim):
    t = _tensors(victim)
    k = next(iter(t))
    t[k] = t[k].clone()
    t[k].view(-1)[0] = float("nan")
    return t


def _flip(side):
    w = side.with_suffix(".safetensors")
    b = bytearray(w.read_bytes())
    b[-5] ^= 0xFF
    w.write_bytes(bytes(b))


def _truncate(side, rehash=False):
    w = side.with_suffix(".safetensors")
    w.write_bytes(w.read_bytes()[:40])
    if rehash:
        _rehash(side)


def _edit(side, **fields):
    doc = json.loads(side.read_text())
    for k, v in fields.items():
        if k == "hidden":
            doc["config"]["hidden"] = v
        else:
            doc[k] = v
    side.write_text(json.dumps(doc))


def _fifo(side):
    w = side.with_suffix(".safetensors")
    w.unlink()
    os.mkfifo(w)


def _dev_zero(side):
    w = side.with_suffix(".safetensors")
    w.unlink()
    os.symlink("/dev/zero", w)


TAMPERS = {
    "NaN weights, digest recomputed": (lambda v: _nan(v), None, "not finite"),
    "a flipped byte": (None, _flip, "recorded hash"),
    "truncated weights": (None, _truncate, "recorded hash"),
    "truncated weights, digest recomputed": (None, lambda s: _truncate(s, True), "not a safetensors file"),
    "a non-string hash": (None, lambda s: _edit(s, weights_sha256=12), "recorded hash"),
    "a FIFO for weights": (None, _fifo, "FIFO"),
    "/dev/zero for weights": (None, _dev_zero, "device"),
    "missing weights": (None, lambda s: s.with_suffix(".safetensors").unlink(), "not found"),
    "wrong shapes, digest recomputed": (lambda v: _tensors(v, **{"0.weight": torch.zeros(3, 3)}), None, "tensor 0.weight"),
    "an extra tensor, digest recomputed": (lambda v: _tensors(v, extra=torch.zeros(2)), None, "extra"),
    "a missing tensor, digest recomputed": (lambda v: {k: t for k, t in _tensors(v).items() if k != "0.bias"}, None,
                                            "0.bias"),
    "float64 weights, digest recomputed": (lambda v: {k: t.double() for k, t in _tensors(v).items()}, None, "float64"),
    "a giant hidden size": (None, lambda s: _edit(s, hidden=[10**9, 10**9]), "hidden sizes"),
    "a hidden size that is a string": (None, lambda s: _edit(s, hidden="64"), "hidden sizes"),
    "a sidecar that is a list": (None, lambda s: s.write_text("[1, 2]"), "not a learned-attack sidecar"),
    "a sidecar that is not JSON": (None, lambda s: s.write_text("{nope"), "not a learned-attack sidecar"),
}


@pytest.mark.parametrize("name", list(TAMPERS))
def test_a_tampered_cache_entry_is_one_value_error_naming_the_file(tmp_path, victim, name):
    tensors, after, needle = TAMPERS[name]
    side = _entry(tmp_path, victim, tensors=tensors(victim) if tensors else None)
    if after:
        after(side)
    elif tensors:
        _rehash(side)
    with pytest.raises(ValueError, match=needle) as e:
        la.load(side, victim)
    assert "\n" not in str(e.value)


def test_an_untampered_entry_loads_and_equals_its_weights(tmp_path, victim):
    side = _entry(tmp_path, victim)
    model = la.load(side, victim)
    assert all(torch.equal(model.body.state_dict()[k], v) for k, v in _tensors(victim).items())


def test_the_cli_refuses_a_tampered_cache_entry_in_one_line(tmp_path, victim, capsys):
    cache = tmp_path / "cache"
    # the config `certify attack` trains with: its --density (1 by default) and the faithful mode
    side = _entry(cache, victim, tensors=_nan(victim), cfg=la.AdversaryConfig(density=1, faithful=True))
    _rehash(side)
    from common.outputs import OUTPUT_MARKER

    (cache / OUTPUT_MARKER).write_text(json.dumps({"format": "certify-rl/output", "kind": "adversaries",
                                                   "files": sorted(p.name for p in cache.iterdir())}))  # fmt: skip
    code = main(["attack", "--policy", str(DDPG), "--threats", "adversary", "--budget", "1", "--episodes", "2",
                 "--adversary-cache", str(cache), "--quiet", "--out", str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("certify: error: --adversary-cache") and "not finite" in err, err
    assert err.count("\n") == 1 and not (tmp_path / "o").exists()
