"""A one-sided upper confidence bound for W1 between two TD-error laws, resampling EPISODES.

The TD errors of one episode are dependent (the report's samples have a design effect of about
2-3), so resampling transitions understates the spread; episodes are the independent units. The
population law is the pooled law of an episode's transitions (each transition weight 1/total,
as Algorithm 2 pools them). A resample draws n_A episodes of A and n_K of K with replacement;
its statistic is W1 of the pooled resampled transitions, computed from per-episode counts on one
merged sort (no re-sorting per resample). The bound is the (1 - δ) quantile of the resampled
statistic (percentile bootstrap, one-sided).

Guarantee: statistical and asymptotic (bootstrap consistency as the number of episodes grows),
not a finite-sample inequality. W1 of empirical laws is biased upward, which makes the upper
percentile conservative; coverage is checked by simulation on episode-clustered data (shifted
and equal laws) in tests/test_population_bounds.py.
Cost: O(N log N) once for the sort, then O(resamples · N) with N the pooled transition count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .wasserstein import checked_sample, w1

CHUNK = 64  # resamples per vectorised block: CHUNK × N float64 in memory


# the percentile bootstrap is asymptotic: on real TD samples it was measured to cover below its
# level with 5 to 40 episodes per side; below this count the report says so on the term
COVERAGE_MIN_EPISODES = 100


@dataclass(frozen=True)
class W1Upper:
    estimate: float  # W1 of the two pooled samples
    upper: float  # (1 - delta) upper confidence bound
    delta: float
    resamples: int
    episodes: tuple[int, int]

    @property
    def coverage_established(self) -> bool:
        """Whether both sides have the episodes where the bootstrap's coverage is taken to hold
        (COVERAGE_MIN_EPISODES): below it, it was measured to under-cover."""
        return min(self.episodes) >= COVERAGE_MIN_EPISODES


def _episode_index(lengths, total: int, name: str) -> np.ndarray:
    lens = np.asarray(lengths)
    if lens.ndim != 1 or lens.size < 2 or lens.dtype.kind not in "iu" or np.any(lens < 1) or lens.sum() != total:
        raise ValueError(f"{name} must be >= 2 positive episode lengths summing to the sample size {total}")
    return np.repeat(np.arange(lens.size), lens)


def w1_upper_bound_episodes(td_a, lengths_a, td_k, lengths_k, delta: float = 0.05, resamples: int = 1000,
                            seed: int = 0) -> W1Upper:  # fmt: skip
    """td_a (N_A,): TD errors of A's episodes back to back, lengths_a (n_A,) their lengths; the
    same for K. Returns the estimate and the one-sided (1 - delta) bootstrap upper bound."""
    a, k = checked_sample(td_a, "td_a"), checked_sample(td_k, "td_k")
    if not 0.0 < delta < 1.0 or resamples < 1:
        raise ValueError("need 0 < delta < 1 and resamples >= 1")
    ep_a, ep_k = _episode_index(lengths_a, a.size, "lengths_a"), _episode_index(lengths_k, k.size, "lengths_k")
    n_a, n_k = ep_a[-1] + 1, ep_k[-1] + 1
    scale = float(max(np.max(np.abs(a)), np.max(np.abs(k)), 1e-300))
    z = np.concatenate([a, k]) / scale
    order = np.argsort(z, kind="stable")
    gaps = np.diff(z[order])
    # which episode (A's ids 0..n_A-1, K's n_A..) each sorted atom belongs to, and its side's sign
    owner = np.concatenate([ep_a, n_a + ep_k])[order]
    sign = np.where(order < a.size, 1.0, -1.0)
    len_a, len_k = np.bincount(ep_a), np.bincount(ep_k)
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    for start in range(0, resamples, CHUNK):
        b = min(CHUNK, resamples - start)
        cnt_a = rng.multinomial(n_a, np.full(n_a, 1.0 / n_a), size=b).astype(np.float64)
        cnt_k = rng.multinomial(n_k, np.full(n_k, 1.0 / n_k), size=b).astype(np.float64)
        # per-transition weight: its episode's count / the resample's pooled transition count
        w = np.concatenate([cnt_a / (cnt_a @ len_a)[:, None], cnt_k / (cnt_k @ len_k)[:, None]], axis=1)
        diff = np.cumsum(w[:, owner] * sign, axis=1)[:, :-1]
        stats[start:start + b] = np.abs(diff) @ gaps
    upper = float(np.quantile(stats, 1.0 - delta, method="higher")) * scale
    return W1Upper(w1(a, k), upper, delta, resamples, (int(n_a), int(n_k)))
