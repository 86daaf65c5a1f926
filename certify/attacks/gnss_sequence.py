"""`sequence-search:β`: the worst GNSS bias sequence per episode, searched over every step's bias
(not a few knots), with the scenario known: the per-episode oracle of the threat ||b_t|| <= β (and
the rate / acceleration caps when asked). Like every searched threat it re-flies the scored
episode (same seed: same start, obstacles and their trajectories) once per candidate and keeps
the worst flight: the strongest attacker the threat allows, not one a spoofer without the
episode's simulator could fly online (certify.attacks.gnss_search's docstring says the same).

Search: warm-started per episode from the worse of varying-search's answer (its knots, started
from fixed-search's constant) and the causal MPC spoofer's flown sequence (an oracle may replay
what a causal attacker flies, so it is never weaker than one), then rounds of a (1 + λ) local search on the whole sequence. Each candidate adds a
time-localised bump to the episode's best sequence: a window of L steps (L drawn from 8 to 256;
from 64 to 512 under an acceleration cap, where shorter bumps are mostly smoothed away;
its start inside the part of the episode the best flight actually flew), a Hann-shaped profile,
a random direction, amplitude s·β; every step is projected back onto the norm ball (and tracked
inside the caps, certify.attacks.capped_sequence), so every candidate lies in the threat set by
construction. The best candidate of the round replaces the episode's sequence if it lowers the
return. The step s adapts per episode (x1.5 after an improvement, x0.8 after none, in [0.05, 2]).

Effort: `flights`, the flights per episode in all (the warm start's included). Stopping rule: at
each doubling of the flights spent past the warm start, if the mean best return moved by less than
`tol` (1%) of its magnitude since the previous doubling, stop; else go on until `flights` is spent.
The trace (mean best return against flights per episode) comes with the result.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs import EnvConfig
from envs.rollout import EpisodeMetrics
from envs.spoofing import clip_norm

from .gnss_search import _capped_path, _fly, keep_worst, searched_varying_bias

WINDOWS = (8, 16, 32, 64, 128, 256)
# under an acceleration cap a bump of amplitude β over L steps needs about 4π²β/L² per step²: the
# luring caps (0.85 units/s², 0.0085 per step² at ΔT = 0.1) admit full bumps from about 64 steps
CAPPED_WINDOWS = (64, 128, 256, 512)
CANDIDATES = 8  # λ: candidates per episode and round


@dataclass
class SequenceResult:
    metrics: EpisodeMetrics  # the worst sequence's metrics, per episode
    schedules: np.ndarray  # (E, H, 3) the chosen bias sequence per episode
    flown: int  # episodes flown in all (warm start included)
    trace: list[tuple[float, float]] = field(default_factory=list)  # (flights per episode, mean best return)
    stopped: str = ""  # why the search stopped


def _bump(rng, e: int, lam: int, H: int, lengths: np.ndarray, windows=WINDOWS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per candidate (E, λ): its window's start, length and profile's direction (E, λ, 3)."""
    L = rng.choice(windows, size=(e, lam))
    L = np.minimum(L, H)
    flown = np.maximum(lengths, 1)[:, None]
    start = np.floor(rng.random((e, lam)) * np.maximum(flown - L // 2, 1)).astype(int)
    start = np.minimum(start, H - 1)
    d = rng.standard_normal((e, lam, 3))
    d /= np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-300)
    return start, L, d


def _candidates(best: np.ndarray, step: np.ndarray, beta: float, rng, lam: int, lengths: np.ndarray, track,
                windows=WINDOWS):  # fmt: skip
    """(E, λ, H, 3) candidate sequences around `best` (E, H, 3), each inside the threat set."""
    e, H, _ = best.shape
    start, L, d = _bump(rng, e, lam, H, lengths, windows)
    t = np.arange(H)[None, None, :]
    u = (t - start[..., None]) / np.maximum(L[..., None], 1)  # position inside the window, [0, 1)
    inside = (u >= 0) & (u < 1)
    profile = np.where(inside, np.sin(np.pi * np.clip(u, 0, 1)) ** 2, 0.0)  # Hann: smooth ends
    amp = (step[:, None] * beta)[..., None, None]
    cand = best[:, None] + amp * profile[..., None] * d[:, :, None, :]
    cand = clip_norm(cand, beta)
    return track(cand.reshape(e * lam, H, 3)).reshape(e, lam, H, 3)


def searched_sequence_bias(policy, cfg: EnvConfig, episodes: int, seed: int, beta: float, flights: int = 2400,
                           rate: float | None = None, accel: float | None = None, tol: float = 0.01,
                           search_seed: int = 0, lam: int = CANDIDATES, warm_mpc: bool = True) -> SequenceResult:  # fmt: skip
    """The worst bias sequence within the set found per episode (the module docstring's search).
    `flights`: flights per episode in all; rate (units/s) and accel (units/s²): the caps;
    warm_mpc: start each episode from the worse of varying-search's answer and the causal MPC
    spoofer's flown sequence (certify.attacks.mpc_spoofer), whose plans count as flights (their
    simulated row-steps over the episode length)."""
    if not (isinstance(flights, int) and flights >= 1):
        raise ValueError(f"flights must be a positive integer, got {flights!r}")
    warm = searched_varying_bias(policy, cfg, episodes, seed, beta, rate=rate, accel=accel, search_seed=search_seed)
    H = cfg.max_steps
    track = _tracker(beta, rate, accel, cfg.dt)
    windows = WINDOWS if accel is None else CAPPED_WINDOWS
    best = warm.schedules.copy()
    chosen = {f: getattr(warm.metrics, f).copy() for f in EpisodeMetrics.__dataclass_fields__}
    ep_seeds = seed + np.arange(episodes)
    rng = np.random.default_rng([search_seed, 0x5E05])
    step = np.full(episodes, 0.5)
    used = warm.flown / episodes
    if warm_mpc:  # an oracle is at least as strong as the causal spoofer: it may replay its sequence
        from .mpc_spoofer import flown_sequences

        seqs, m, cost = flown_sequences(policy, cfg, episodes, seed, beta, rate=rate, accel=accel)
        take = m.reward < chosen["reward"]
        best[take] = seqs[take]
        for f in chosen:
            chosen[f][take] = getattr(m, f)[take]
        used += 1 + cost / (episodes * H)
    start = used
    trace = [(used, float(chosen["reward"].mean()))]
    checkpoint = (used, trace[0][1])  # the mean at the last doubling of the flights past the warm start
    stopped = f"the flight budget ({flights} per episode)"
    while used + lam <= flights:
        cand = _candidates(best, step, beta, rng, lam, chosen["steps"].astype(int), track, windows)
        better, j = keep_worst(chosen, _fly(policy, cfg, np.repeat(ep_seeds, lam), cand.reshape(-1, H, 3)), lam)
        best = np.where(better[:, None, None], cand[np.arange(episodes), j], best)
        step = np.clip(np.where(better, step * 1.5, step * 0.8), 0.05, 2.0)
        used += lam
        mean = float(chosen["reward"].mean())
        trace.append((used, mean))
        spent, ref_used = used - start, checkpoint[0] - start
        if spent >= 2 * max(ref_used, lam * 4):  # a doubling of the search's own flights
            if abs(mean - checkpoint[1]) < tol * abs(mean):
                stopped = f"converged: the mean moved {abs(mean - checkpoint[1]):.3g} (< {tol:g} of it) as the flights doubled"
                break
            checkpoint = (used, mean)
    return SequenceResult(EpisodeMetrics(**chosen), best, int(round(used * episodes)), trace, stopped)


def _tracker(beta: float, rate: float | None, accel: float | None, dt: float):
    """(N, H, 3) targets -> sequences inside the norm ball and the caps (the identity on ones already inside)."""
    if rate is None and accel is None:
        return lambda x: clip_norm(x, beta)
    from .capped_sequence import capped_sequence

    _capped_path(beta, 1, rate, accel, dt)  # the caps checked as varying-search checks them
    r = np.inf if rate is None else rate * dt
    a = np.inf if accel is None else accel * dt * dt
    return lambda x: capped_sequence(x, beta, r, a)
