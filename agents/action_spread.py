"""Does a policy use its observation? The action-spread diagnostics every training run records.

A controller whose actions barely vary over the states it visits, or that sits at a bound of the
action box on every output almost everywhere, is "robust" to any observation attack for the
trivial reason that it ignores the observation. Two measurements tell such a policy apart:

- `action_spread(actions)`: per output, the 5-95% quantile range of the actions taken over the
  visited states as a fraction of the box width (2), the standard deviation, and the fractions
  of states where every / any output sits within `SATURATION_TOL` of ±1;
- `noise_observation_return`: the return when every observation is replaced by Gaussian noise
  with the policy's own normalizer mean and standard deviation (the marginal scale of the states
  it was trained on). A policy whose return hardly changes ignores what it sees.

`diagnose` runs both on the deterministic actor and names a verdict: `constant` when no output's
range reaches CONSTANT_SPREAD of the box, `saturated` when every output sits at a bound in at
least SATURATED_FRACTION of the visited states, else `varies`. These are descriptive statistics
of finitely many episodes (estimates, no guarantee).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from envs import EnvConfig, UAVDeconflictionVectorEnv
from envs.rollout import MetricsRecorder, Step, fly, make_attacked_vector_env

SATURATION_TOL = 1e-3  # |a_i| >= 1 - tol counts as at the bound (tanh(3.8) = 1 - 1e-3)
CONSTANT_SPREAD = 0.05  # a 5-95% range under 5% of the box width on every output: constant
SATURATED_FRACTION = 0.9  # every output at a bound in >= 90% of the visited states: saturated


def action_spread(actions: np.ndarray, tol: float = SATURATION_TOL) -> dict:
    """Spread statistics of actions (N, act_dim) in [-1, 1] taken over N visited states. O(N log N)."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 2:
        raise ValueError(f"action_spread needs at least two actions of shape (N, act_dim), got {a.shape}")
    q05, q95 = np.quantile(a, [0.05, 0.95], axis=0)
    at_bound = np.abs(a) >= 1.0 - tol
    return {
        "states": int(a.shape[0]),
        "range_frac": ((q95 - q05) / 2.0).tolist(),
        "std": a.std(axis=0, ddof=1).tolist(),
        "mean": a.mean(axis=0).tolist(),
        "all_at_bound_frac": float(at_bound.all(axis=1).mean()),
        "any_at_bound_frac": float(at_bound.any(axis=1).mean()),
    }


def verdict(spread: dict) -> str:
    """`constant`, `saturated` or `varies` (module docstring)."""
    if max(spread["range_frac"]) < CONSTANT_SPREAD:
        return "constant"
    if spread["all_at_bound_frac"] >= SATURATED_FRACTION:
        return "saturated"
    return "varies"


class _ActionRecorder:
    """The actions of the rows still in their episode, step by step."""

    def reset(self, obs: np.ndarray, info: dict) -> None:
        self.actions: list[np.ndarray] = []

    def step(self, t: int, s: Step, active: np.ndarray) -> None:
        self.actions.append(np.asarray(s.action)[active])


class NoiseObservations:
    """Batched-env wrapper: the policy sees N(mean, std²) noise instead of every observation."""

    def __init__(self, env, mean: np.ndarray, std: np.ndarray, seed: int) -> None:
        self.env, self.mean, self.std = env, np.asarray(mean, np.float64), np.asarray(std, np.float64)
        self.rng = np.random.default_rng(seed)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _noise(self, obs: np.ndarray) -> np.ndarray:
        return self.mean + self.std * self.rng.standard_normal(obs.shape)

    def reset(self, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._noise(obs), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return self._noise(obs), r, term, trunc, info


Policy = Callable[[np.ndarray], np.ndarray]


def visited_actions(policy: Policy, config: EnvConfig, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The actions (N, 3) the policy takes over the states of `episodes` clean episodes, and the
    episodes' returns (E,)."""
    env = make_attacked_vector_env(config, episodes, "none")
    acts, rec = _ActionRecorder(), MetricsRecorder()
    fly(env, policy, config.max_steps, [acts, rec], seed=seed)
    return np.concatenate(acts.actions), rec.metrics().reward


def noise_observation_return(policy: Policy, config: EnvConfig, mean: np.ndarray, std: np.ndarray,
                             episodes: int, seed: int) -> np.ndarray:  # fmt: skip
    """Returns (E,) of `episodes` episodes flown on noise observations (NoiseObservations)."""
    env = NoiseObservations(UAVDeconflictionVectorEnv(episodes, config=config), mean, std, seed + 7_919)
    rec = MetricsRecorder()
    fly(env, policy, config.max_steps, [rec], seed=seed)
    return rec.metrics().reward


def diagnose(policy: Policy, config: EnvConfig, mean: np.ndarray, std: np.ndarray, episodes: int = 20,
             seed: int = 20_000, fixed_action=None) -> dict:  # fmt: skip
    """Both diagnostics of a deterministic policy on `episodes` episodes (seeds seed..seed+E-1);
    with `fixed_action` (3,), also the constant action flown on the same episodes and the verdict
    of agents.observation_use (key `use`)."""
    actions, clean = visited_actions(policy, config, episodes, seed)
    noise = noise_observation_return(policy, config, mean, std, episodes, seed)
    spread = action_spread(actions)
    diff = clean - noise  # paired by episode seed
    out = {
        "episodes": episodes,
        "seed": seed,
        "spread": spread,
        "verdict": verdict(spread),
        "clean_return": float(clean.mean()),
        "noise_observation_return": float(noise.mean()),
        # what seeing the state is worth: clean minus noise-observation return, per seed, and the
        # standard error of that paired mean
        "observation_value": float(diff.mean()),
        "observation_value_sem": float(diff.std(ddof=1) / np.sqrt(diff.size)) if diff.size > 1 else None,
        "guarantee": "estimate (descriptive statistics of the episodes flown)",
    }
    if fixed_action is not None:
        from .fixed_action import fixed_action_returns
        from .observation_use import use_block

        fixed = fixed_action_returns(np.asarray(fixed_action, dtype=np.float64)[None], config, episodes, seed)[0]
        out["use"] = use_block(clean, noise, fixed, fixed_action, config.num_obstacles)
    return out


def diagnose_bundle(bundle, episodes: int = 20, seed: int = 20_000, fixed: bool = True, density: int | None = None) -> dict:
    """`diagnose` of a loaded policy's deterministic actor (agents.checkpoint.PolicyBundle) at its
    env config (or at traffic density `density`), against the best fixed action searched there
    (agents.observation_use.best_fixed_action)."""
    from .networks import NumpyPolicy
    from .observation_use import best_fixed_action

    norm = bundle.normalizer
    cfg = bundle.env_config
    if density is not None and density != cfg.num_obstacles:
        cfg = EnvConfig.from_dict({**cfg.to_dict(), "num_obstacles": density})
    found = best_fixed_action(cfg) if fixed else None
    out = diagnose(NumpyPolicy(bundle.actor), cfg, norm.mean.numpy(), norm.std.numpy(), episodes, seed,
                   None if found is None else found["action"])  # fmt: skip
    if found is not None:
        out["use"]["search"] = {k: v for k, v in found.items() if k != "action"}
    return out
