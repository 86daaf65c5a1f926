"""The learned optimal observation adversary (the SA-MDP optimal attack of Zhang et al. 2020; as in
ATLA / PA-AD): an RL agent (DDPG) whose action is the perturbation, δ = ε·σ ⊙ a with a ∈ [-1, 1]^d
(the ℓ∞ ball of the other attacks), which sees the true observation, and whose reward is the
victim's negated reward. Unlike the PGD attacks it is not myopic: it learns which perturbation
costs the victim most over the rest of the episode.

Trained once per (victim weights, ε, config) on the clean batched env and cached as safetensors +
a JSON sidecar (the victim's weight hash, the config, the training command), like Robust Sarsa's
Q (agents/robust_sarsa.py); torch runs single-threaded and the global RNG is left alone.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import learned_cache
from .ddpg_update import ddpg_update
from .networks import Actor, Critic

FORMAT = "certify-rl/learned-adversary"


@dataclass(frozen=True)
class AdversaryConfig:
    envs: int = 64
    # batched env steps: 3.2 million transitions, about 210 s on one core. On the shipped DDPG at ε = 1:
    # 1,000 steps give an attack to -72, 6,000 to -84, 20,000 to -104, 50,000 to -121 (critic PGD: -93)
    steps: int = 50000
    warmup: int = 200  # steps of uniform random perturbations first
    batch: int = 256
    updates_per_step: int = 1
    buffer: int = 400_000
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    noise: float = 0.3
    hidden: tuple[int, int] = (128, 128)
    density: int | None = None  # obstacles during training (None: the victim's env config); the suite sets its own
    faithful: bool | None = None  # the spoofing mode during training (None: the victim's)
    seed: int = learned_cache.TRAIN_SEED


def train(victim, env_config, eps: float, cfg: AdversaryConfig, progress: bool = False) -> Actor:
    with learned_cache.isolated(cfg.seed):
        return _train(victim, env_config, eps, cfg, progress)


def _train(victim, env_config, eps: float, cfg: AdversaryConfig, progress: bool) -> Actor:
    from common.progress import progress as progress_bar
    from envs.rollout import steps

    d = victim.actor.obs_dim
    actor = Actor(d, d, cfg.hidden, victim.normalizer)
    critic = Critic(d, d, cfg.hidden, victim.normalizer)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    opt_a = torch.optim.Adam(actor.body.parameters(), lr=cfg.lr_actor)
    opt_c = torch.optim.Adam(critic.body.parameters(), lr=cfg.lr_critic)
    radius = (float(eps) * victim.normalizer.std.detach().double().numpy())[None]
    env = learned_cache.vector_env(env_config, cfg.envs)
    rng = np.random.default_rng([cfg.seed, 0xADE])
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    size, n, ptr = cfg.buffer, 0, 0
    buf = {"s": np.zeros((size, d), np.float32), "a": np.zeros((size, d), np.float32), "r": np.zeros(size, np.float32),
           "s2": np.zeros((size, d), np.float32), "done": np.zeros(size, np.float32)}  # fmt: skip
    obs, _ = env.reset(seed=cfg.seed)
    perturb = {"t": 0, "a": None}  # the adversary's action of the step being taken

    def attacked_victim(o: np.ndarray) -> np.ndarray:
        if perturb["t"] < cfg.warmup:
            a = rng.uniform(-1.0, 1.0, (cfg.envs, d))
        else:
            with torch.no_grad():
                a = actor(torch.as_tensor(o, dtype=torch.float32)).double().numpy()
            a = np.clip(a + cfg.noise * rng.standard_normal(a.shape), -1.0, 1.0)
        perturb["t"], perturb["a"] = perturb["t"] + 1, a
        with torch.no_grad():
            return victim.actor(torch.as_tensor(o + radius * a, dtype=torch.float32)).double().numpy()

    bar = progress_bar(range(cfg.steps), desc="learned adversary", enabled=progress)
    for t, s in zip(bar, steps(env, attacked_victim, obs), strict=False):
        a = perturb["a"]
        for i in np.flatnonzero(s.stored):  # a reset step (next-step autoreset) is no transition
            buf["s"][ptr], buf["a"][ptr], buf["r"][ptr] = s.obs[i], a[i], -s.reward[i]
            buf["s2"][ptr], buf["done"][ptr] = s.next_obs[i], float(s.terminated[i])
            ptr = (ptr + 1) % size
            n = min(n + 1, size)
        if t < cfg.warmup:
            continue
        for _ in range(cfg.updates_per_step):
            i = torch.randint(0, n, (cfg.batch,), generator=gen).numpy()
            batch = tuple(torch.as_tensor(buf[k][i]) for k in ("s", "a", "r", "s2", "done"))
            ddpg_update(actor, critic, actor_t, critic_t, opt_a, opt_c, batch, cfg.gamma, cfg.tau)
    return actor.eval()


def cached(victim_path, eps: float, cache: Path, cfg: AdversaryConfig = AdversaryConfig(), progress: bool = False) -> Path:
    """The cached model's sidecar for (victim weights, eps, cfg), training it if absent."""
    return learned_cache.cached(victim_path, eps, cache, cfg, FORMAT, "adversary", train, progress)


def load(side: Path, victim) -> Actor:
    d = victim.actor.obs_dim
    return learned_cache.load_checked(side, FORMAT, victim, "learned adversary", lambda doc: Actor(
        d, d, learned_cache.hidden_sizes(doc, side), victim.normalizer))


@dataclass
class LearnedPerturbation:
    """δ = radius ⊙ adversary(s): the learned adversary's action, inside the ball by construction."""

    eps: float
    adversary: torch.nn.Module
    name = "adversary"

    def perturb(self, obs, victim, radius, gen, rows=None):  # one forward pass: every row
        with torch.no_grad():
            return obs + radius * self.adversary(obs)
