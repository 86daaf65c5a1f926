"""Fixtures the test modules share: `saved`, a tiny policy saved by agents.checkpoint (the
checkpoint pins, tests/test_pin_checkpoint*.py). Under pytest-xdist each worker runs torch on
one thread: `make test` runs one worker per core, and two threads per worker would only spin
against the other worker (CPU time, not speed)."""

from __future__ import annotations

import os

import pytest
import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(1)

from agents import checkpoint as ck
from agents.networks import Actor, Critic, Normalizer
from envs import EnvConfig


@pytest.fixture()
def saved(tmp_path):
    torch.manual_seed(0)
    cfg = EnvConfig()
    norm = Normalizer(cfg.obs_dim)
    norm.mean.copy_(torch.linspace(-1, 1, cfg.obs_dim))
    norm.std.copy_(torch.linspace(0.5, 2, cfg.obs_dim))
    mods = {"actor": Actor(cfg.obs_dim, 3, (8, 6), norm), "critic": Critic(cfg.obs_dim, 3, (8, 6), norm)}
    ck.save_policy(tmp_path / "p", mods, norm, {"algorithm": "ddpg", "seed": 3}, cfg)
    return tmp_path / "p", mods
