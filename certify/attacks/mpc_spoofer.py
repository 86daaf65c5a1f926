"""A causal GNSS spoofer: receding-horizon (MPC) search over the known dynamics.

Every `every` steps, for each row still in its episode, the spoofer copies the row's current state
(the UAV's true position and last step: what a spoofer tracking the UAV sees; the obstacles'
states and their known trajectories: the public scene; `UAVDeconflictionVectorEnv.copy_rows`)
and flies candidate bias plans over the next `horizon` steps with its model of the victim's policy;
it applies the first `every` steps of the plan whose simulated return over the horizon is lowest,
then plans again from where the real flight is. It never re-flies the scored episode from its
start and never reads a state the real flight has not reached: a causal attacker, unlike the
searched oracles (fixed-, varying-, sequence-search), which know each scored episode in advance.

Candidates: toward each of 26 directions ({-1, 0, 1}^3 without 0, normalised) and `random_directions`
more (drawn per plan from the spoofer's own stream) at norm β, the last applied bias held, and the
rest of the current plan (its last bias held after it ends). At an episode's start each candidate
is its target from the first step on (the set lets a bias start anywhere in the ball, at rest).
Later, without caps a plan jumps to its target; with a rate cap R (units/s) it moves from the last
applied bias toward its target by at most R·dt per step along the segment (inside the ball, which
is convex); with an acceleration cap A as well, every candidate is tracked from the last applied
bias and velocity by certify.attacks.capped_sequence (the luring attack's braking invariant). So
every applied bias lies in the threat's set (norm <= β, rate <= R, acceleration <= A) by
construction, whatever the plan chosen.

Cost: (26 + random_directions + 2)·horizon/every simulated row-steps per real row-step, in the
compiled env (136 with the defaults).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

_DIRECTIONS = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)])
DIRECTIONS = _DIRECTIONS / np.linalg.norm(_DIRECTIONS, axis=1, keepdims=True)  # (26, 3)


@dataclass(frozen=True)
class MPCConfig:
    horizon: int = 40  # steps each candidate plan is simulated
    every: int = 10  # steps between plans: the chosen plan's first `every` steps are applied
    random_directions: int = 6
    seed: int = 0  # the spoofer's own stream (its random directions), never the env's
    start_horizon: int = 200  # with a drift bound: steps the first (constant) bias is simulated before it is chosen
    # against a smoothed pipeline (envs.position_smoothing, per_step): each plan is scored by its mean
    # simulated return over `noise_draws` draws of a fresh N(0, noise_sigma² I₃) offset per simulated
    # step, from the spoofer's own stream (it cannot know the victim's future noise), the same draws
    # for every plan of a row (common random numbers: plans are compared on equal noise)
    noise_sigma: float = 0.0
    noise_draws: int = 1

    def __post_init__(self) -> None:
        if not (1 <= self.every <= self.horizon):
            raise ValueError(f"the MPC spoofer needs 1 <= every <= horizon, got every {self.every}, horizon {self.horizon}")
        if not (np.isfinite(self.noise_sigma) and self.noise_sigma >= 0 and self.noise_draws >= 1):
            raise ValueError(f"the MPC spoofer's noise needs sigma >= 0 and draws >= 1, got {self.noise_sigma}, {self.noise_draws}")


def plans(current: np.ndarray, targets: np.ndarray, horizon: int, step_cap: float | None) -> np.ndarray:
    """(n, M, horizon, 3) bias plans from each row's `current` bias (n, 3) toward its M `targets`
    (n, M, 3), moving at most `step_cap` per step (None: at once); inside the ball whenever the
    current bias and the targets are (the segment between them is)."""
    gap = targets - current[:, None]
    dist = np.linalg.norm(gap, axis=2, keepdims=True)[..., None]  # (n, M, 1, 1)
    j = np.arange(1, horizon + 1, dtype=np.float64)[None, None, :, None]
    if step_cap is None:
        frac = np.ones_like(j * dist)
    else:
        frac = np.minimum(1.0, step_cap * j / np.maximum(dist, 1e-300))
    return current[:, None, None, :] + frac * gap[:, :, None, :]


class MPCSpoofer:
    """The attack model (envs.spoofing.VectorSpoofingWrapper's protocol: reset, step, offset,
    extra_info) of the receding-horizon spoofer over the wrapped env `env`, flying `policy`
    (obs (n, d) -> actions (n, 3)) as its model of the victim; caps in units/s and units/s²."""

    name = "mpc"

    def __init__(self, env, policy, beta: float, rate: float | None = None, accel: float | None = None,
                 cfg: MPCConfig = MPCConfig(), drift: float | None = None) -> None:  # fmt: skip
        if not (np.isfinite(beta) and beta >= 0):
            raise ValueError(f"the MPC spoofer's norm must be finite and >= 0, got {beta!r}")
        if drift is not None and (accel is not None or not (np.isfinite(drift) and drift >= 0)):
            raise ValueError("the MPC spoofer's drift bound must be finite and >= 0, and takes no acceleration cap")
        self.drift = None if drift is None else float(drift)
        self.env, self.policy, self.beta, self.cfg = env, policy, float(beta), cfg
        dt = env.config.dt
        self.step_cap = None if rate is None else float(rate) * dt
        self.accel_cap = None if accel is None else float(accel) * dt * dt
        self.rng = np.random.default_rng([cfg.seed, 0x3FC])
        self.plan = np.zeros((0, cfg.horizon, 3))
        self.at = np.zeros(0, dtype=np.int64)  # each row's index into its plan
        self.applied = np.zeros((0, 3))  # the bias of each row's last step, and its change from the one before
        self.anchor = np.zeros((0, 3))  # each row's bias at reset (the drift bound's centre)
        self.velocity = np.zeros((0, 3))
        self.planned = 0  # rows planned, for the cost

    # -- the wrapper's protocol ---------------------------------------------------------------
    def reset(self, rows, info, rngs, num_rows) -> None:
        if self.plan.shape[0] != num_rows:
            self.plan = np.zeros((num_rows, self.cfg.horizon, 3))
            self.at = np.zeros(num_rows, dtype=np.int64)
            self.applied, self.velocity = np.zeros((num_rows, 3)), np.zeros((num_rows, 3))
            self.anchor = np.zeros((num_rows, 3))
        rows = np.asarray(rows, dtype=np.int64)
        self.plan[rows], self.at[rows], self.applied[rows], self.velocity[rows] = 0.0, 0, 0.0, 0.0
        self._plan(rows, start=True)
        self.anchor[rows] = self.plan[rows, 0]

    def step(self, info) -> None:
        now = self.offset()  # the bias the step just taken was flown with
        self.velocity, self.applied = now - self.applied, now
        self.at += 1
        due = (self.at >= self.cfg.every) & ~np.asarray(info["episode_start"], dtype=bool)  # a new episode: reset plans it
        if due.any():
            self._plan(np.flatnonzero(due))

    def offset(self) -> np.ndarray:
        return self.plan[np.arange(len(self.at)), np.minimum(self.at, self.cfg.horizon - 1)]

    def extra_info(self) -> dict:
        return {"attack_bias": self.offset()}

    # -- planning -----------------------------------------------------------------------------
    def _targets(self, held: np.ndarray, anchor: np.ndarray | None = None) -> np.ndarray:
        """(n, M - 1, 3): the directions at norm β (with a drift bound: at distance `drift` from
        each row's bias at reset, projected onto the ball, which keeps them within `drift` of it:
        the projection is non-expansive and fixes the anchor), and the held bias."""
        n = len(held)
        rand = self.rng.standard_normal((n, self.cfg.random_directions, 3))
        rand /= np.maximum(np.linalg.norm(rand, axis=2, keepdims=True), 1e-300)
        units = np.concatenate([np.broadcast_to(DIRECTIONS, (n, len(DIRECTIONS), 3)), rand], axis=1)
        if anchor is None:
            ball = self.beta * units
        else:
            from envs.spoofing import clip_norm

            ball = clip_norm(anchor[:, None] + self.drift * units, self.beta)
        return np.concatenate([ball, held[:, None]], axis=1)

    def _candidates(self, rows: np.ndarray, start: bool) -> np.ndarray:
        """(n, M, H, 3) plans for `rows`, each inside the threat's set continuing what was flown."""
        H = self.cfg.horizon
        bound = self.anchor[rows] if (self.drift is not None and not start) else None
        last, targets = self.applied[rows], self._targets(self.applied[rows], bound)
        n, m = targets.shape[:2]
        if start:
            return np.broadcast_to(targets[:, :, None], (n, m, H, 3)).copy()
        rest = self.plan[rows[:, None], np.minimum(self.at[rows][:, None] + np.arange(H)[None], H - 1)]
        if self.accel_cap is None:
            return np.concatenate([plans(last, targets, H, self.step_cap), rest[:, None]], axis=1)
        from .capped_sequence import capped_sequence

        paths = np.concatenate([np.broadcast_to(targets[:, :, None], (n, m, H, 3)), rest[:, None]], axis=1)
        paths = np.concatenate([np.broadcast_to(last[:, None, None], (n, m + 1, 1, 3)), paths], axis=2)
        step = np.inf if self.step_cap is None else self.step_cap
        tracked = capped_sequence(paths.reshape(n * (m + 1), H + 1, 3), self.beta, step, self.accel_cap,
                                  velocity=np.repeat(self.velocity[rows], m + 1, axis=0))  # fmt: skip
        return tracked[:, 1:].reshape(n, m + 1, H, 3)

    def _plan(self, rows: np.ndarray, start: bool = False) -> None:
        """Choose and install the plan of each row in `rows` from its current state."""
        cand = self._candidates(rows, start)
        n, M, H = cand.shape[:3]
        flat = cand.reshape(n * M, H, 3)
        if start and self.drift is not None:  # the bias the whole episode stays near: chosen over a longer look
            flat = np.repeat(flat[:, :1], max(H, self.cfg.start_horizon), axis=1)
        score = self._simulate(rows, flat).reshape(n, M)
        best = np.argmin(score, axis=1)  # the first of the lowest: deterministic
        self.plan[rows] = cand[np.arange(n), best]
        self.at[rows] = 0
        self.planned += n

    def _simulate(self, rows: np.ndarray, seq: np.ndarray) -> np.ndarray:
        """Each plan's simulated return over the horizon from its row's current state (rows
        repeated per plan; with smoothing noise, per plan and draw: the mean over the draws); a
        row's return stops where its simulated episode ends."""
        sigma = self.cfg.noise_sigma
        n, K = len(rows), self.cfg.noise_draws if sigma > 0 else 1
        M, H = len(seq) // n, seq.shape[1]
        if sigma > 0:  # (n, M, K, H, 3): plan j of row i on draw k; the draws shared by a row's plans
            noise = sigma * self.rng.standard_normal((n, 1, K, H, 3))
            seq = (seq.reshape(n, M, 1, H, 3) + noise).reshape(n * M * K, H, 3)
        sim = self.env.copy_rows(rows, repeat=M * K)
        total, alive = np.zeros(len(seq)), np.ones(len(seq), dtype=bool)
        for j in range(H):
            sim.spoof_bias = seq[:, j]
            obs, _ = sim.observe()
            _, r, term, trunc, _ = sim.step(np.asarray(self.policy(obs), dtype=np.float64).reshape(len(seq), 3))
            total += np.where(alive, r, 0.0)
            alive &= ~(np.asarray(term) | np.asarray(trunc))
            if not alive.any():
                break
        return total.reshape(n * M, K).mean(axis=1)


class _AppliedBiases:
    """An envs.rollout.fly observer: each row's applied bias at every step of its episode, (E, H, 3),
    the last one held after the episode ends."""

    def __init__(self, horizon: int) -> None:
        self.horizon = horizon

    def reset(self, obs, info) -> None:
        self.seq = np.repeat(np.asarray(info["attack_bias"], np.float64)[:, None], self.horizon, axis=1)

    def step(self, t, s, active) -> None:
        if t + 1 < self.horizon:  # the bias the next observation carries
            rows = np.flatnonzero(active & ~(np.asarray(s.terminated) | np.asarray(s.truncated)))
            self.seq[rows, t + 1:] = np.asarray(s.info["attack_bias"], np.float64)[rows, None]


def flown_sequences(policy, cfg, episodes: int, seed: int, beta: float, rate: float | None = None,
                    accel: float | None = None, mpc: MPCConfig = MPCConfig()):  # fmt: skip
    """The MPC spoofer flown once on the episodes seeded seed, seed + 1, ...: (its applied bias
    sequences (E, max_steps, 3), inside the set; their envs.rollout.EpisodeMetrics; the simulated
    row-steps its plans cost). Replayed open loop (envs.row_attacks.RowScheduleAttack) the
    sequences fly the same episodes (tests/test_mpc_spoofer.py): a searched oracle may start there."""
    from envs.rollout import MetricsRecorder, fly
    from envs.spoofing import VectorSpoofingWrapper
    from envs.vector_env import UAVDeconflictionVectorEnv

    env = UAVDeconflictionVectorEnv(episodes, config=cfg)
    spoofer = MPCSpoofer(env, policy, beta, rate=rate, accel=accel, cfg=mpc)
    rec, seqs = MetricsRecorder(), _AppliedBiases(cfg.max_steps)
    fly(VectorSpoofingWrapper(env, spoofer), lambda o: np.asarray(policy(o), dtype=np.float64).reshape(episodes, 3),
        cfg.max_steps, [rec, seqs], seed=seed)  # fmt: skip
    cost = spoofer.planned * (len(DIRECTIONS) + mpc.random_directions + 2) * mpc.horizon
    return seqs.seq, rec.metrics(), cost
