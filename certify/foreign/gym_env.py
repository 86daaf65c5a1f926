"""The Gymnasium environment of a foreign policy: made by registered id or `module:factory`,
checked against the model, batched, and flown under an observation attack.

Per-step reward ranges are known here only where the env's source bounds them (`REWARD_RANGES`,
with the reason); elsewhere a population bound needs `--reward-range LO,HI` from the user.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from common.shown_text import first_line
from common.torch_threads import single_threaded

from .sb3_zip import ForeignPolicy, load_sb3

# id -> (lo, hi, why): sound per-step reward bounds read off the env's own code (gymnasium 1.x)
REWARD_RANGES: dict[str, tuple[float, float, str]] = {
    "Pendulum-v1": (-(math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2), 0.0,
                    "r = -(θ² + 0.1 θ'² + 0.001 u²), |θ| <= π (normalized), |θ'| <= 8 (clipped), |u| <= 2 (clipped)"),
    "MountainCarContinuous-v0": (-0.1, 100.0,
                                 "r = -0.1 a² (+100 at the goal), |a| <= 1 for a policy whose action lies in the box"),
}  # fmt: skip


class EnvSpecError(ValueError):
    """An --env that cannot be made or does not fit the model (one line)."""


def make_one(spec: str) -> gym.Env:
    """One env: a registered id (gym.make), or `module:factory` (the user's own code, imported and
    called with no argument: run only what you would run yourself). Its episodes must end: an env
    without a time limit (max_episode_steps, or a TimeLimit wrapper) is refused, since every
    evaluation, attack and monitor run flies episodes to their end."""
    module, _, name = spec.partition(":")
    try:
        if name.isidentifier():  # module:factory; "module:EnvId-v0" (gymnasium's own form) goes to gym.make
            factory = getattr(importlib.import_module(module), name, None)
            if not callable(factory):
                raise EnvSpecError(f"--env {spec}: {module} has no callable {name!r}")
            env = factory()
        else:
            env = gym.make(spec)
    except EnvSpecError:
        raise
    except ModuleNotFoundError as e:
        raise EnvSpecError(f"--env {spec}: module {e.name!r} is not installed"
                           + (" (MuJoCo tasks need the mujoco package: pip install '.[sb3]')" if e.name == "mujoco" else "")) from None  # fmt: skip
    except gym.error.Error as e:
        raise EnvSpecError(f"--env {spec}: {first_line(e)}") from None
    except Exception as e:  # noqa: BLE001 - the user's factory or a registered env failed to build: say how, in one line
        raise EnvSpecError(f"--env {spec}: could not be made ({type(e).__name__}: {first_line(e)})") from None
    if not isinstance(env, gym.Env):
        raise EnvSpecError(f"--env {spec}: the factory returned {type(env).__name__}, not a gymnasium.Env")
    if time_limit(env) is None:
        env.close()
        raise EnvSpecError(f"--env {spec}: no time limit, so its episodes may never end; register it with "
                           "max_episode_steps or wrap it in gymnasium.wrappers.TimeLimit")  # fmt: skip
    return env


def time_limit(env: gym.Env) -> int | None:
    """The step limit of an env's episodes: its spec's max_episode_steps, else a TimeLimit wrapper's."""
    steps = env.spec.max_episode_steps if env.spec is not None else None
    e = env
    while not steps and isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            steps = e._max_episode_steps
        e = e.env
    return int(steps) if isinstance(steps, int) and not isinstance(steps, bool) and steps > 0 else None


def check_fits(env: gym.Env, policy: ForeignPolicy, spec: str) -> None:
    """Box observations and actions of the sizes the model takes and gives."""
    o, a = env.observation_space, env.action_space
    if not isinstance(o, gym.spaces.Box) or not isinstance(a, gym.spaces.Box):
        raise EnvSpecError(f"--env {spec}: observations and actions must be Box spaces (got {type(o).__name__}, "
                           f"{type(a).__name__})")  # fmt: skip
    if int(np.prod(o.shape)) != policy.actor.obs_dim:
        raise EnvSpecError(f"--env {spec}: observations have {int(np.prod(o.shape))} values, the model takes {policy.actor.obs_dim}")
    if int(np.prod(a.shape)) != policy.actor.act_dim:
        raise EnvSpecError(f"--env {spec}: actions have {int(np.prod(a.shape))} values, the model gives {policy.actor.act_dim}")


def reward_range(spec: str, given: tuple[float, float] | None) -> tuple[float, float, str] | None:
    """The per-step reward range a population bound rests on: --reward-range when given (the
    user's claim, stated as such), else the known range of this id, else None."""
    if given is not None:
        return float(given[0]), float(given[1]), "given by --reward-range (the user's claim about the env)"
    return REWARD_RANGES.get(spec)


def horizon(spec: str) -> int:
    env = make_one(spec)  # refuses an env without a time limit
    try:
        return int(time_limit(env))
    finally:
        env.close()


class BatchedEnv(gym.vector.VectorWrapper):
    """A SyncVectorEnv of `n` copies with next-step autoreset, whose info carries `episode_start`
    (the rows whose step was the autoreset into a new episode: no transition), as the UAV env's."""

    def __init__(self, spec: str, n: int) -> None:
        env = gym.vector.SyncVectorEnv([lambda: make_one(spec) for _ in range(n)],
                                       autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)  # fmt: skip
        super().__init__(env)
        self.spec_text = spec
        self.limit = int(time_limit(env.envs[0]))
        self._done = np.zeros(n, dtype=bool)
        self._steps = np.zeros(n, dtype=np.int64)

    def reset(self, *, seed=None, options=None):
        obs, info = self._call("reset", lambda: self.env.reset(seed=seed, options=options))
        self._done[:] = False
        self._steps[:] = 0
        return self._checked(obs, "reset"), {**info, "episode_start": np.ones(self.num_envs, bool)}

    def step(self, actions):
        start = self._done.copy()
        obs, r, term, trunc, info = self._call(
            "step", lambda: self.env.step(np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)))
        self._steps = np.where(start, 0, self._steps + 1)
        self._done = np.asarray(term | trunc)
        if np.any(self._steps > self.limit):  # a wrapper under the TimeLimit that hides its truncation
            raise EnvSpecError(f"--env {self.spec_text}: an episode ran past its time limit of {self.limit} steps")
        r = np.asarray(r, np.float64)
        if not np.isfinite(r).all():
            raise EnvSpecError(f"--env {self.spec_text}: a step returned a non-finite reward ({r[~np.isfinite(r)][0]})")
        return (self._checked(obs, "step"), r, np.asarray(term), np.asarray(trunc), {**info, "episode_start": start})

    def _call(self, where: str, run):
        """The user's env's reset or step; any error it raises (a wrong observation shape, a bug in a
        factory's env) ends the run in one line naming the env and the call."""
        try:
            return run()
        except EnvSpecError:
            raise
        except Exception as e:  # noqa: BLE001 - the env is the user's code: say where it failed, in one line
            raise EnvSpecError(f"--env {self.spec_text}: its {where} raised {type(e).__name__}: {first_line(e)}") from None

    def _checked(self, obs, where: str) -> np.ndarray:
        """The observations as (n, d) float64, finite (a NaN would reach the policy, then the env)."""
        x = np.asarray(obs, np.float64).reshape(self.num_envs, -1)
        if not np.isfinite(x).all():
            raise EnvSpecError(f"--env {self.spec_text}: {where} returned a non-finite observation")
        return x


def env_factory(spec: str) -> Callable[[int], BatchedEnv]:
    return lambda n: BatchedEnv(spec, n)


@dataclass
class Episodes:
    """Per episode (seeds seed .. seed+N-1): undiscounted return and length; `actions` the
    policy's actions of the first batch's steps (for the action-spread diagnostic), `visited`
    the true states they were taken in."""

    returns: np.ndarray
    lengths: np.ndarray
    actions: np.ndarray
    visited: np.ndarray  # the true states of the first batch's steps
    step_reward: tuple[float, float] = (math.inf, -math.inf)  # the least and largest reward of any step flown

    def metrics(self) -> dict:
        """Return mean, its standard deviation (as SB3's evaluate_policy and rl-zoo3 print it) and
        standard error; length; the per-step reward's range (what a --reward-range must contain)."""
        n = self.returns.size
        return {"return_mean": float(self.returns.mean()), "return_std": float(self.returns.std()),
                "return_sem": float(self.returns.std(ddof=1) / math.sqrt(n)) if n > 1 else None,
                "length_mean": float(self.lengths.mean()), "episodes": int(n),
                "step_reward_min": float(self.step_reward[0]), "step_reward_max": float(self.step_reward[1])}  # fmt: skip


@single_threaded()  # small networks: one thread is fastest, and the same numbers on any core count
def fly(policy: ForeignPolicy, spec: str, episodes: int, seed: int, attack=None, batch: int = 64,
        act: Callable[[np.ndarray], np.ndarray] | None = None, on_episodes: Callable[[int], None] | None = None) -> Episodes:  # fmt: skip
    """`episodes` episodes of the deterministic policy (or `act`), `batch` at a time, the observation
    attacked by `attack` (an agents.obs_attacks attack: perturb(obs, victim, radius, gen), radius
    = attack.eps·σ), the true state driving the env. Same seed, same numbers."""
    radius = None if attack is None else float(attack.eps) * policy.normalizer.std.detach().reshape(1, -1)
    rets, lens, acts, seen_states = [], [], [], []
    r_lo, r_hi = math.inf, -math.inf
    for start in range(0, episodes, batch):
        n = min(batch, episodes - start)
        env = BatchedEnv(spec, n)
        gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + start + 0xA7)
        obs, _ = env.reset(seed=[int(seed) + start + i for i in range(n)])
        ret, length = np.zeros(n), np.zeros(n, dtype=int)
        active = np.ones(n, dtype=bool)
        while active.any():
            seen = obs
            if attack is not None and attack.eps > 0:
                seen = attack.perturb(torch.as_tensor(obs, dtype=torch.float32), policy, radius, gen).double().numpy()
            a = act(seen) if act is not None else policy.act(seen)
            if start == 0:
                acts.append(a[active])
                seen_states.append(obs[active])
            obs, r, term, trunc, _ = env.step(a)
            if active.any():
                r_lo, r_hi = min(r_lo, float(r[active].min())), max(r_hi, float(r[active].max()))
            ret[active] += r[active]
            length[active] += 1
            active &= ~(term | trunc)
        env.close()
        rets.append(ret)
        lens.append(length)
        if on_episodes is not None:
            on_episodes(n)
    return Episodes(np.concatenate(rets), np.concatenate(lens), np.concatenate(acts), np.concatenate(seen_states),
                    (r_lo, r_hi))  # fmt: skip


def load(path: str, spec: str, vecnormalize: str | None = None, activation: str | None = None) -> ForeignPolicy:
    """The model at `path` for the env `spec` (its action box from the env), checked to fit it."""
    from .vecnormalize import load_vecnormalize

    norm = load_vecnormalize(vecnormalize) if vecnormalize else None
    env = make_one(spec)
    try:
        a = env.action_space
        if not isinstance(a, gym.spaces.Box):
            raise EnvSpecError(f"--env {spec}: actions must be a Box space (got {type(a).__name__})")
        policy = load_sb3(path, norm, np.asarray(a.low, np.float64).ravel(), np.asarray(a.high, np.float64).ravel(), activation)
        check_fits(env, policy, spec)
    finally:
        env.close()
    policy.meta["env"] = spec
    return policy
