"""The best fixed action: the controller that ignores its observation, searched, as a baseline.

A policy that flies no better than one constant action, whatever it sees, is not robust
perception: an observation attack cannot move what does not look. Where the IFDS flow field does
the flying, one fixed setting of its parameters (ρ0, σ0, the climb term) may be as good as any
learned controller, and a ranking of methods may then be a ranking of fixed IFDS parameters. So the
toolkit searches the best constant action and compares every policy with it (agents.observation_use)
and ranks it as a method of its own (`certify observation-use --write-policy`).

`fixed_action_returns` flies C constant actions on the same E episodes (common random numbers: row
(c, e) is reset with seed + e), one batched env of C·E rows: O(C·E·max_steps). `search_fixed_action`
is a cross-entropy search over the action box [-1, 1]^3 (a 3^3 grid, then Gaussian populations
around the elites), scored on `episodes` search episodes; the returned action's return must be
measured on other episodes (the search's own score is biased upward by the selection). The search
is an estimate: the best action it finds is a lower bound on the best fixed action's return.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from envs import EnvConfig, UAVDeconflictionVectorEnv
from envs.rollout import MetricsRecorder, fly


@dataclass(frozen=True)
class FixedActionSearch:
    """The cross-entropy search's settings (all counts; the defaults fly 219 candidates x 40 episodes)."""

    episodes: int = 40  # search episodes per candidate (seeds seed..seed+E-1)
    iterations: int = 6  # Gaussian rounds after the grid
    population: int = 32  # candidates per round
    elites: int = 8  # the best candidates a round's Gaussian is fitted to
    min_std: float = 0.05  # the Gaussian's floor per output (the search never collapses to a point)


DEFAULT_SEARCH = FixedActionSearch()


def _constant_policy(actions: np.ndarray):
    def policy(obs: np.ndarray) -> np.ndarray:
        if obs.shape[0] != actions.shape[0]:
            raise ValueError(f"a constant policy of {actions.shape[0]} rows was given {obs.shape[0]} observations")
        return actions

    return policy


def fixed_action_returns(actions: np.ndarray, config: EnvConfig, episodes: int, seed: int) -> np.ndarray:
    """Returns (C, E) of C constant actions (C, 3) in [-1, 1], each flown on episodes seed..seed+E-1."""
    a = np.clip(np.asarray(actions, dtype=np.float64).reshape(-1, 3), -1.0, 1.0)
    C = a.shape[0]
    rows = np.repeat(a, episodes, axis=0)
    env = UAVDeconflictionVectorEnv(C * episodes, config=config)
    rec = MetricsRecorder()
    fly(env, _constant_policy(rows), config.max_steps, [rec], seed=[seed + e for _ in range(C) for e in range(episodes)])
    return rec.metrics().reward.reshape(C, episodes)


def _grid() -> np.ndarray:
    return np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=3)))


def search_fixed_action(config: EnvConfig, seed: int, search: FixedActionSearch = DEFAULT_SEARCH,
                        progress=None) -> dict:  # fmt: skip
    """The best constant action found (module docstring). Returns {action (3,), search_return (its
    mean over the search episodes, biased upward), evaluated (candidates flown), seed}. `progress`:
    an optional callable(n) told of each round."""
    rng = np.random.default_rng(seed)
    E = search.episodes
    cands = _grid()
    scored_a, scored_r = [], []
    for it in range(search.iterations + 1):
        if it > 0:
            order = np.argsort(np.concatenate(scored_r))[::-1][: search.elites]
            elite = np.concatenate(scored_a)[order]
            mu, sd = elite.mean(axis=0), np.maximum(elite.std(axis=0), search.min_std)
            cands = np.clip(mu + sd * rng.standard_normal((search.population, 3)), -1.0, 1.0)
        scored_a.append(cands)
        scored_r.append(fixed_action_returns(cands, config, E, seed).mean(axis=1))
        if progress is not None:
            progress(1)
    a, r = np.concatenate(scored_a), np.concatenate(scored_r)
    best = int(np.argmax(r))
    return {"action": a[best].tolist(), "search_return": float(r[best]), "evaluated": int(a.shape[0]),
            "search_episodes": E, "seed": seed,
            "guarantee": "estimate (a cross-entropy search: the best fixed action found, not the best that exists)"}  # fmt: skip


SATURATED_BIAS = 10.0  # float32 tanh(10) is exactly 1: a bound of the box is reached exactly


def constant_actor(action, obs_dim: int, hidden=(16, 16)):
    """An Actor (agents.networks) whose output is `action` (3,) whatever it sees: every weight 0,
    the last bias atanh(action) (±SATURATED_BIAS at a bound). Its Lipschitz constant is exactly 0."""
    import torch

    from .networks import Actor

    a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
    bias = np.where(np.abs(a) >= 1.0, np.sign(a) * SATURATED_BIAS, np.arctanh(np.clip(a, -1 + 1e-7, 1 - 1e-7)))
    actor = Actor(obs_dim, 3, hidden)
    with torch.no_grad():
        for p in actor.body.parameters():
            p.zero_()
        actor.body[-2].bias.copy_(torch.as_tensor(bias, dtype=torch.float32))
    return actor.eval()


def flown_action(action, obs_dim: int) -> np.ndarray:
    """The action (3,) float64 that constant_actor(action) flies (float32 rounding included)."""
    import torch

    with torch.no_grad():
        return constant_actor(action, obs_dim)(torch.zeros(1, obs_dim)).numpy()[0].astype(np.float64)


def save_fixed_policy(path, action, config: EnvConfig, seed: int, command: str, search: dict):
    """Write the constant controller as a policy checkpoint (algorithm `fixed`, an actor only), so
    every tool (sweep, attack, verify, report sections that need only the actor) runs it as a method."""
    from .checkpoint import save_policy

    actor = constant_actor(action, config.obs_dim)
    meta = {"algorithm": "fixed", "alpha": None, "seed": int(seed), "command": command,
            "fixed_action": [float(x) for x in flown_action(action, config.obs_dim)], "search": search}  # fmt: skip
    return save_policy(path, {"actor": actor}, actor.normalizer, meta, config)
