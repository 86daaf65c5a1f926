"""Roll a policy out under a named condition (a certify.attacks.threats.Threat) and keep every
episode's trajectory. The condition builds its own attacked env from the ThreatContext the caller
gives (the victim's networks, the nominal model of the transfer PGD, a learned model); a caller
with an attack of its own (smoothing's) passes the ready env instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from agents.networks import NumpyPolicy
from certify.attacks.threats import Threat, ThreatContext
from envs import EnvConfig
from envs.rollout import fly


@dataclass
class Episodes:
    """Trajectories of n episodes. obs[i]: (T_i + 1, d) observations the policy saw; act[i]: (T_i, 3);
    rew[i]: (T_i,); terminated[i]: reached the goal."""

    condition: Threat
    obs: list[np.ndarray]
    act: list[np.ndarray]
    rew: list[np.ndarray]
    terminated: np.ndarray
    conflict_steps: np.ndarray
    info: dict | None = None  # key -> per episode (T_i + 1, ...) arrays, for the keys asked to record

    @property
    def n(self) -> int:
        return len(self.rew)

    def discounted_returns(self, gamma: float) -> np.ndarray:
        return np.array([np.sum(r * gamma ** np.arange(len(r))) for r in self.rew])

    def transitions(self) -> dict[str, np.ndarray]:
        """Flattened (obs, act, rew, next_obs, done) with done = 1 at the goal (truncation bootstraps)."""
        out = {"obs": [], "act": [], "rew": [], "next_obs": [], "done": []}
        for o, a, r, term in zip(self.obs, self.act, self.rew, self.terminated, strict=True):
            T = len(r)
            d = np.zeros(T)
            d[-1] = float(term)
            out["obs"].append(o[:-1])
            out["act"].append(a)
            out["rew"].append(r)
            out["next_obs"].append(o[1:])
            out["done"].append(d)
        return {k: np.concatenate(v) for k, v in out.items()}


def collect(
    actor: torch.nn.Module,
    env_config: EnvConfig,
    condition: Threat,
    episodes: int,
    seed: int = 0,
    record: tuple[str, ...] = (),
    policy=None,
    keep_trajectories: bool = True,
    context: ThreatContext | None = None,
    env=None,
) -> Episodes:
    """Run `episodes` episodes at once (seeds seed, seed + 1, ...) under `condition`, its env
    built by the condition from `context` (certify.attacks.kind.ThreatContext), or `env`: a ready
    batched env of `episodes` rows used instead (an attack of the caller's own; `condition` then
    only labels the episodes). `record`: info keys kept at reset and after every step
    (Episodes.info). `policy`: a batched obs -> action callable used instead of the actor (e.g. a
    smoothed policy). keep_trajectories=False keeps only the rewards (obs and act lists are
    empty): what the return bounds need, in O(H·E) memory."""
    policy = policy if policy is not None else NumpyPolicy(actor)
    if env is None:
        c = context or ThreatContext()
        ctx = ThreatContext(c.victim, policy, c.nominal, c.learned)
        env = condition.vector_env(env_config, episodes, seed, ctx)
    rec = TrajectoryRecorder(env_config.max_steps, keep_trajectories, record)
    fly(env, policy, env_config.max_steps, [rec], seed=seed)
    return rec.episodes(condition)


class TrajectoryRecorder:
    """Every episode's observations, actions, rewards and the `record` info keys, in (H + 1, E, .)
    buffers cut to each episode's length at the end (keep=False: the rewards only, O(H·E))."""

    def __init__(self, horizon: int, keep: bool = True, record: tuple[str, ...] = ()) -> None:
        self.H, self.keep, self.record = horizon, keep, record

    def reset(self, obs: np.ndarray, info: dict) -> None:
        E, H, d = obs.shape[0], self.H, obs.shape[1]
        self.obs = np.zeros((H + 1, E, d) if self.keep else (1, E, d))
        self.act = np.zeros((H, E, 3) if self.keep else (1, E, 3))
        self.rew = np.zeros((H, E))
        self.obs[0] = obs
        self.rec = {k: [np.asarray(info[k])] for k in self.record}
        self.length = np.full(E, H)
        self.terminated = np.zeros(E, dtype=bool)
        self.conflicts = np.zeros(E, dtype=np.int64)

    def step(self, t: int, s, active: np.ndarray) -> None:
        self.rew[t] = s.reward
        if self.keep:
            self.act[t], self.obs[t + 1] = s.action, s.next_obs
        for k in self.record:
            self.rec[k].append(np.asarray(s.info[k]))
        self.conflicts += active & s.info["conflict"]
        ended = active & (s.terminated | s.truncated)
        self.length[ended] = t + 1
        self.terminated |= ended & s.terminated

    def episodes(self, condition: Threat) -> Episodes:
        E, L, keep = len(self.length), self.length, self.keep
        recorded = {k: np.stack(v) for k, v in self.rec.items()}  # once per key: (T + 1, E, ...)
        return Episodes(
            condition,
            [self.obs[: L[i] + 1, i] for i in range(E)] if keep else [],
            [self.act[: L[i], i] for i in range(E)] if keep else [],
            [self.rew[: L[i], i] for i in range(E)],
            self.terminated,
            self.conflicts,
            {k: [v[: L[i] + 1, i] for i in range(E)] for k, v in recorded.items()} if self.record else None,
        )
