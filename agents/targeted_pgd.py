"""Action-targeted PGD: pull the victim's action toward a target inside its action box, the target
chosen by rollouts on episodes disjoint from every evaluation (a causal attacker: it never
re-flies the scored episode; it learned its target beforehand, as the learned adversary learns its
network).

A target gives each action output one mode: `free` (not pulled), `low` or `high` (that end of the
box), or `opposite` (the end of the box away from the clean action's side of the box's middle:
a target that moves with the state, e.g. the torque opposite to the one the controller wants).
The perturbation minimises Σ_j m_j ((μ_j(s+δ) - t_j) / w_j)² over the ℓ∞ ball (m_j = 1 for a
pulled output, w_j the box's half width), by momentum PGD with restarts, the best iterate kept
(agents.obs_attacks.pgd). Unlike the critic attack it needs no Q-function, and unlike MAD it has
a direction: a myopic attack that any short-term recovery of the victim undoes is not what it
optimises for; the rollouts measure the whole episode's loss.

The search (`train`): every candidate target (all 4^d - 1 mode patterns for d <= 3 action
outputs; for larger d, one output pulled at a time plus the three joint patterns, 3d + 3) flown
with a cheap PGD (`screen_steps` x `screen_restarts`) on `search_episodes` episodes; the `keep`
lowest re-flown at the attack's own strength on `confirm_episodes` other episodes; the lowest
mean return there wins. Episode seeds start at agents.learned_cache.TRAIN_SEED (above every
evaluation seed range). Measured: bench/attack_targeted.py.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import learned_cache
from .obs_attacks import pgd

FORMAT = "certify-rl/targeted-attack"
MODES = ("free", "low", "high", "opposite")
FULL_SEARCH_OUTPUTS = 3  # up to this many outputs every mode pattern is a candidate (4^3 - 1 = 63)


@dataclass(frozen=True)
class TargetedConfig:
    steps: int = 10  # the attack's PGD: steps x restarts, momentum, the best iterate kept
    restarts: int = 8
    momentum: float = 0.5
    search_episodes: int = 16
    screen_steps: int = 5
    screen_restarts: int = 2
    keep: int = 4
    confirm_episodes: int = 32
    density: int | None = None  # obstacles during the search (None: the victim's env config); the suite sets its own
    faithful: bool | None = None
    seed: int = learned_cache.TRAIN_SEED


class Target(torch.nn.Module):
    """A chosen target: `body.modes`, (d,) float32 indices into MODES (a module, so the learned
    cache stores, hashes and checks it as it does a network's weights)."""

    def __init__(self, d: int, modes=None) -> None:
        super().__init__()
        self.body = torch.nn.Module()
        self.body.register_buffer("modes", torch.zeros(d) if modes is None else torch.as_tensor(modes, dtype=torch.float32))

    @property
    def pattern(self) -> tuple[int, ...]:
        return tuple(int(m) for m in self.body.modes)

    def describe(self) -> str:
        """e.g. 'output 0 high, output 1 low' (free outputs left out)."""
        return ", ".join(f"output {j} {MODES[m]}" for j, m in enumerate(self.pattern) if m) or "nothing"


def candidates(d: int) -> list[tuple[int, ...]]:
    """Every target pattern the search flies for d action outputs (see the module docstring)."""
    if d <= FULL_SEARCH_OUTPUTS:
        return [p for p in itertools.product(range(len(MODES)), repeat=d) if any(p)]
    single = [tuple(m if j == i else 0 for j in range(d)) for i in range(d) for m in (1, 2, 3)]
    return single + [(m,) * d for m in (1, 2, 3)]


def target_actions(pattern, clean: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(target, mask), each (B, d), for the clean actions `clean` (B, d) under `pattern`."""
    modes = torch.as_tensor(pattern, dtype=torch.long).reshape(1, -1).expand_as(clean)
    opposite = torch.where(clean > (low + high) / 2, low, high)
    target = torch.where(modes == 1, low, torch.where(modes == 2, high, opposite))
    return target, (modes > 0).to(clean.dtype)


def _action_dim(victim) -> int:
    return victim.actor(torch.zeros(1, victim.normalizer.std.numel())).shape[1]


def _box(victim, d: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The victim's action box as (1, d) rows."""
    low, high = learned_cache.action_box(victim)
    as_row = lambda v: torch.as_tensor(np.broadcast_to(np.asarray(v, np.float64), (d,)).copy(), dtype=torch.float32)  # noqa: E731
    return as_row(low).reshape(1, -1), as_row(high).reshape(1, -1)


@dataclass
class TargetedPGD:
    """The perturbation: momentum PGD toward the target's actions (see the module docstring)."""

    eps: float
    target: Target
    steps: int = 10
    restarts: int = 8
    momentum: float = 0.5
    name = "targeted"

    def perturb(self, obs, victim, radius, gen, rows=None):
        with torch.no_grad():
            clean = victim.actor(obs)  # every row: the target of an ended row is never used
        low, high = _box(victim, clean.shape[1])
        t, mask = target_actions(self.target.pattern, clean, low, high)
        w = ((high - low) / 2).clamp_min(1e-12)

        def loss(x, s, t, mask):
            return -((((victim.actor(x) - t) / w) ** 2) * mask).sum(dim=1)

        return pgd(obs, radius, loss, self.steps, self.restarts, gen, rows=rows, extra=(t, mask),
                   momentum=self.momentum, best_iterate=True)  # fmt: skip


class _Returns:
    """An envs.rollout.fly observer: each row's undiscounted return over its one episode."""

    def reset(self, obs, info) -> None:
        self.total = np.zeros(obs.shape[0])

    def step(self, t, s, active) -> None:
        self.total[active] += np.asarray(s.reward, np.float64)[active]


def _mean_return(victim, env_config, attack, episodes: int, seed: int) -> float:
    from envs.rollout import fly

    from .obs_attacks import ObservationAttack

    base = learned_cache.vector_env(env_config, episodes)
    env = ObservationAttack(base, attack, victim, seed=seed)
    rec = _Returns()
    limit = getattr(env_config, "max_steps", None) or base.limit  # the UAV config's, else the Gymnasium env's time limit

    def act(o):
        with torch.no_grad():
            return victim.actor(torch.as_tensor(o, dtype=torch.float32)).double().numpy()

    fly(env, act, int(limit), [rec], seed=seed)
    env.close()
    return float(rec.total.mean())


def search(victim, env_config, eps: float, cfg: TargetedConfig, progress: bool = False) -> tuple[Target, dict]:
    """The target and the search's record {pattern text: (screen mean, confirm mean or None)}."""
    from common.progress import progress as progress_bar

    d = _action_dim(victim)
    pool = candidates(d)
    screen = {}
    for p in progress_bar(pool, desc="targeted attack: search", enabled=progress):
        cheap = TargetedPGD(eps, Target(d, p), cfg.screen_steps, cfg.screen_restarts, cfg.momentum)
        screen[p] = _mean_return(victim, env_config, cheap, cfg.search_episodes, cfg.seed)
    finalists = sorted(pool, key=lambda p: (screen[p], p))[: cfg.keep]
    confirm = {p: _mean_return(victim, env_config, TargetedPGD(eps, Target(d, p), cfg.steps, cfg.restarts, cfg.momentum),
                               cfg.confirm_episodes, cfg.seed + 100_000) for p in finalists}  # fmt: skip
    best = min(finalists, key=lambda p: (confirm[p], p))
    record = {Target(d, p).describe(): (screen[p], confirm.get(p)) for p in pool}
    return Target(d, best), record


def train(victim, env_config, eps: float, cfg: TargetedConfig, progress: bool = False) -> Target:
    with learned_cache.isolated(cfg.seed):
        return search(victim, env_config, eps, cfg, progress)[0]


def cached(victim_path, eps: float, cache: Path, cfg: TargetedConfig = TargetedConfig(), progress: bool = False) -> Path:
    """The cached target's sidecar for (victim weights, eps, cfg), searching it if absent."""
    return learned_cache.cached(victim_path, eps, cache, cfg, FORMAT, "targeted", train, progress)


def load(side: Path, victim) -> Target:
    """The cached target of `victim` (refused unless searched for its weights and every mode is
    one of MODES, not all free)."""
    d = _action_dim(victim)
    target = learned_cache.load_checked(side, FORMAT, victim, "targeted attack", lambda doc: Target(d))
    modes = target.body.modes
    if not bool(((modes == modes.round()) & (modes >= 0) & (modes < len(MODES))).all()) or not bool((modes > 0).any()):
        raise ValueError(f"{side}: its target modes {modes.tolist()} are not a target (each one of 0..3, one above 0)")
    return target

