"""Batched episodes of a policy under an attack, and the per-episode metrics the paper reports.

`policy` is any callable mapping observations (B, obs_dim) to actions (B, 3) in [-1, 1]; it sees
the (possibly spoofed) observation only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from .config import EnvConfig
from .spoofing import DynamicSpoofing, FixedSpoofing, ReceiverNoise, VectorSpoofingWrapper
from .vector_env import UAVDeconflictionVectorEnv

ATTACKS = ("none", "fixed", "dynamic", "noise")


@dataclass
class EpisodeMetrics:
    """One entry per episode (arrays of shape (E,))."""

    reward: np.ndarray  # episodic return (undiscounted)
    success: np.ndarray  # reached the goal within the step budget
    steps: np.ndarray  # steps taken (to the goal, or the budget)
    conflict_steps: np.ndarray  # steps that ended inside an obstacle
    min_clearance_true: np.ndarray  # min over the episode of the true clearance
    min_clearance_perceived: np.ndarray
    divergence: np.ndarray  # perception-reality divergence: min perceived - min true clearance

    def summary(self) -> dict:
        """Mean, standard deviation and standard error of every metric."""
        out = {}
        n = len(self.reward)
        for f in fields(self):
            v = np.asarray(getattr(self, f.name), dtype=np.float64)
            sd = float(v.std(ddof=1)) if n > 1 else 0.0
            out[f.name] = {"mean": float(v.mean()), "std": sd, "sem": sd / np.sqrt(n) if n > 1 else 0.0}
        out["episodes"] = n
        return out

    def rows(self) -> list[dict]:
        names = [f.name for f in fields(self)]
        return [{k: getattr(self, k)[i].item() for k in names} for i in range(len(self.reward))]


def make_attacked_vector_env(
    config: EnvConfig, num_envs: int, attack: str = "none", bias: float = 1.0, **attack_kwargs
):
    """The batched env wrapped with the named attack (`none`, `fixed` magnitude `bias`, `dynamic`,
    `noise`: no attack, receiver noise only)."""
    if attack not in ATTACKS:
        raise ValueError(f"unknown attack {attack!r}; choose one of {', '.join(ATTACKS)}")
    env = UAVDeconflictionVectorEnv(num_envs, config=config)
    if attack == "fixed":
        return FixedSpoofing(env, magnitude=bias, **attack_kwargs)
    if attack == "noise":
        return VectorSpoofingWrapper(env, ReceiverNoise(**attack_kwargs))
    if attack == "dynamic":
        return DynamicSpoofing(env, **attack_kwargs)
    return env


def run_episodes(
    policy: Callable[[np.ndarray], np.ndarray],
    config: EnvConfig,
    episodes: int,
    attack: str = "none",
    bias: float = 1.0,
    seed: int = 0,
    on_step: Callable[[int], None] | None = None,
    wrap: Callable | None = None,
) -> EpisodeMetrics:
    """Run `episodes` episodes at once (one per sub-environment, seeds seed..seed+E-1); `wrap`
    applies a further wrapper to the attacked vector env (e.g. an observation attack)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = make_attacked_vector_env(config, episodes, attack, bias)
    if wrap is not None:
        env = wrap(env)
    obs, info = env.reset(seed=seed)
    E = episodes
    active = np.ones(E, dtype=bool)
    ret = np.zeros(E)
    steps = np.zeros(E, dtype=np.int64)
    conflicts = np.zeros(E, dtype=np.int64)
    success = np.zeros(E, dtype=bool)
    min_true = np.asarray(info["clearance_true"], dtype=np.float64).copy()
    min_perc = np.asarray(info["clearance_perceived"], dtype=np.float64).copy()
    for t in range(config.max_steps):
        actions = np.asarray(policy(obs), dtype=np.float64).reshape(E, 3)
        obs, reward, terminated, truncated, info = env.step(actions)
        ret += np.where(active, reward, 0.0)
        steps += active
        conflicts += active & info["conflict"]
        min_true = np.where(active, np.minimum(min_true, info["clearance_true"]), min_true)
        min_perc = np.where(active, np.minimum(min_perc, info["clearance_perceived"]), min_perc)
        success |= active & terminated
        active &= ~(terminated | truncated)
        if on_step is not None:
            on_step(t)
        if not active.any():
            break
    return EpisodeMetrics(ret, success, steps, conflicts, min_true, min_perc, min_perc - min_true)
