"""A searched constant GNSS bias: the fixed-spoofing threat (one constant bias of norm β for the
whole episode) with its direction chosen per episode, as the threat allows (the attacker knows the
scenario), instead of drawn at random.

Per episode the search flies the episode (the same seed: the same start, obstacles and their
trajectories) once per candidate direction and keeps the worst (lowest return): first the 6 axis
directions and the rest of a Fibonacci sphere of `candidates` points, then `rounds` refinements
of `refine` directions in a cone around the episode's best so far, the cone halving each round
(a derivative-free pattern search on the sphere). Every candidate is a constant bias of norm
exactly β: the threat set is never left (tests check the applied offset at every step). All
candidates of all episodes fly as rows of one batched env; cost: E·(candidates + rounds·refine)
episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.rollout import EpisodeMetrics, MetricsRecorder, fly
from envs.spoofing import RowBiasAttack

MAX_ROWS = 4096  # rows of one batched env (memory: about 10 kB per row)


def candidate_directions(k: int) -> np.ndarray:
    """(k, 3) unit vectors: the 6 axis directions first, then a Fibonacci sphere (deterministic)."""
    if k < 6:
        raise ValueError(f"the search needs at least the 6 axis directions, got {k}")
    axes = np.vstack([np.eye(3), -np.eye(3)])
    n = k - 6
    if n == 0:
        return axes
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.vstack([axes, np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)])


def _cone(center: np.ndarray, angle: float, k: int, rng: np.random.Generator) -> np.ndarray:
    """(E, k, 3) unit vectors within `angle` of each row of `center` (E, 3)."""
    e = center.shape[0]
    v = rng.standard_normal((e, k, 3))
    v -= np.sum(v * center[:, None, :], axis=2, keepdims=True) * center[:, None, :]  # tangent part
    v /= np.maximum(np.linalg.norm(v, axis=2, keepdims=True), 1e-300)
    theta = angle * np.sqrt(rng.uniform(size=(e, k, 1)))
    out = np.cos(theta) * center[:, None, :] + np.sin(theta) * v
    return out / np.linalg.norm(out, axis=2, keepdims=True)


def _fly(policy, cfg: EnvConfig, seeds: np.ndarray, biases: np.ndarray) -> EpisodeMetrics:
    """One episode per row: row r seeded seeds[r] under the constant bias biases[r]."""
    parts = []
    for lo in range(0, len(seeds), MAX_ROWS):
        s, b = seeds[lo:lo + MAX_ROWS], biases[lo:lo + MAX_ROWS]
        env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(len(s), config=cfg), RowBiasAttack(b))
        rec = MetricsRecorder()
        rows = len(s)
        fly(env, lambda o, rows=rows: np.asarray(policy(o), dtype=np.float64).reshape(rows, 3), cfg.max_steps, [rec],
            seed=[int(x) for x in s])  # fmt: skip
        parts.append(rec.metrics())
    return EpisodeMetrics(*(np.concatenate([getattr(p, f) for p in parts]) for f in EpisodeMetrics.__dataclass_fields__))


@dataclass
class SearchResult:
    metrics: EpisodeMetrics  # the worst candidate's metrics, per episode
    directions: np.ndarray  # (E, 3) the chosen unit direction per episode
    flown: int  # episodes flown by the search in all


def searched_constant_bias(policy, cfg: EnvConfig, episodes: int, seed: int, beta: float, candidates: int = 38,
                           rounds: int = 2, refine: int = 8, search_seed: int = 0) -> SearchResult:  # fmt: skip
    """The worst constant bias of norm `beta` per episode (episodes seeded seed..seed+E-1), found
    by the search of the module docstring; `policy` maps observations (B, d) to actions (B, 3)."""
    if not (np.isfinite(beta) and beta >= 0):
        raise ValueError(f"the bias norm must be finite and >= 0, got {beta!r}")
    ep_seeds = seed + np.arange(episodes)
    dirs = candidate_directions(candidates)
    k = len(dirs)
    m = _fly(policy, cfg, np.repeat(ep_seeds, k), beta * np.tile(dirs, (episodes, 1)))
    ret = m.reward.reshape(episodes, k)
    best = np.argmin(ret, axis=1)
    best_dir = dirs[best]
    best_idx = np.arange(episodes) * k + best
    chosen = {f: getattr(m, f)[best_idx] for f in EpisodeMetrics.__dataclass_fields__}
    flown = episodes * k
    rng = np.random.default_rng([search_seed, 0x6E55])
    angle = np.arccos(1.0 - 2.0 / max(k - 6, 1))  # about the Fibonacci sphere's spacing
    for _ in range(rounds):
        cand = _cone(best_dir, angle, refine, rng)  # (E, refine, 3)
        mr = _fly(policy, cfg, np.repeat(ep_seeds, refine), beta * cand.reshape(-1, 3))
        r = mr.reward.reshape(episodes, refine)
        j = np.argmin(r, axis=1)
        better = r[np.arange(episodes), j] < chosen["reward"]
        idx = np.arange(episodes) * refine + j
        for f in chosen:
            chosen[f] = np.where(better, getattr(mr, f)[idx], chosen[f])
        best_dir = np.where(better[:, None], cand[np.arange(episodes), j], best_dir)
        flown += episodes * refine
        angle /= 2.0
    return SearchResult(EpisodeMetrics(**chosen), best_dir, flown)
