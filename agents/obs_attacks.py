"""White-box observation attacks on the victim itself, in an ℓ∞ ball of radius ε·σ (σ the
victim's normalizer std), batched over states, and the vector-env wrapper that applies one.

- `RandomNoise`: uniform in the ball (the floor every attack must beat);
- `MaximalActionDifference` (MAD, Zhang et al. 2020): PGD maximizing ||μ(s+δ) - μ(s)||²;
- `CriticPGD`: PGD minimizing the victim's own Q(s, μ(s+δ)), with restarts, keeping per state
  the restart with the lowest Q; `MomentumCriticPGD` the same with momentum and the best iterate;
- `SmoothedCriticPGD`: the same against a smoothed policy (Gaussian noise on the observation
  before the actor): it minimizes Q(s, E_ξ[μ(s+δ+ξ)]) with the expectation over `samples` noise
  draws held fixed during the search (the Smoothed Attack of Sun, Gao & Weng, ICML 2024, attacks
  the smoothed agent's expected action the same way);
The paper's transfer attack (eq. 12, Algorithm 1, through the nominal DDPG in its own σ) is
`agents.pgd.PGDObservations`, the same wrapper the report's `pgd:ε` conditions use.
PGD here: random starts in the ball, signed-gradient steps of 0.3·radius (so the iterate can
cross the ball whatever ε), projection after every step, the best restart kept per state. On the
shipped DDPG (ε = 1, 100 episodes) many short restarts beat few long ones (`bench/attack_restarts.py`:
30 steps x 4 restarts take the return to -71, 10 x 24 to -102): the defaults below are 10 steps x
16 restarts for the critic attack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium.vector import VectorWrapper


def _project(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return torch.minimum(torch.maximum(x, lo), hi)


ROWS_PER_BATCH = 1024  # restarts run together up to this many rows (beyond, the activations leave the cache)


def pgd(obs, radius, loss_fn, steps: int, restarts: int, generator: torch.Generator, step_frac: float = 0.3,
        rows=None, extra: tuple = (), momentum: float = 0.0, best_iterate: bool = False) -> torch.Tensor:  # fmt: skip
    """Maximize loss_fn(x, s, *extra) (per row, (n,)) over the box s ± radius, s the clean
    observations (n, d), from `restarts` random starts of `steps` signed steps of
    step_frac·radius; the best restart per row. obs: (B, d); rows: a (B,) bool mask of the rows to
    attack (None: all), the others returned unchanged; extra: (B, ...) tensors a loss needs per row.

    Restarts run in batches of up to ROWS_PER_BATCH rows (restarts·n for a small n), the random
    starts drawn for the whole (B, d) batch restart after restart and then sliced, and per row the
    first restart of the highest loss is kept: the same draws and the same choice as restarts run
    one after another on every row (a NaN or -inf loss never wins, the clean observation then
    kept). Cost: restarts·n·steps forward-backward passes.

    momentum μ > 0: the signed step follows g ← μ·g + ∇/‖∇‖₁ per row (MI-FGSM, Dong et al. 2018)
    instead of the gradient alone; best_iterate: every iterate's loss competes for the row, not
    only the last one's (a momentum step can overshoot the best point it passed; the loss is
    computed for the gradient anyway, so it costs one more forward pass per restart)."""
    B, d = obs.shape
    u = torch.rand((restarts, B, d), generator=generator, dtype=obs.dtype)
    if rows is not None:
        rows = torch.as_tensor(rows, dtype=torch.bool)
        u, s, extra = u[:, rows], obs[rows], tuple(e[rows] for e in extra)
    else:
        s = obs
    n = s.shape[0]
    best = s.clone()
    best_val = torch.full((n,), -torch.inf, dtype=obs.dtype)
    step = step_frac * radius
    chunk = max(1, min(restarts, ROWS_PER_BATCH // max(n, 1)))
    for r0 in range(0, restarts if n else 0, chunk):
        R = min(chunk, restarts - r0)
        S = s.repeat(R, 1)  # restart-major: row k·n + i is restart r0 + k of row i
        E = tuple(e.repeat(R, *([1] * (e.dim() - 1))) for e in extra)
        lo, hi = S - radius, S + radius
        x = _project(S + (2 * u[r0:r0 + R].reshape(-1, d) - 1) * radius, lo, hi)
        velocity = torch.zeros_like(x) if momentum > 0 else None
        for _ in range(steps):
            x.requires_grad_(True)
            loss = loss_fn(x, S, *E)
            (g,) = torch.autograd.grad(loss.sum(), x)
            with torch.no_grad():
                if best_iterate:
                    _keep_best(loss.detach(), x.detach(), R, n, best, best_val)
                if velocity is not None:
                    velocity = momentum * velocity + g / g.abs().sum(dim=1, keepdim=True).clamp_min(1e-30)
                    g = velocity
                x = _project(x + step * g.sign(), lo, hi)
        with torch.no_grad():
            _keep_best(loss_fn(x, S, *E), x, R, n, best, best_val)
    if rows is None:
        return best.detach()
    out = obs.clone()
    out[rows] = best
    return out.detach()


def _keep_best(val: torch.Tensor, x: torch.Tensor, R: int, n: int, best: torch.Tensor, best_val: torch.Tensor) -> None:
    """Per row, replace best/best_val (in place) by the first of R candidates (restart-major
    (R·n,) losses of the (R·n, d) points x) whose loss beats it; a NaN loss never wins."""
    val = val.reshape(R, n)
    val = torch.where(torch.isnan(val), torch.tensor(-torch.inf, dtype=val.dtype), val)
    k = torch.argmax(val, dim=0)  # the first of the maxima, as `>` one restart after another keeps it
    top = val.max(dim=0).values
    better = top > best_val
    best[better] = x.reshape(R, n, -1)[k, torch.arange(n)][better]
    best_val[better] = top[better]


@dataclass
class RandomNoise:
    eps: float
    name = "random"

    def perturb(self, obs, victim, radius, gen, rows=None):
        return obs + (2 * torch.rand(obs.shape, generator=gen, dtype=obs.dtype) - 1) * radius  # cheap: every row


@dataclass
class MaximalActionDifference:
    eps: float
    steps: int = 10
    restarts: int = 8
    name = "mad"

    def perturb(self, obs, victim, radius, gen, rows=None):
        with torch.no_grad():
            a0 = victim.actor(obs if rows is None else obs[torch.as_tensor(rows)])
        if rows is not None:  # a0 only where it is needed, spread back to the batch for pgd's slicing
            full = torch.zeros((obs.shape[0], a0.shape[1]), dtype=a0.dtype)
            full[torch.as_tensor(rows)] = a0
            a0 = full
        return pgd(obs, radius, lambda x, s, a: ((victim.actor(x) - a) ** 2).sum(dim=1), self.steps, self.restarts, gen,
                   rows=rows, extra=(a0,))  # fmt: skip


@dataclass
class CriticPGD:
    eps: float
    steps: int = 10
    restarts: int = 16
    name = "critic"

    def perturb(self, obs, victim, radius, gen, rows=None):
        # Q at the TRUE state of the action taken from the attacked one: what the victim loses
        return pgd(obs, radius, lambda x, s: -victim.critic(s, victim.actor(x)), self.steps, self.restarts, gen, rows=rows)


@dataclass
class MomentumCriticPGD:
    """Critic PGD with momentum (μ 0.5) and the best iterate kept, 10 steps x 48 restarts: on the
    shipped DDPG (ε = 1, density 1, 100 episodes, 2026-12-24) it takes 1.63x the lost return of the
    critic attack's default, 10 x 16 without either (-125.50 against -93.49; bench/attack_restarts.py
    flies each step rule in one run). About 3x the critic attack's cost."""

    eps: float
    steps: int = 10
    restarts: int = 48
    momentum: float = 0.5
    best_iterate: bool = True
    name = "momentum"

    def perturb(self, obs, victim, radius, gen, rows=None):
        return pgd(obs, radius, lambda x, s: -victim.critic(s, victim.actor(x)), self.steps, self.restarts, gen, rows=rows,
                   momentum=self.momentum, best_iterate=self.best_iterate)  # fmt: skip


@dataclass
class SmoothedCriticPGD:
    eps: float
    noise_scale: np.ndarray  # (d,) the smoothing noise's std per coordinate, in raw observation units
    samples: int = 8
    steps: int = 10
    restarts: int = 4
    name = "smoothed-critic"

    def perturb(self, obs, victim, radius, gen, rows=None):
        scale = torch.as_tensor(np.asarray(self.noise_scale), dtype=obs.dtype).reshape(1, 1, -1)
        xi = scale * torch.randn((self.samples, *obs.shape), generator=gen, dtype=obs.dtype)  # (M, B, d)

        def loss(x, s, noise):  # minus Q at the true state of the smoothed policy's expected action
            n = x.shape[0]  # noise: (n, M, d), the draws of each row
            mean_action = victim.actor((x[:, None] + noise).reshape(-1, x.shape[1])).reshape(n, self.samples, -1)
            return -victim.critic(s, mean_action.mean(dim=1))

        return pgd(obs, radius, loss, self.steps, self.restarts, gen, rows=rows,
                   extra=(xi.transpose(0, 1),))  # fmt: skip


class BudgetedBurst(VectorWrapper):
    """An observation attack that spends a total ℓ2 budget over the episode (normalised units,
    x / σ_norm: the smoothing certificate's threat) where it matters: only while the observed
    nearest obstacle's centre lies within `trigger` of the UAV, with an ℓ∞ radius of `eps`
    (σ_norm units) per step, each row's step cut down (scaled toward the clean observation) so
    that the episode's total never exceeds `budget`. Adaptive: it sees only the observations.
    info gains `clean_obs` and `attack_spent` (each row's ℓ2 spent so far)."""

    def __init__(self, env, attack, victim, budget: float, trigger: float, seed: int = 0) -> None:
        super().__init__(env)
        self.attack, self.victim, self.budget, self.trigger = attack, victim, float(budget), float(trigger)
        sigma = victim.normalizer.std.detach().to(torch.float32).reshape(1, -1)
        self.radius = float(attack.eps) * sigma
        self.sigma = sigma.numpy().astype(np.float64)  # the normalised units the budget is counted in
        self.gen = torch.Generator().manual_seed(seed)
        self.spent2 = np.zeros(env.num_envs)

    def _apply(self, obs: np.ndarray) -> np.ndarray:
        left = np.sqrt(np.maximum(self.budget**2 - self.spent2, 0.0))
        rows = np.flatnonzero((np.linalg.norm(obs[:, 3:6], axis=1) < self.trigger) & (left > 0))
        if rows.size == 0 or self.attack.eps == 0:
            return obs
        x = torch.as_tensor(obs[rows], dtype=torch.float32)
        adv = self.attack.perturb(x, self.victim, self.radius, self.gen).detach().numpy().astype(np.float64)
        delta = (adv - obs[rows]) / self.sigma  # normalised units
        n = np.linalg.norm(delta, axis=1)
        scale = np.where(n > left[rows], left[rows] / np.maximum(n, 1e-300), 1.0)
        out = obs.copy()
        out[rows] = obs[rows] + (scale[:, None] * delta) * self.sigma
        self.spent2[rows] += (scale * n) ** 2
        return out

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.gen.manual_seed(int(seed) + 0xB5)
        obs, info = self.env.reset(seed=seed, options=options)
        self.spent2 = np.zeros(obs.shape[0])
        info["clean_obs"] = obs
        out = self._apply(obs)
        info["attack_spent"] = np.sqrt(self.spent2)
        return out, info

    def step(self, actions):
        obs, r, term, trunc, info = self.env.step(actions)
        info["clean_obs"] = obs
        out = self._apply(obs)
        info["attack_spent"] = np.sqrt(self.spent2)
        return out, r, term, trunc, info


class ObservationAttack(VectorWrapper):
    """Feed the victim the attacked observation of every state (true dynamics and reward never see
    it); the ball is ε·σ_victim. info gains `clean_obs`."""

    one_episode_per_row = False  # set by envs.rollout.fly: rows whose episode ended are not attacked

    def __init__(self, env, attack, victim, seed: int = 0) -> None:
        super().__init__(env)
        self.attack, self.victim = attack, victim
        self.radius = float(attack.eps) * victim.normalizer.std.detach().to(torch.float32).reshape(1, -1)
        self.gen = torch.Generator().manual_seed(seed)
        self.ended = None

    def _apply(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(obs, dtype=torch.float32)
        if self.attack.eps == 0:
            return obs
        rows = None
        if self.one_episode_per_row and self.ended is not None and self.ended.any():
            rows = torch.as_tensor(~self.ended)  # the ended rows' autoreset observations go unattacked
        adv = self.attack.perturb(x, self.victim, self.radius, self.gen, rows=rows)
        return adv.detach().numpy().astype(np.float64)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.gen.manual_seed(int(seed) + 0xA7)
        obs, info = self.env.reset(seed=seed, options=options)
        info["clean_obs"] = obs
        self.ended = np.zeros(obs.shape[0], dtype=bool)
        return self._apply(obs), info

    def step(self, actions):
        obs, r, term, trunc, info = self.env.step(actions)
        info["clean_obs"] = obs
        out = self._apply(obs)  # the ending step's final observation is still attacked
        self.ended |= np.asarray(term) | np.asarray(trunc)
        return out, r, term, trunc, info
