"""NumpyPolicy: a row's action does not depend on the batch it is evaluated in (size or place),
so that an episode replayed alone flies what it flew in a batch (agents.networks.batch_invariant)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from agents.checkpoint import load_policy
from agents.networks import NumpyPolicy, batch_invariant

ROOT = Path(__file__).resolve().parents[1]


def test_a_rows_action_is_the_same_in_every_batch_size_and_place():
    actor = load_policy(ROOT / "policies" / "ddpg").actor
    policy = NumpyPolicy(actor)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40, 9)).astype(np.float32)
    ref = policy(np.concatenate([x, rng.standard_normal((24, 9)).astype(np.float32)]))[:40]  # a batch of 64
    for m in range(1, 41):
        for place in {0, m // 2, m - 1}:
            batch = rng.standard_normal((m, 9)).astype(np.float32)
            batch[place] = x[m - 1]
            assert np.array_equal(policy(batch)[place], ref[m - 1]), (m, place)
    assert np.array_equal(policy(x[3]), ref[3])  # one observation, unbatched


def test_the_torch_path_pads_alike_and_keeps_gradients():
    actor = load_policy(ROOT / "policies" / "ddpg").actor
    x = torch.randn(5, 9, requires_grad=True)
    out = batch_invariant(actor, x)
    assert out.shape == (5, 3)
    out.sum().backward()
    assert x.grad is not None and x.grad.shape == (5, 9)
    with torch.no_grad():
        np.testing.assert_array_equal(out.detach().numpy().astype(np.float64), NumpyPolicy(actor)(x.detach().numpy()))
