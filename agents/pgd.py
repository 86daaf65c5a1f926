"""PGD observation attack (paper eq. 12, Algorithm 1), batched over states, and a vector-env
wrapper that feeds the attacked observation to the policy.

ℓ∞ ball of radius ε·σ_Φ per dimension (ε in standardized units, σ_Φ the attacker model's
normalizer std, i.e. the expert's replay statistics), uniform random start in the ball, N sign
steps of size ε·σ_Φ/N, projection onto the ball after EVERY step (Algorithm 1 as typeset
overwrites the projected iterate with the unprojected one; not copied). Loss maximized: the
attacked policy's loss L(Φ_adv) = -Q(Φ, π(Φ_adv)), with the nominal DDPG actor-critic by
default (a transfer attack, as in the paper), or any actor-critic (white box).
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.vector import VectorWrapper


def pgd_attack(
    obs: torch.Tensor,
    actor: torch.nn.Module,
    critic: torch.nn.Module,
    eps: float,
    sigma: torch.Tensor,
    steps: int = 10,
    generator: torch.Generator | None = None,
    random_start: bool = True,
    low: float | None = None,
    high: float | None = None,
    rows: torch.Tensor | None = None,
) -> torch.Tensor:
    """Adversarial observations (B, d) within obs ± eps·sigma (and [low, high] if given). rows: a
    (B,) bool mask of the rows to attack (None: all), the others returned unchanged; the random
    start is drawn for all B rows and sliced, so the draws do not depend on `rows`."""
    if eps < 0 or steps < 1:
        raise ValueError(f"PGD needs eps >= 0 and steps >= 1, got {eps}, {steps}")
    obs = obs.detach()
    radius = eps * sigma.reshape(1, -1).to(obs.dtype)
    if eps == 0:
        return obs.clone()
    lo, hi = obs - radius, obs + radius
    if low is not None:
        lo = lo.clamp_min(low)
    if high is not None:
        hi = hi.clamp_max(high)
    full = obs
    u = torch.rand(obs.shape, generator=generator, dtype=obs.dtype) if random_start else None
    if rows is not None:
        obs, lo, hi, u = obs[rows], lo[rows], hi[rows], (u[rows] if u is not None else None)
    x = obs.clone()
    if u is not None:
        x = torch.minimum(torch.maximum(obs + (2 * u - 1) * radius, lo), hi)
    step = radius / steps
    for _ in range(steps):
        x.requires_grad_(True)
        loss = -critic(obs, actor(x)).sum()  # the attacked policy's loss, Q at the clean observation
        (grad,) = torch.autograd.grad(loss, x)
        with torch.no_grad():
            x = torch.minimum(torch.maximum(x + step * grad.sign(), lo), hi)
    if rows is None:
        return x.detach()
    out = full.clone()
    out[rows] = x.detach()
    return out


class PGDObservations(VectorWrapper):
    """Replace every observation of a vector env by its PGD-ε attack (the env itself is untouched:
    true dynamics and reward never see the attack). info gains `clean_obs`."""

    one_episode_per_row = False  # set by envs.rollout.fly: rows whose episode ended are not attacked

    def __init__(self, env, actor, critic, eps: float, sigma, steps: int = 10, seed: int = 0):
        super().__init__(env)
        self.actor, self.critic, self.eps, self.steps = actor, critic, float(eps), int(steps)
        self.sigma = torch.as_tensor(np.asarray(sigma), dtype=torch.float32)
        self.gen = torch.Generator().manual_seed(seed)
        space = env.unwrapped.single_observation_space
        self.low, self.high = float(space.low.min()), float(space.high.max())
        self.ended = None

    def _attack(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(obs, dtype=torch.float32)
        rows = None
        if self.one_episode_per_row and self.ended is not None and self.ended.any():
            rows = torch.as_tensor(~self.ended)  # the ended rows' autoreset observations go unattacked
        adv = pgd_attack(
            x, self.actor, self.critic, self.eps, self.sigma, self.steps, self.gen, low=self.low, high=self.high,
            rows=rows,
        )
        return adv.numpy().astype(np.float64)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.gen.manual_seed(int(seed) + 0x9D)
        obs, info = self.env.reset(seed=seed, options=options)
        info["clean_obs"] = obs
        self.ended = np.zeros(obs.shape[0], dtype=bool)
        return self._attack(obs), info

    def step(self, actions):
        obs, r, term, trunc, info = self.env.step(actions)
        info["clean_obs"] = obs
        out = self._attack(obs)  # the ending step's final observation is still attacked
        self.ended |= np.asarray(term) | np.asarray(trunc)
        return out, r, term, trunc, info
