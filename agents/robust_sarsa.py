"""Robust Sarsa (Zhang et al. 2020, "Robust Deep RL against Adversarial Perturbations on State
Observations", Sec. 6): learn Q^π of a FIXED victim π from its own rollouts, with a smoothness
regulariser on the ε-ball, then attack with PGD against that Q. The critic attack for a victim
whose critic the attacker does not have (a learned attack: it needs only the actor's outputs).

Sarsa target: r + γ (1 - d) Q'(s', π(s')) on transitions of π with Gaussian action noise (for
coverage of the action space); regulariser κ·E[(Q(s+δ, a) - Q(s, a))²], δ one signed step from a random start in the
ball ε·σ (σ the victim's normaliser std). Trained once per (victim weights, ε, config) and cached
as safetensors + a JSON sidecar naming the victim's weight hash and the training command; a
cached model is reused only when all three match. Trained in the learned attacks'
isolated context (learned_cache.isolated: one thread, a private seeded copy of torch's stream).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import learned_cache
from .networks import Critic
from .obs_attacks import pgd

FORMAT = "certify-rl/robust-sarsa"


@dataclass(frozen=True)
class RobustSarsaConfig:
    envs: int = 64
    rollout_steps: int = 1000  # steps of the 64 envs: about 64,000 transitions
    updates: int = 20000
    batch: int = 256
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    kappa: float = 0.1
    # wide action noise (clipped to [-1, 1]): PGD moves the victim's action far from its own, where
    # a Q learned from near-policy actions only extrapolates (on the shipped DDPG at ε = 1: noise
    # 0.2 gives an attack to -53, 0.7 to -66, 1.2 to -77, 2.0 to -88; its own critic's, -93)
    action_noise: float = 2.0
    density: int | None = None  # obstacles during training (None: the victim's env config); the suite sets its own
    faithful: bool | None = None  # the spoofing mode during training (None: the victim's)
    seed: int = learned_cache.TRAIN_SEED


def collect(victim, env_config, cfg: RobustSarsaConfig) -> dict[str, torch.Tensor]:
    """On-policy transitions of the victim (plus action noise) on the clean batched env."""
    from envs.rollout import steps

    env = learned_cache.vector_env(env_config, cfg.envs)
    lo, hi = learned_cache.action_box(victim)
    rng = np.random.default_rng([cfg.seed, 0x5A25A])
    obs, _ = env.reset(seed=cfg.seed)
    buf = {k: [] for k in ("obs", "act", "rew", "next_obs", "done")}

    def noisy_victim(o: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            a = victim.actor(torch.as_tensor(o, dtype=torch.float32)).numpy().astype(np.float64)
        return np.clip(a + cfg.action_noise * rng.standard_normal(a.shape), lo, hi)

    for _, s in zip(range(cfg.rollout_steps), steps(env, noisy_victim, obs), strict=False):
        keep = s.stored  # a reset step (next-step autoreset) is no transition
        for k, v in (("obs", s.obs), ("act", s.action), ("rew", s.reward), ("next_obs", s.next_obs),
                     ("done", s.terminated.astype(float))):  # fmt: skip
            buf[k].append(np.asarray(v)[keep])
    return {k: torch.as_tensor(np.concatenate(v), dtype=torch.float32) for k, v in buf.items()}


def _hidden(victim) -> tuple[int, ...]:
    """Q^π's hidden sizes: the victim critic's where it has one of this toolkit's, else (256, 256)
    (an actor-only checkpoint, a foreign model's V-net)."""
    modules = getattr(victim, "modules", None)
    critic = modules.get("critic") if isinstance(modules, dict) else getattr(victim, "critic", None)
    return tuple(getattr(critic, "hidden", (256, 256)))


def train(victim, env_config, eps: float, cfg: RobustSarsaConfig, progress: bool = False) -> Critic:
    """Q^π with the smoothness regulariser on the ball eps·σ. Cost: cfg.updates gradient steps."""
    with learned_cache.isolated(cfg.seed):  # same config, same model, whatever the machine's core count
        return _train(victim, env_config, eps, cfg, progress)


def _train(victim, env_config, eps: float, cfg: RobustSarsaConfig, progress: bool) -> Critic:
    from common.progress import progress as progress_bar

    data = collect(victim, env_config, cfg)
    n = data["obs"].shape[0]
    q = Critic(victim.actor.obs_dim, victim.actor.act_dim, _hidden(victim), victim.normalizer)
    target = copy.deepcopy(q)
    opt = torch.optim.Adam(q.body.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    radius = float(eps) * victim.normalizer.std.detach().float().reshape(1, -1)
    with torch.no_grad():
        next_act = victim.actor(data["next_obs"])
    for _ in progress_bar(range(cfg.updates), desc="robust sarsa", enabled=progress):
        i = torch.randint(0, n, (cfg.batch,), generator=gen)
        s, a, r, s2, d = (data[k][i] for k in ("obs", "act", "rew", "next_obs", "done"))
        with torch.no_grad():
            y = r + cfg.gamma * (1.0 - d) * target(s2, next_act[i])
        q_sa = q(s, a)
        loss = torch.mean((q_sa - y) ** 2)
        if cfg.kappa > 0 and eps > 0:
            x = s + (2 * torch.rand(s.shape, generator=gen) - 1) * radius
            x.requires_grad_(True)
            (g,) = torch.autograd.grad(((q(x, a) - q_sa.detach()) ** 2).sum(), x)
            x = torch.minimum(torch.maximum((x + radius * g.sign()).detach(), s - radius), s + radius)
            loss = loss + cfg.kappa * torch.mean((q(x, a) - q_sa) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            for p, tp in zip(q.body.parameters(), target.body.parameters(), strict=True):
                tp.mul_(1 - cfg.tau).add_(cfg.tau * p)
    return q.eval()


def cached(victim_path, eps: float, cache: Path, cfg: RobustSarsaConfig = RobustSarsaConfig(), progress: bool = False) -> Path:
    """The cached model's sidecar for (victim weights, eps, cfg), training it if absent."""
    return learned_cache.cached(victim_path, eps, cache, cfg, FORMAT, "robust_sarsa", train, progress)


def load(side: Path, victim) -> Critic:
    """The cached Q^π for this victim (refused unless it was trained on these weights)."""
    return learned_cache.load_checked(side, FORMAT, victim, "robust-sarsa model", lambda doc: Critic(
        victim.actor.obs_dim, victim.actor.act_dim, _hidden(victim), victim.normalizer))


@dataclass
class SarsaPGD:
    """PGD minimizing the learned Q^π(s, π(s + δ)) (10 steps x 16 restarts, as CriticPGD)."""

    eps: float
    q: torch.nn.Module
    steps: int = 10
    restarts: int = 16
    name = "sarsa"

    def perturb(self, obs, victim, radius, gen, rows=None):
        return pgd(obs, radius, lambda x, s: -self.q(s, victim.actor(x)), self.steps, self.restarts, gen, rows=rows)
