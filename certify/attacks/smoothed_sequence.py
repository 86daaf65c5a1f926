"""The worst open-loop GNSS bias sequence per episode against a SMOOTHED pipeline's expectation: the
searched side of the gnss-seq smoothing row's bracket (certify.smoothing.certificate), on the same
policy under the same threat as its certificate.

The smoothed pipeline perceives true + b_t + η_t with η_t ~ N(0, σ² I₃) fresh at reset and after
every step (envs.position_smoothing, per_step; faithful mode). What the certificate bounds is the
expected discounted return over the env's episodes and that noise, so an attack is scored by its
mean over noise draws, never on one draw it could fit. Per episode (the scenario known, as every
searched oracle: certify.attacks.gnss_sequence) the search keeps one incumbent sequence with
||b_t|| <= β at every step and runs rounds of a (1 + λ) local search: λ time-localised bumps of the
incumbent (gnss_sequence's Hann bumps, projected onto the ball), the incumbent and its λ candidates
all flown on the round's own `draws` fresh noise draws (common random numbers: the same draws for
every candidate of an episode), the lowest mean kept. It starts from the best of the 6 axis
constants and 2 random constants of norm β on the first round's draws. A new round's draws are
fresh, so the incumbent is re-scored and never keeps a value it won by its draws' luck.

The result is an estimate: the chosen sequences flown once more on `eval_draws` further draws per
episode that no search step saw (the selection's optimism removed), a member of the threat set
(each sequence is fixed before its episode), so the certified bound must lie below its mean up to
its sampling error.

The same episodes and eval draws flown without a bias give the paired baseline (the attack's loss
per episode and draw, whose spread is far below either return's).

Cost: episodes·((8 + rounds·(λ + 1))·draws + 2·eval_draws) flights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs import EnvConfig, UAVDeconflictionVectorEnv, VectorSpoofingWrapper
from envs.position_smoothing import PositionSmoothing
from envs.rollout import fly
from envs.row_attacks import RowScheduleAttack
from envs.spoofing import clip_norm

from .gnss_search import MAX_ROWS
from .gnss_sequence import _candidates

SEARCH_NOISE = 1_000_003  # the search's noise seeds: SEARCH_NOISE·(round + 1) + episode·draws + k
EVAL_NOISE = 7_777_777_777  # the estimate's: EVAL_NOISE + episode·eval_draws + k (no search draw among them)


@dataclass
class SmoothedSequenceResult:
    schedules: np.ndarray  # (E, H, 3) the chosen sequence per episode, ||b_t|| <= β
    returns: np.ndarray  # (E, eval_draws) discounted returns of the chosen sequences on fresh draws
    goal: np.ndarray  # (E, eval_draws) reached the goal
    conflict_free: np.ndarray  # (E, eval_draws) no conflict step
    search_mean: np.ndarray  # (E,) the chosen sequence's mean on its last round's draws (optimistic)
    clean_returns: np.ndarray  # (E, eval_draws) no bias, the same episodes and draws: the paired baseline
    flown: int  # flights in all
    trace: list[tuple[int, float]] = field(default_factory=list)  # (round, mean over episodes of the incumbents)


class _Discounted:
    """A fly observer: each row's discounted return (γ^t on step t's reward, t from 0), goal and conflict steps."""

    def __init__(self, gamma: float) -> None:
        self.gamma = float(gamma)

    def reset(self, obs, info) -> None:
        n = obs.shape[0]
        self.g, self.goal, self.conflicts = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)

    def step(self, t, s, active) -> None:
        self.g += np.where(active, self.gamma**t * np.asarray(s.reward, dtype=np.float64), 0.0)
        self.goal |= active & np.asarray(s.terminated, dtype=bool)
        self.conflicts += active & np.asarray(s.info["conflict"], dtype=bool)


def fly_smoothed(policy, cfg: EnvConfig, seeds: np.ndarray, schedules: np.ndarray, sigma: float,
                 noise_seeds: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """One episode per row: row r seeded seeds[r] under the bias sequence schedules[r] (R, H, 3),
    the smoothing noise of row r from its own stream noise_seeds[r]. Returns (discounted return,
    goal, conflict-free), each (R,)."""
    out = []
    for lo in range(0, len(seeds), MAX_ROWS):
        s, b, ns = seeds[lo:lo + MAX_ROWS], schedules[lo:lo + MAX_ROWS], noise_seeds[lo:lo + MAX_ROWS]
        model = PositionSmoothing(sigma, RowScheduleAttack(b), per_step=True, noise_seeds=ns)
        env = VectorSpoofingWrapper(UAVDeconflictionVectorEnv(len(s), config=cfg), model)
        rec, rows = _Discounted(gamma), len(s)
        fly(env, lambda o, rows=rows: np.asarray(policy(o), dtype=np.float64).reshape(rows, 3), cfg.max_steps, [rec],
            seed=[int(x) for x in s])  # fmt: skip
        out.append((rec.g, rec.goal, rec.conflicts == 0))
    return tuple(np.concatenate([o[i] for o in out]) for i in range(3))


def _score(policy, cfg, ep_seeds, cand: np.ndarray, sigma: float, gamma: float, noise: np.ndarray):
    """cand (E, C, H, 3) flown on each episode's K draws (noise: (E, K) seeds, the same for every
    candidate of the episode): (E, C) mean discounted returns."""
    E, C, H, _ = cand.shape
    K = noise.shape[1]
    seeds = np.repeat(ep_seeds, C * K)
    ns = np.repeat(noise[:, None, :], C, axis=1).reshape(-1)
    sched = np.repeat(cand.reshape(E * C, H, 3), K, axis=0)
    g, _, _ = fly_smoothed(policy, cfg, seeds, sched, sigma, ns, gamma)
    return g.reshape(E, C, K).mean(axis=2)


def searched_smoothed_sequence(policy, cfg: EnvConfig, episodes: int, seed: int, beta: float, sigma: float,
                               gamma: float, draws: int = 4, rounds: int = 8, lam: int = 8, eval_draws: int = 8,
                               search_seed: int = 0) -> SmoothedSequenceResult:  # fmt: skip
    """The module docstring's search on the episodes seeded seed, seed + 1, ...; `policy` maps
    observations (B, d) to actions (B, 3) (the smoothed pipeline's actor, the noise is the env's)."""
    for name, v in (("draws", draws), ("lam", lam), ("eval_draws", eval_draws)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    if not (np.isfinite(beta) and beta >= 0 and np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"beta and sigma must be finite and >= 0, got {beta!r}, {sigma!r}")
    H, E = cfg.max_steps, episodes
    ep_seeds = seed + np.arange(E)
    rng = np.random.default_rng([search_seed, 0x5A5E])
    k = np.arange(draws)[None, :]

    def round_noise(r: int) -> np.ndarray:
        return SEARCH_NOISE * (r + 1) + np.arange(E)[:, None] * draws + k

    rand = rng.standard_normal((E, 2, 3))
    units = np.concatenate([np.broadcast_to(np.vstack([np.eye(3), -np.eye(3)]), (E, 6, 3)),
                            rand / np.linalg.norm(rand, axis=2, keepdims=True)], axis=1)  # fmt: skip
    start = np.broadcast_to((beta * units)[:, :, None], (E, 8, H, 3)).copy()
    score = _score(policy, cfg, ep_seeds, start, sigma, gamma, round_noise(0))
    j = np.argmin(score, axis=1)
    best, best_mean = start[np.arange(E), j], score[np.arange(E), j]
    flown = E * 8 * draws
    trace = [(0, float(best_mean.mean()))]
    step = np.full(E, 0.5)
    lengths = np.full(E, H)  # the bumps' window starts anywhere in the episode (a smoothed flight runs long)
    for r in range(1, rounds + 1):
        cand = _candidates(best, step, beta, rng, lam, lengths, lambda x: clip_norm(x, beta))
        cand = np.concatenate([best[:, None], cand], axis=1)  # the incumbent re-scored on the round's draws
        score = _score(policy, cfg, ep_seeds, cand, sigma, gamma, round_noise(r))
        j = np.argmin(score, axis=1)  # the first of the lowest: the incumbent wins ties
        improved = j > 0
        best, best_mean = cand[np.arange(E), j], score[np.arange(E), j]
        step = np.clip(np.where(improved, step * 1.5, step * 0.8), 0.05, 2.0)
        flown += E * (lam + 1) * draws
        trace.append((r, float(best_mean.mean())))
    ke = np.arange(eval_draws)[None, :]
    ns = (EVAL_NOISE + np.arange(E)[:, None] * eval_draws + ke).reshape(-1)
    g, goal, safe = fly_smoothed(policy, cfg, np.repeat(ep_seeds, eval_draws), np.repeat(best, eval_draws, axis=0),
                                 sigma, ns, gamma)  # fmt: skip
    clean, _, _ = fly_smoothed(policy, cfg, np.repeat(ep_seeds, eval_draws), np.zeros((E * eval_draws, 1, 3)), sigma,
                               ns, gamma)  # fmt: skip
    flown += 2 * E * eval_draws
    shape = (E, eval_draws)
    return SmoothedSequenceResult(best, g.reshape(shape), goal.reshape(shape), safe.reshape(shape), best_mean,
                                  clean.reshape(shape), flown, trace)  # fmt: skip
