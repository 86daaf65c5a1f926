"""The one rollout engine, and the per-episode metrics the paper reports.

`steps(env, act, obs)` is the batched step stream (training loops consume it); `fly(env, policy,
max_steps, observers)` runs one episode per row and lets observers record what their caller
needs (`MetricsRecorder` here; the certificate's trajectories in certify.runner.collect);
`run_episodes` is evaluation under a named envs attack. `policy` is any callable mapping
observations (B, obs_dim) to actions (B, 3) in [-1, 1]; it sees the (possibly spoofed)
observation only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np

from .config import EnvConfig
from .spoofing import dynamic_spoofing, fixed_spoofing
from .vector_env import UAVDeconflictionVectorEnv

ATTACKS = ("none", "fixed", "dynamic")


def spread(values) -> dict:
    """Mean, sample standard deviation and standard error of the mean of `values`; the latter two
    None for fewer than two values (one sample has no spread: never report it as 0)."""
    v = np.asarray(values, dtype=np.float64)
    sd = float(v.std(ddof=1)) if v.size > 1 else None
    return {"mean": float(v.mean()), "std": sd, "sem": sd / float(np.sqrt(v.size)) if sd is not None else None}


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
        """`spread` of every metric, and the episode count."""
        out = {f.name: spread(getattr(self, f.name)) for f in fields(self)}
        out["episodes"] = len(self.reward)
        return out

    def rows(self) -> list[dict]:
        names = [f.name for f in fields(self)]
        return [{k: getattr(self, k)[i].item() for k in names} for i in range(len(self.reward))]


def make_attacked_vector_env(
    config: EnvConfig, num_envs: int, attack: str = "none", bias: float = 1.0, **attack_kwargs
):
    """The batched env wrapped with the named attack (`none`, `fixed` magnitude `bias`, `dynamic`);
    the receiver's noise is the config's (EnvConfig.receiver_sigma) under each."""
    if attack not in ATTACKS:
        raise ValueError(f"unknown attack {attack!r}; choose one of {', '.join(ATTACKS)}")
    env = UAVDeconflictionVectorEnv(num_envs, config=config)
    if attack == "fixed":
        return fixed_spoofing(env, magnitude=bias, **attack_kwargs)
    if attack == "dynamic":
        return dynamic_spoofing(env, **attack_kwargs)
    return env


@dataclass
class Step:
    """One batched env step (B rows): what the policy saw, what it did, what came back. `stored`:
    the rows whose transition is real (not the next-step autoreset's step into a reset)."""

    obs: np.ndarray  # (B, obs_dim) before the step
    action: np.ndarray  # (B, act_dim)
    reward: np.ndarray  # (B,)
    next_obs: np.ndarray  # (B, obs_dim)
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool
    info: dict

    @property
    def stored(self) -> np.ndarray:
        return ~np.asarray(self.info["episode_start"], dtype=bool)


def steps(env, act: Callable[[np.ndarray], np.ndarray], obs: np.ndarray) -> Iterator[Step]:
    """The one rollout engine: step a batched env from `obs` for as long as the caller iterates
    (the env's own next-step autoreset continues the rows), `act` choosing each action. Training
    loops consume it directly; `fly` runs it episode by episode."""
    while True:
        a = act(obs)
        nxt, r, term, trunc, info = env.step(a)
        yield Step(obs, a, r, nxt, term, trunc, info)
        obs = nxt


class EpisodeObserver(Protocol):
    """What a caller of `fly` records: `reset` sees the first observations, `step` every step with
    `active` the rows still in their episode before it (their transition counts)."""

    def reset(self, obs: np.ndarray, info: dict) -> None: ...

    def step(self, t: int, s: Step, active: np.ndarray) -> None: ...


@dataclass
class FlightCounter:
    """Steps flown by `fly` in this process: batched steps, row-steps (rows x steps) and the live
    ones among them (rows still in their episode): what a bench divides a cost by."""

    steps: int = 0
    row_steps: int = 0
    live_row_steps: int = 0

    def snapshot(self) -> tuple[int, int, int]:
        return self.steps, self.row_steps, self.live_row_steps


FLOWN = FlightCounter()


def fly(env, policy: Callable[[np.ndarray], np.ndarray], max_steps: int, observers: Sequence[EpisodeObserver],
        seed: int | None = None, on_step: Callable[[int], None] | None = None) -> None:  # fmt: skip
    """One episode per row of the batched `env` (reset with `seed`), until every row has ended or
    max_steps; each observer records what it needs. Wrappers in the chain that declare
    `one_episode_per_row` (the observation attacks) are told so for the flight: a row's
    observations after its episode ended are never recorded, and they skip the work on them."""
    chain = _one_episode_wrappers(env)
    for w in chain:
        w.one_episode_per_row = True
    try:
        _fly(env, policy, max_steps, observers, seed, on_step)
    finally:
        for w in chain:
            w.one_episode_per_row = False


def _one_episode_wrappers(env) -> list:
    out, e = [], env
    while e is not None:
        if hasattr(type(e), "one_episode_per_row"):
            out.append(e)
        e = getattr(e, "env", None)
    return out


def _fly(env, policy, max_steps: int, observers, seed, on_step) -> None:
    obs, info = env.reset(seed=seed)
    for o in observers:
        o.reset(obs, info)
    active = np.ones(obs.shape[0], dtype=bool)
    for t, s in zip(range(max_steps), steps(env, policy, obs), strict=False):  # range first: no step past the last
        FLOWN.steps += 1
        FLOWN.row_steps += active.size
        FLOWN.live_row_steps += int(active.sum())
        for o in observers:
            o.step(t, s, active)
        active = active & ~(s.terminated | s.truncated)
        if on_step is not None:
            on_step(t)
        if not active.any():
            break


class MetricsRecorder:
    """The paper's per-episode metrics (EpisodeMetrics) of a `fly`."""

    def reset(self, obs: np.ndarray, info: dict) -> None:
        E = obs.shape[0]
        self.ret, self.steps = np.zeros(E), np.zeros(E, dtype=np.int64)
        self.conflicts, self.success = np.zeros(E, dtype=np.int64), np.zeros(E, dtype=bool)
        self.min_true = np.asarray(info["clearance_true"], dtype=np.float64).copy()
        self.min_perc = np.asarray(info["clearance_perceived"], dtype=np.float64).copy()

    def step(self, t: int, s: Step, active: np.ndarray) -> None:
        info = s.info
        self.ret += np.where(active, s.reward, 0.0)
        self.steps += active
        self.conflicts += active & info["conflict"]
        self.min_true = np.where(active, np.minimum(self.min_true, info["clearance_true"]), self.min_true)
        self.min_perc = np.where(active, np.minimum(self.min_perc, info["clearance_perceived"]), self.min_perc)
        self.success |= active & s.terminated

    def metrics(self) -> EpisodeMetrics:
        return EpisodeMetrics(self.ret, self.success, self.steps, self.conflicts, self.min_true, self.min_perc,
                              self.min_perc - self.min_true)  # fmt: skip


class InfoRecorder:
    """The values of some info keys along each row's episode (reset included), per row."""

    def __init__(self, keys: Sequence[str]) -> None:
        self.keys = tuple(keys)

    def reset(self, obs: np.ndarray, info: dict) -> None:
        self.paths = [{k: [np.asarray(info[k][i])] for k in self.keys} for i in range(obs.shape[0])]

    def step(self, t: int, s: Step, active: np.ndarray) -> None:
        for i in np.flatnonzero(active):
            for k in self.keys:
                self.paths[i][k].append(np.asarray(s.info[k][i]))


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
    rec = MetricsRecorder()

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(policy(obs), dtype=np.float64).reshape(episodes, 3)

    fly(env, act, config.max_steps, [rec], seed=seed, on_step=on_step)
    return rec.metrics()
