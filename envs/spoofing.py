"""GNSS spoofing attacks (paper Section V) as Gymnasium wrappers over the single or vector env.

An attack only moves the PERCEIVED position P̃ = P + offset: the true dynamics and the reward
never see it (unless the env was built with `spoof_planner=True`, a separate, named mode in which
the onboard flow field also uses P̃). After every reset and step the wrapper computes the new
offset from the true state, sets `env.spoof_bias` and re-observes.

info keys added: `attack_bias` (the attacker's commanded bias b, on which the constraints hold),
and for the dynamic attack `attack_bias_rate` (ḃ). `spoof_bias` (from the env) is the total
offset P̃ - P, i.e. b plus the receiver's noise, which is the environment's (EnvConfig.receiver_sigma,
envs/receiver.py), never an attack's: every condition of a run flies the same receiver.

Attack models work on a batch of B rows, so one model serves both wrappers. Each row has its own
random stream, seeded from that row's reset seed (row i of a vector env reset with seed s uses
s + i, as the env does), never the env's: a spoofed and an unspoofed run with the same seed and
actions fly identical true trajectories, and row i of the vector env under attack equals a single
env seeded s + i under the same attack.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv, VectorWrapper

_SEED_TAG = 0x5F00F  # separates the attack's random stream from the env's


def row_streams(seed, num_rows: int) -> list[np.random.Generator]:
    """One generator per row: seed s (int) gives rows s, s+1, ...; a list gives one seed per row."""
    if seed is None:
        return [np.random.default_rng() for _ in range(num_rows)]
    seeds = [seed + i for i in range(num_rows)] if isinstance(seed, int | np.integer) else list(seed)
    if len(seeds) != num_rows:
        raise ValueError(f"got {len(seeds)} seeds for {num_rows} rows")
    return [np.random.default_rng() if s is None else np.random.default_rng([int(s), _SEED_TAG]) for s in seeds]


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1, keepdims=True))


def clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    """Project each row of x onto the ball of radius `limit` (Euclidean projection)."""
    n = _norm(x)
    return x * np.where(n > limit, limit / np.maximum(n, 1e-300), 1.0)


class FixedBiasAttack:
    """Constant bias for a whole episode: a given vector, or a magnitude with a random direction
    (uniform on the sphere) drawn per episode. Black box: it never looks at the policy."""

    name = "fixed"

    def __init__(self, bias=None, magnitude: float | None = None, onset: int = 0) -> None:
        if isinstance(onset, bool) or not isinstance(onset, int) or onset < 0:
            raise ValueError(f"FixedSpoofing onset must be an integer step >= 0, got {onset!r}")
        self.onset = onset
        self._t = np.zeros(0, dtype=np.int64)
        if (bias is None) == (magnitude is None):
            raise ValueError("FixedSpoofing needs exactly one of bias (3 numbers) or magnitude (>= 0)")
        if bias is not None:
            b = np.asarray(bias, dtype=np.float64)
            if b.shape != (3,) or not np.all(np.isfinite(b)):
                raise ValueError(f"FixedSpoofing bias must be 3 finite numbers, got {bias!r}")
            self.fixed = b
            self.magnitude = float(np.linalg.norm(b))
        else:
            if not (np.isfinite(magnitude) and magnitude >= 0):
                raise ValueError(f"FixedSpoofing magnitude must be finite and >= 0, got {magnitude!r}")
            self.fixed = None
            self.magnitude = float(magnitude)
        self.bias = np.zeros((0, 3))

    def reset(self, rows: np.ndarray, info: dict, rngs: list[np.random.Generator], num_rows: int) -> None:
        if self.bias.shape[0] != num_rows:
            self.bias = np.zeros((num_rows, 3))
            self._t = np.zeros(num_rows, dtype=np.int64)
        self._t[rows] = 0
        if self.fixed is not None:
            self.bias[rows] = self.fixed
        else:
            for r in rows:  # once per episode and row, from that row's own stream
                d = rngs[r].standard_normal(3)
                self.bias[r] = self.magnitude * d / max(float(np.linalg.norm(d)), 1e-300)

    def step(self, info: dict) -> None:
        self._t += 1

    def active(self) -> np.ndarray:
        return self.bias * (self._t >= self.onset)[:, None]

    def offset(self) -> np.ndarray:
        return self.active()

    def extra_info(self) -> dict:
        return {"attack_bias": self.active()}


class DynamicLuringAttack:
    """Obstacle-luring spoofing (paper "Dynamic Spoofing Attack").

    Target b* = g·ζ_p·u, u pointing from the nearest obstacle to the UAV, gate
    g = clip(1 - (d - d_s)/(d_a - d_s), 0, 1) with d the true distance to that obstacle's centre.
    The commanded rate heads for b* (ḃ* = (b* - b)/ΔT, slowed near b* so that it can still
    brake: |ḃ*| <= sqrt(2·a_max·|b* - b|)), then is projected onto |ḃ - ḃ_prev| <= a_max·ΔT and
    |ḃ| <= r_max (exact projections onto balls that contain ḃ_prev, so both hold).

    The norm cap |b| <= ζ_p is kept by braking, not by clipping (clipping b onto the ball would
    change the rate abruptly and break the acceleration bound). Invariant, held at every step:
        |b| + D(|ḃ|) <= ζ_p,   D(s) = ΔT·Σ_{j=1..m} (s - j·a_max·ΔT),  m = floor(s / (a_max·ΔT)),
    D(s) being the distance covered while braking straight at a_max. Braking (ḃ - min(a_max ΔT,
    |ḃ|)·ḃ/|ḃ|) always keeps the invariant (D(s - a_max ΔT) = D(s) - ΔT (s - a_max ΔT)), so each
    step takes the point closest to the candidate rate on the segment from the braking rate to
    it that keeps the invariant (bisection). All three constraints then hold at every step.
    The receiver's noise is the environment's (EnvConfig.receiver_sigma), not the attack's.
    """

    name = "dynamic"

    def __init__(
        self,
        zeta_p: float = 8.0,
        r_max: float = 1.2,
        a_max: float = 0.85,
        d_safe: float = 1.9,
        d_activate: float = 5.0,
        dt: float = 0.1,
    ) -> None:
        for name, v in (("zeta_p", zeta_p), ("r_max", r_max), ("a_max", a_max), ("dt", dt)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"DynamicSpoofing {name} must be > 0, got {v!r}")
        if not (0 <= d_safe < d_activate):
            raise ValueError(f"DynamicSpoofing needs 0 <= d_safe < d_activate, got {d_safe!r}, {d_activate!r}")
        self.zeta_p, self.r_max, self.a_max = zeta_p, r_max, a_max
        self.d_safe, self.d_activate, self.dt = d_safe, d_activate, dt
        self.bias = np.zeros((0, 3))
        self.rate = np.zeros((0, 3))

    def reset(self, rows: np.ndarray, info: dict, rngs: list[np.random.Generator], num_rows: int) -> None:
        if self.bias.shape[0] != num_rows:
            self.bias = np.zeros((num_rows, 3))
            self.rate = np.zeros((num_rows, 3))
        self.bias[rows] = 0.0
        self.rate[rows] = 0.0

    def target(self, info: dict) -> np.ndarray:
        pos = np.asarray(info["true_position"]).reshape(-1, 3)
        centres = np.asarray(info["obstacle_positions"]).reshape(pos.shape[0], -1, 3)
        clear = np.asarray(info["clearances_true"]).reshape(pos.shape[0], -1)
        j = np.argmin(clear, axis=1)
        away = pos - centres[np.arange(pos.shape[0]), j]
        d = _norm(away)
        u = away / np.maximum(d, 1e-300)
        gate = np.clip(1.0 - (d - self.d_safe) / (self.d_activate - self.d_safe), 0.0, 1.0)
        return gate * self.zeta_p * u

    def braking_distance(self, speed: np.ndarray) -> np.ndarray:
        """D(s): distance covered from speed s when braking straight at a_max (see the class doc)."""
        step = self.a_max * self.dt
        m = np.floor(speed / step)
        return self.dt * (m * speed - step * m * (m + 1.0) / 2.0)

    def _keeps_cap(self, rate: np.ndarray) -> np.ndarray:
        nxt = _norm(self.bias + rate * self.dt)[:, 0]
        speed = _norm(rate)[:, 0]
        return nxt + self.braking_distance(speed) <= self.zeta_p * (1.0 - 1e-12)

    def step(self, info: dict) -> None:
        err = self.target(info) - self.bias
        dist = _norm(err)
        speed = np.minimum(dist / self.dt, np.sqrt(2.0 * self.a_max * dist))
        desired = err / np.maximum(dist, 1e-300) * speed
        self.advance(self.rate + clip_norm(desired - self.rate, self.a_max * self.dt))

    def advance(self, cand: np.ndarray) -> None:
        """Take the candidate rate (B, 3), already within a_max·ΔT of the previous rate, through
        the rate cap and the braking invariant (see the class doc), then move the bias."""
        cand = clip_norm(cand, self.r_max)
        ok = self._keeps_cap(cand)
        if not np.all(ok):
            prev = self.rate
            s = _norm(prev)
            brake = prev - prev / np.maximum(s, 1e-300) * np.minimum(s, self.a_max * self.dt)
            lo, hi = np.zeros(len(ok)), np.ones(len(ok))
            rows = ~ok
            for _ in range(40):  # lo stays feasible (λ = 0 is the braking rate)
                mid = 0.5 * (lo + hi)
                feas = self._keeps_cap(brake + mid[:, None] * (cand - brake))
                lo = np.where(rows & feas, mid, lo)
                hi = np.where(rows & ~feas, mid, hi)
            cand = np.where(rows[:, None], brake + lo[:, None] * (cand - brake), cand)
        self.rate = cand
        self.bias = self.bias + cand * self.dt

    def offset(self) -> np.ndarray:
        return self.bias

    def extra_info(self) -> dict:
        return {"attack_bias": self.bias.copy(), "attack_bias_rate": self.rate.copy()}


class SpoofingWrapper(gym.Wrapper):
    """Applies an attack model to a single `UAVDeconflictionEnv` (observations only)."""

    def __init__(self, env: gym.Env, attack) -> None:
        super().__init__(env)
        self.attack = attack
        self._rngs: list[np.random.Generator] | None = None
        self._all = np.arange(1)

    def reset(self, *, seed=None, options=None):
        if seed is not None or self._rngs is None:
            self._rngs = row_streams(seed, 1)
        _, info = self.env.reset(seed=seed, options=options)
        self.attack.reset(self._all, _batch(info), self._rngs, 1)
        return self._observe(info)

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        self.attack.step(_batch(info))
        obs, info = self._observe(info)
        return obs, reward, terminated, truncated, info

    def _observe(self, info):
        base = self.env.unwrapped
        base.spoof_bias = self.attack.offset()[0]
        obs, fresh = base.observe()
        info.update(fresh)
        info.update({k: v[0] for k, v in self.attack.extra_info().items()})
        return obs, info


class VectorSpoofingWrapper(VectorWrapper):
    """Applies an attack model to a `UAVDeconflictionVectorEnv`, row by row, with autoreset."""

    def __init__(self, env: VectorEnv, attack) -> None:
        super().__init__(env)
        self.attack = attack
        self._rngs: list[np.random.Generator] | None = None

    def reset(self, *, seed=None, options=None):
        if seed is not None or self._rngs is None:
            self._rngs = row_streams(seed, self.num_envs)
        _, info = self.env.reset(seed=seed, options=options)
        self.attack.reset(np.arange(self.num_envs), info, self._rngs, self.num_envs)
        return self._observe(info)

    def step(self, actions):
        _, reward, terminated, truncated, info = self.env.step(actions)
        self.attack.step(info)
        started = np.flatnonzero(info["episode_start"])
        if started.size:
            self.attack.reset(started, info, self._rngs, self.num_envs)
        obs, info = self._observe(info)
        return obs, reward, terminated, truncated, info

    def _observe(self, info):
        base = self.env.unwrapped
        base.spoof_bias = self.attack.offset()
        obs, fresh = base.observe()
        info.update(fresh)
        info.update(self.attack.extra_info())
        return obs, info


def _batch(info: dict) -> dict:
    """A single env's info viewed as a batch of one row."""
    return {k: np.asarray(v)[None] for k, v in info.items()}


class FixedSpoofing(SpoofingWrapper):
    """Fixed GNSS spoofing of a single env: `FixedSpoofing(env, bias=(bx, by, bz))` or
    `FixedSpoofing(env, magnitude=m)` (random direction per episode). For either kind of env, see
    `fixed_spoofing`."""

    def __init__(self, env, bias=None, magnitude=None, onset=0) -> None:
        _single(env, "fixed_spoofing")
        super().__init__(env, FixedBiasAttack(bias=bias, magnitude=magnitude, onset=onset))


class DynamicSpoofing(SpoofingWrapper):
    """Dynamic obstacle-luring spoofing of a single env with the paper's defaults (see
    `DynamicLuringAttack`). For either kind of env, see `dynamic_spoofing`."""

    def __init__(self, env, **kwargs) -> None:
        _single(env, "dynamic_spoofing")
        kwargs.setdefault("dt", env.unwrapped.config.dt)
        super().__init__(env, DynamicLuringAttack(**kwargs))


def _single(env, factory: str) -> None:
    if isinstance(env, VectorEnv):
        raise TypeError(f"a vector env takes envs.{factory}(env, ...) (a VectorSpoofingWrapper)")


def fixed_spoofing(env, bias=None, magnitude=None, onset=0):
    """Fixed GNSS spoofing of a single env (FixedSpoofing) or a vector env (a VectorSpoofingWrapper)."""
    if isinstance(env, VectorEnv):
        return VectorSpoofingWrapper(env, FixedBiasAttack(bias=bias, magnitude=magnitude, onset=onset))
    return FixedSpoofing(env, bias=bias, magnitude=magnitude, onset=onset)


def dynamic_spoofing(env, **kwargs):
    """Dynamic luring spoofing of a single env (DynamicSpoofing) or a vector env (a VectorSpoofingWrapper)."""
    if isinstance(env, VectorEnv):
        kwargs.setdefault("dt", env.unwrapped.config.dt)
        return VectorSpoofingWrapper(env, DynamicLuringAttack(**kwargs))
    return DynamicSpoofing(env, **kwargs)
