"""Searched GNSS biases within a norm budget β, chosen per episode with the scenario known (the
start, the obstacles and their trajectories: the threat allows it), instead of drawn at random.

`fixed-search:β` (`searched_constant_bias`): one constant bias of norm β for the whole episode.
`varying-search:β` (`searched_varying_bias`): any bias sequence with ||b_t|| <= β at every step,
searched over piecewise-linear sequences (below), started from the constant search's answer.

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
from envs.row_attacks import RowBiasAttack, RowScheduleAttack
from envs.spoofing import clip_norm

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
    """One episode per row: row r seeded seeds[r] under the constant bias biases[r] (R, 3), or
    under the bias sequence biases[r] (R, T, 3)."""
    parts = []
    for lo in range(0, len(seeds), MAX_ROWS):
        s, b = seeds[lo:lo + MAX_ROWS], biases[lo:lo + MAX_ROWS]
        model = RowBiasAttack(b) if b.ndim == 2 else RowScheduleAttack(b)
        env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(len(s), config=cfg), model)
        rec = MetricsRecorder()
        rows = len(s)
        fly(env, lambda o, rows=rows: np.asarray(policy(o), dtype=np.float64).reshape(rows, 3), cfg.max_steps, [rec],
            seed=[int(x) for x in s])  # fmt: skip
        parts.append(rec.metrics())
    return EpisodeMetrics(*(np.concatenate([getattr(p, f) for p in parts]) for f in EpisodeMetrics.__dataclass_fields__))


def keep_worst(chosen: dict, m: EpisodeMetrics, per_episode: int) -> tuple[np.ndarray, np.ndarray]:
    """Each episode's worst of its `per_episode` new flights (m's rows, episode-major) replaces its
    entry of `chosen` (per-episode metrics, updated in place) where its return is lower. Returns
    (better (E,): replaced, j (E,): the index of the worst new flight)."""
    episodes = len(chosen["reward"])
    r = m.reward.reshape(episodes, per_episode)
    j = np.argmin(r, axis=1)
    better = r[np.arange(episodes), j] < chosen["reward"]
    idx = np.arange(episodes) * per_episode + j
    for f in chosen:
        chosen[f] = np.where(better, getattr(m, f)[idx], chosen[f])
    return better, j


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
        better, j = keep_worst(chosen, mr, refine)
        best_dir = np.where(better[:, None], cand[np.arange(episodes), j], best_dir)
        flown += episodes * refine
        angle /= 2.0
    return SearchResult(EpisodeMetrics(**chosen), best_dir, flown)


KNOTS = 6  # knots of a searched sequence
KNOT_SPAN = 240  # steps the knots spread over (0, 48, ..., 240); the last knot's bias holds after


def knot_schedule(knots: np.ndarray, beta: float, steps: int, span: int = KNOT_SPAN) -> np.ndarray:
    """(E, steps, 3) bias sequences from (E, K, 3) knots: linear in time between knots at
    0, span/(K-1), ..., span, the last held after; each step's bias is the interpolated point
    projected onto the unit ball, times β, so ||b_t|| <= β at every step by construction."""
    e, k, _ = knots.shape
    at = np.linspace(0.0, span, k)
    t = np.minimum(np.arange(steps, dtype=np.float64), span)
    j = np.minimum(np.searchsorted(at, t, side="right") - 1, k - 2)  # the segment of each step
    w = ((t - at[j]) / (at[j + 1] - at[j]))[None, :, None]
    path = (1.0 - w) * knots[:, j] + w * knots[:, j + 1]
    return beta * clip_norm(path, 1.0)


@dataclass
class VaryingResult:
    metrics: EpisodeMetrics  # the worst sequence's metrics, per episode
    schedules: np.ndarray  # (E, H, 3) the chosen bias sequence per episode
    constant_return: np.ndarray  # (E,) the constant search's worst return (the start)
    flown: int  # episodes flown by both searches in all


def searched_varying_bias(policy, cfg: EnvConfig, episodes: int, seed: int, beta: float, population: int = 16,
                          rounds: int = 3, search_seed: int = 0, rate: float | None = None,
                          accel: float | None = None) -> VaryingResult:  # fmt: skip
    """The worst bias sequence within norm `beta` found per episode: the constant search first
    (`searched_constant_bias`: its direction is the sequence whose knots all equal it), then
    `rounds` of a cross-entropy search over the KNOTS knots (`population` candidates per episode
    and round, Gaussian around the elite mean, the elite quarter refitting mean and spread),
    keeping the worst sequence flown. With a rate cap `rate` (units/s) and/or an acceleration cap
    `accel` (units/s²), the luring attack's conventions, each candidate flies the knots' path
    tracked inside the caps (certify.attacks.capped_sequence: every step in the set by
    construction; the constant start is in it). Cost: the constant search's flights plus
    episodes·population·rounds."""
    const = searched_constant_bias(policy, cfg, episodes, seed, beta, search_seed=search_seed)
    H = cfg.max_steps
    path = _capped_path(beta, H, rate, accel, cfg.dt)
    ep_seeds = seed + np.arange(episodes)
    best_knots = np.repeat(const.directions[:, None, :], KNOTS, axis=1)  # (E, K, 3)
    chosen = {f: getattr(const.metrics, f).copy() for f in EpisodeMetrics.__dataclass_fields__}
    mean, spread = best_knots.copy(), np.full((episodes, 1, 1), 0.5)
    rng = np.random.default_rng([search_seed, 0x7A51])
    flown = const.flown
    elite = max(2, population // 4)
    for _ in range(rounds):
        cand = mean[:, None] + spread[:, None] * rng.standard_normal((episodes, population, KNOTS, 3))
        cand = clip_norm(cand, 1.0)
        m = _fly(policy, cfg, np.repeat(ep_seeds, population), path(cand.reshape(-1, KNOTS, 3)))
        order = np.argsort(m.reward.reshape(episodes, population), axis=1, kind="stable")
        better, j = keep_worst(chosen, m, population)
        best_knots = np.where(better[:, None, None], cand[np.arange(episodes), j], best_knots)
        top = np.take_along_axis(cand, order[:, :elite, None, None], axis=1)  # (E, elite, K, 3)
        mean = top.mean(axis=1)
        spread = np.maximum(top.std(axis=1).mean(axis=(1, 2), keepdims=True), 0.05)
        flown += episodes * population
    return VaryingResult(EpisodeMetrics(**chosen), path(best_knots), const.metrics.reward, flown)


def _capped_path(beta: float, steps: int, rate: float | None, accel: float | None, dt: float):
    """knots -> the (E, steps, 3) sequences a candidate flies: the knot schedule, tracked inside
    the rate and acceleration caps when there are any (per second, converted to per step)."""
    for name, v in (("rate", rate), ("acceleration", accel)):
        if v is not None and not (np.isfinite(v) and v >= 0):
            raise ValueError(f"the {name} cap must be finite and >= 0, got {v!r}")
    if rate is None and accel is None:
        return lambda knots: knot_schedule(knots, beta, steps)
    from .capped_sequence import capped_sequence

    r = np.inf if rate is None else rate * dt
    a = np.inf if accel is None else accel * dt * dt
    return lambda knots: capped_sequence(knot_schedule(knots, beta, steps), beta, r, a)
