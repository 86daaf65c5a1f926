"""A CurAd configuration small enough for a unit test: two stages of a few dozen steps each."""

from __future__ import annotations

import dataclasses

from agents.curad_config import CurAdConfig


def tiny(**kw) -> CurAdConfig:
    base = dict(eps0=2.0, deps=1.0, eps_max=3.0, steps_per_stage=96, updates_per_stage=6, num_envs=4, batch_size=16,
                update_every=32, learning_starts=16, explore_episodes=4, buffer_size=2_000, eval_episodes=2, pgd_steps=2)
    base.update(kw)
    return dataclasses.replace(CurAdConfig(), **base)
