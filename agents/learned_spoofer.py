"""The learned GNSS spoofer: an RL agent (DDPG) that commands the bias's rate of change under the
dynamic attack's own constraints (norm ζ_p = the budget, rate r_max, acceleration a_max: the
projection of `envs.commanded_spoofing.CommandedSpoofingAttack`, so every bias it flies is one the luring
attack could fly), in the physically faithful mode (the flow field runs on the perceived
position), rewarded with the victim's lost return plus `conflict_weight` per conflict step.

Where the hand-written luring attack pushes the perceived position away from the nearest obstacle
by a fixed rule, this one learns which bias sequence costs the victim most. It sees the true state
(the features of `CommandedSpoofingAttack`), never the victim's networks: a black-box attacker
that may run the victim (as the other learned attacks do) to train.

Trained once per (victim weights, budget, config: density and mode included) and cached as
safetensors + a JSON sidecar like the other learned attacks (agents/learned_cache.py); torch runs
single-threaded and the global RNG is left alone.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import learned_cache
from .ddpg_update import ddpg_update
from .networks import Actor, Critic, NumpyPolicy

FORMAT = "certify-rl/learned-spoofer"


@dataclass(frozen=True)
class SpooferConfig:
    density: int = 4  # obstacles during training: set it to the evaluation's density
    faithful: bool = True  # the flow field on the perceived position (the mode where spoofing can lure)
    envs: int = 64
    steps: int = 30000  # batched env steps (about 1.9 million transitions)
    warmup: int = 200
    batch: int = 256
    buffer: int = 400_000
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    noise: float = 0.3
    conflict_weight: float = 1.0
    hidden: tuple[int, int] = (128, 128)
    seed: int = learned_cache.TRAIN_SEED


def _networks(hidden) -> tuple[Actor, Critic]:
    from envs.commanded_spoofing import CommandedSpoofingAttack

    d = CommandedSpoofingAttack.FEATURES
    return Actor(d, 3, hidden), Critic(d, 3, hidden)  # features are scaled already: identity normalizers


class _Exploring:
    """The controller during training: the actor plus Gaussian noise (uniform during warm-up);
    keeps the last features and commands for the replay buffer."""

    def __init__(self, actor: Actor, rng: np.random.Generator, noise: float) -> None:
        self.actor, self.rng, self.noise, self.random = actor, rng, noise, True
        self.f = self.u = None

    def __call__(self, f: np.ndarray) -> np.ndarray:
        if self.random:
            u = self.rng.uniform(-1.0, 1.0, (f.shape[0], 3))
        else:
            with torch.no_grad():
                u = self.actor(torch.as_tensor(f, dtype=torch.float32)).double().numpy()
            u = np.clip(u + self.noise * self.rng.standard_normal(u.shape), -1.0, 1.0)
        self.f, self.u = f.copy(), u
        return u


def train(victim, env_config, zeta: float, cfg: SpooferConfig, progress: bool = False) -> Actor:
    with learned_cache.isolated(cfg.seed):
        return _train(victim, env_config, zeta, cfg, progress)


def _train(victim, env_config, zeta: float, cfg: SpooferConfig, progress: bool) -> Actor:
    from common.progress import progress as progress_bar
    from envs import EnvConfig
    from envs.commanded_spoofing import CommandedSpoofingAttack
    from envs.rollout import steps
    from envs.spoofing import VectorSpoofingWrapper
    from envs.vector_env import UAVDeconflictionVectorEnv

    if not zeta > 0:
        raise ValueError(f"the learned spoofer needs a budget > 0, got {zeta!r}")
    actor, critic = _networks(cfg.hidden)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    opt_a = torch.optim.Adam(actor.body.parameters(), lr=cfg.lr_actor)
    opt_c = torch.optim.Adam(critic.body.parameters(), lr=cfg.lr_critic)
    ecfg = EnvConfig.from_dict({**env_config.to_dict(), "num_obstacles": cfg.density, "spoof_planner": cfg.faithful})
    ctl = _Exploring(actor, np.random.default_rng([cfg.seed, 0x5B00F]), cfg.noise)
    env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(cfg.envs, config=ecfg),
                                CommandedSpoofingAttack(ctl, zeta_p=zeta, dt=ecfg.dt))  # fmt: skip
    policy = NumpyPolicy(victim.actor)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    d, size, n, ptr = CommandedSpoofingAttack.FEATURES, cfg.buffer, 0, 0
    buf = {"s": np.zeros((size, d), np.float32), "a": np.zeros((size, 3), np.float32), "r": np.zeros(size, np.float32),
           "s2": np.zeros((size, d), np.float32), "done": np.zeros(size, np.float32)}  # fmt: skip
    obs, _ = env.reset(seed=cfg.seed)
    has_prev = np.zeros(cfg.envs, dtype=bool)
    prev_f = prev_u = None
    taken = [0]

    def victim(o: np.ndarray) -> np.ndarray:
        ctl.random = taken[0] < cfg.warmup  # the spoofer commands inside this step's env.step
        taken[0] += 1
        return policy(o)

    bar = progress_bar(range(cfg.steps), desc="learned spoofer", enabled=progress)
    for t, s in zip(bar, steps(env, victim, obs), strict=False):
        r, term, info = s.reward, s.terminated, s.info
        # the command recorded in this step sets the bias of the NEXT observation, so this step's
        # reward belongs to the previous command; a row's first step after a reset flew bias 0
        started = np.asarray(info["episode_start"])
        for i in np.flatnonzero(has_prev & ~started):
            buf["s"][ptr], buf["a"][ptr], buf["s2"][ptr] = prev_f[i], prev_u[i], ctl.f[i]
            buf["r"][ptr] = -r[i] + cfg.conflict_weight * float(info["conflict"][i])
            buf["done"][ptr] = float(term[i])
            ptr = (ptr + 1) % size
            n = min(n + 1, size)
        prev_f, prev_u, has_prev = ctl.f, ctl.u, ~started
        if t < cfg.warmup or n < cfg.batch:
            continue
        i = torch.randint(0, n, (cfg.batch,), generator=gen).numpy()
        batch = tuple(torch.as_tensor(buf[k][i]) for k in ("s", "a", "r", "s2", "done"))
        ddpg_update(actor, critic, actor_t, critic_t, opt_a, opt_c, batch, cfg.gamma, cfg.tau)
    return actor.eval()


def cached(victim_path, zeta: float, cache: Path, cfg: SpooferConfig = SpooferConfig(), progress: bool = False) -> Path:
    """The cached spoofer's sidecar for (victim weights, budget, cfg), training it if absent."""
    return learned_cache.cached(victim_path, zeta, cache, cfg, FORMAT, "spoofer", train, progress)


def load(side: Path, victim) -> Actor:
    return learned_cache.load_checked(side, FORMAT, victim, "learned spoofer",
                                      lambda doc: _networks(learned_cache.hidden_sizes(doc, side))[0])


def spoofing_wrapper(actor: Actor, zeta: float):
    """env -> the vector env spoofed by this learned spoofer with norm cap `zeta` (the dynamic
    attack's rate and acceleration caps). As a threat within budget `zeta` its applied offset is its
    bias, ||b|| <= zeta at every step; the receiver's noise is the environment's, outside the budget
    (envs/receiver.py), and the spoofer trains in the victim's environment, receiver included.
    `zeta` 0 is no attack."""
    from envs.commanded_spoofing import CommandedSpoofingAttack
    from envs.spoofing import VectorSpoofingWrapper

    control = NumpyPolicy(actor)

    def wrap(env):
        if zeta == 0:
            return env
        return VectorSpoofingWrapper(env, CommandedSpoofingAttack(control, zeta_p=zeta, dt=env.unwrapped.config.dt))

    return wrap
