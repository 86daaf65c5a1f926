"""`gradient-search:β`: a GNSS bias sequence within norm β (and, when asked, a rate cap ρ) chosen
per episode by gradient descent on the episode's return through the torch port of the closed
loop (certify.reach.episode_torch: the env's faithful step at any density, equal to the env's
returns to 1e-9), started from `varying-search`'s answer (certify.attacks.gnss_search) and
keeping, per episode, the worst sequence the env itself flew: never weaker than its start.

Parametrisation (inside the threat set by construction, so no step can leave it):
- norm only: b_t = β·P(u_t), P the projection onto the unit ball;
- with a rate cap ρ: b_0 = β·P(u_0), b_t = P_β(b_(t-1) + ρ·P(v_t)). The projection onto a convex
  set containing b_(t-1) moves no point farther from it, so ||b_t - b_(t-1)|| <= ρ holds.
Adam on (u, v), `iterations` steps of size `lr`; after each, every episode keeps the sequence with
its lowest port return so far; the kept sequences are flown by the env, whose metrics are the ones
reported. Cost: iterations · (forward + backward through up to H steps) over all episodes at once
(per-step torch overhead dominates: one batch of E rows), plus varying-search's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from envs import EnvConfig, UAVDeconflictionVectorEnv
from envs.rollout import EpisodeMetrics

from .gnss_search import _fly, searched_varying_bias


def _ball(x: torch.Tensor, radius: float) -> torch.Tensor:
    """Projection of each last-axis vector onto the ball of `radius`."""
    n = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    return x * (radius / torch.clamp(n, min=radius))


def sequence(u: torch.Tensor, beta: float, rate: float | None) -> torch.Tensor:
    """(E, H, 3) bias sequences from the parameters (E, H, 3) (module docstring)."""
    if rate is None:
        return beta * _ball(u, 1.0)
    out = [beta * _ball(u[:, 0], 1.0)]
    for t in range(1, u.shape[1]):
        out.append(_ball(out[-1] + rate * _ball(u[:, t], 1.0), beta))
    return torch.stack(out, dim=1)


def _start_parameters(schedule: np.ndarray, beta: float, rate: float | None) -> np.ndarray:
    """Parameters whose sequence starts as close to `schedule` as the parametrisation allows."""
    if rate is None:
        return schedule / max(beta, 1e-300)
    steps = np.diff(schedule, axis=1, prepend=schedule[:, :1])
    steps[:, 0] = schedule[:, 0] / max(beta, 1e-300)
    steps[:, 1:] /= max(rate, 1e-300)
    return steps


@dataclass
class GradientResult:
    metrics: EpisodeMetrics  # the worst sequence's env metrics, per episode
    schedules: np.ndarray  # (E, H, 3) the chosen bias sequence per episode
    start_return: np.ndarray  # (E,) the starting sequence's env return
    port_returns: list  # (iterations,) the sum of the port's returns at each iteration


def searched_gradient_bias(actor, cfg: EnvConfig, episodes: int, seed: int, beta: float, rate: float | None = None,
                           iterations: int = 12, lr: float = 0.01, start: np.ndarray | None = None) -> GradientResult:  # fmt: skip
    """The worst bias sequence within norm `beta` (and rate `rate`) found per episode (seeds
    seed..seed+E-1) by the gradient search of the module docstring; `actor` the policy's torch
    module (obs -> action in [-1, 1]). `start`: the starting sequences (E, H, 3); default
    varying-search's answer, inside the rate cap when there is one."""
    from agents.networks import NumpyPolicy
    from certify.reach.episode_torch import episode_returns

    if not (np.isfinite(beta) and beta >= 0) or (rate is not None and not (np.isfinite(rate) and rate >= 0)):
        raise ValueError(f"the bias norm and rate cap must be finite and >= 0, got {beta!r}, {rate!r}")
    policy = NumpyPolicy(actor)
    if start is None:
        # with a rate cap: varying-search inside the same cap (its caps are per second)
        per_second = None if rate is None else rate / cfg.dt
        start = searched_varying_bias(policy, cfg, episodes, seed, beta, rate=per_second).schedules
    seeds = seed + np.arange(episodes)
    env = UAVDeconflictionVectorEnv(episodes, config=cfg)
    env.reset(seed=[int(s) for s in seeds])
    starts, patterns = env._pos.copy(), env._patterns.copy()
    u = torch.tensor(_start_parameters(np.asarray(start, dtype=np.float64), beta, rate), requires_grad=True)
    opt = torch.optim.Adam([u], lr=lr)
    with torch.no_grad():
        kept = sequence(u, beta, rate).clone()
        kept_ret = episode_returns(actor, cfg, starts, patterns, kept)
    trace = []
    for _ in range(iterations):
        b = sequence(u, beta, rate)
        ret = episode_returns(actor, cfg, starts, patterns, b)
        opt.zero_grad()
        ret.sum().backward()
        opt.step()
        trace.append(float(ret.detach().sum()))
        with torch.no_grad():
            better = ret < kept_ret
            kept[better], kept_ret[better] = b[better].detach(), ret[better].detach()
    with torch.no_grad():  # the last step's sequence too
        b = sequence(u, beta, rate)
        ret = episode_returns(actor, cfg, starts, patterns, b)
        better = ret < kept_ret
        kept[better], kept_ret[better] = b[better], ret[better]
    schedules = kept.numpy()
    flown = _fly(policy, cfg, seeds, schedules)
    first = _fly(policy, cfg, seeds, np.asarray(start, dtype=np.float64))
    worse = flown.reward <= first.reward
    metrics = EpisodeMetrics(*(np.where(worse, getattr(flown, f), getattr(first, f))
                               for f in EpisodeMetrics.__dataclass_fields__))  # fmt: skip
    schedules = np.where(worse[:, None, None], schedules, np.asarray(start, dtype=np.float64))
    return GradientResult(metrics, schedules, first.reward, trace)
