"""Roll a policy out under a named condition and keep every episode's trajectory.

Conditions: `clean`, `fixed:<bias>` (GNSS bias magnitude, random direction per episode),
`dynamic` (obstacle-luring spoofing), `pgd:<eps>` (PGD-ε on observations against the nominal
DDPG actor-critic: a transfer attack, as in the paper), and the attack suite's threats that act
on the victim itself (`random`, `mad`, `critic`, `sarsa`, `adversary`: ε in the victim's σ units;
`spoofer`: the learned GNSS spoofer's norm cap), whose wrapper the caller passes as `wrap`
(certify.attacks.threats builds it: it needs the victim's networks or a learned model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from agents.networks import NumpyPolicy
from agents.pgd import PGDObservations
from certify.attacks.threats import SEARCHED, WRAPPED, Threat
from envs import EnvConfig
from envs.rollout import fly, make_attacked_vector_env
from envs.spoofing import VectorSpoofingWrapper
from envs.vector_env import UAVDeconflictionVectorEnv

# the suite's threats that need `wrap` (see the module doc); transfer:ε runs here as pgd:ε
SUITE = tuple(k for k in WRAPPED if k != "transfer")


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


def _make_env(env_config: EnvConfig, condition: Threat, episodes: int, seed: int, attacker, attacker_sigma,
              attack_kwargs: dict | None, attack_model, wrap):  # fmt: skip
    if condition.kind == "clean" and wrap is not None:  # an observation attack of the caller's (smoothing's)
        return wrap(UAVDeconflictionVectorEnv(episodes, config=env_config))
    if condition.kind in SUITE:
        if wrap is None:
            raise ValueError(f"the {condition.spec()} condition needs its wrapper (certify.attacks.threats.Threat.wrapper)")
        return wrap(UAVDeconflictionVectorEnv(episodes, config=env_config))
    if attack_model is not None:  # a ready attack model (e.g. smoothing around an attack)
        return VectorSpoofingWrapper(UAVDeconflictionVectorEnv(episodes, config=env_config), attack_model)
    if condition.kind == "pgd":
        if attacker is None:
            raise ValueError("a PGD condition needs the attacker's actor and critic")
        base = make_attacked_vector_env(env_config, episodes, "none")
        return PGDObservations(base, attacker[0], attacker[1], condition.budget, attacker_sigma, seed=seed)
    attack, bias = condition.env_attack
    return make_attacked_vector_env(env_config, episodes, attack, bias=bias, **(attack_kwargs or {}))


def collect(
    actor: torch.nn.Module,
    env_config: EnvConfig,
    condition: Threat,
    episodes: int,
    seed: int = 0,
    attacker=None,
    attacker_sigma=None,
    record: tuple[str, ...] = (),
    attack_kwargs: dict | None = None,
    policy=None,
    attack_model=None,
    keep_trajectories: bool = True,
    wrap=None,
) -> Episodes:
    """Run `episodes` episodes at once; `attacker` = (actor, critic) of the PGD attack model.
    `record`: info keys kept at reset and after every step (Episodes.info). `policy`: a batched
    obs -> action callable used instead of the actor (e.g. a smoothed policy); `attack_model`: an
    envs attack model used instead of the condition's. keep_trajectories=False keeps only the
    rewards (obs and act lists are empty): what the return bounds need, in O(H·E) memory. `wrap`:
    env -> attacked env, for the suite's conditions (SUITE)."""
    policy = policy if policy is not None else NumpyPolicy(actor)
    if condition.kind in SEARCHED and attack_model is None:
        # a searched bias: what the search picks for these very episodes (same seeds), then the
        # episodes flown under it (certify.attacks.gnss_search)
        from certify.attacks.searched import searched_attack

        attack_model, _ = searched_attack(condition, policy, env_config, episodes, seed)
    env = _make_env(env_config, condition, episodes, seed, attacker, attacker_sigma, attack_kwargs, attack_model, wrap)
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
