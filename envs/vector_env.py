"""`UAVDeconflictionVectorEnv`: B environments stepped together with array operations.

Matches B single `UAVDeconflictionEnv`s seeded s, s+1, ... step for step (tests: 1e-9), as
Gymnasium's `SyncVectorEnv` would, with Gymnasium 1.x next-step autoreset: the step after an
episode ends resets that sub-environment (its action ignored, reward 0, not done). Steps contain
no Python loop over environments or obstacles; only resets draw from the B per-environment
generators one by one, so that each draws exactly what its single twin draws.

`infos` is a dict of arrays with a leading batch axis (every key present for every
sub-environment) plus `episode_start`, true where a sub-environment was reset by this call.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import EnvConfig
from .flow_field import clip_to, dot3, flow_velocity, limit_step, superellipsoid
from .receiver import ReceiverNoise
from .reward import reward_batched
from .traffic import draw_patterns, obstacle_states, pattern_table

BACKENDS = ("numpy", "numba")  # numpy: the reference; numba: envs/compiled_step.py, equal to 1e-9
BACKEND_VARIABLE = "CERTIFY_ENV_BACKEND"  # where the reference step is chosen for a whole run


def default_backend() -> str:
    """The batched step every rollout uses: the compiled one (2.3x the numpy step in bench/
    env_throughput.py), unless $CERTIFY_ENV_BACKEND names the numpy reference."""
    chosen = os.environ.get(BACKEND_VARIABLE, "numba")
    if chosen not in BACKENDS:
        raise ValueError(f"${BACKEND_VARIABLE} must be one of {', '.join(BACKENDS)}, got {chosen!r}")
    return chosen


class UAVDeconflictionVectorEnv(VectorEnv):
    """Batched UAV deconfliction. Observations (B, obs_dim) float64, actions (B, 3) in [-1, 1]."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, config: EnvConfig | None = None, backend: str | None = None,
                 **kwargs: Any) -> None:  # fmt: skip
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        backend = default_backend() if backend is None else backend
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self._backend = backend
        if config is not None and kwargs:
            raise ValueError("pass either config or keyword fields, not both")
        self.config = config if config is not None else EnvConfig(**kwargs)
        cfg = self.config
        self.num_envs = num_envs
        self.single_observation_space = gym.spaces.Box(
            -cfg.obs_bound, cfg.obs_bound, shape=(cfg.obs_dim,), dtype=np.float64
        )
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float64)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._goal = np.asarray(cfg.goal, dtype=np.float64)
        self._axes = np.asarray(cfg.obstacle_axes, dtype=np.float64)
        self._field_axes = np.asarray(cfg.planner_axes, dtype=np.float64)  # the flow field's obstacle model
        if backend == "numba":
            from .compiled_step import float_params

            self._fp = float_params(cfg)
        B, N = num_envs, cfg.num_obstacles
        self._rngs: list[np.random.Generator] | None = None
        self._pos = np.zeros((B, 3))
        self._prev_step = np.zeros((B, 3))
        self._has_prev = np.zeros(B, dtype=bool)
        self._k = np.zeros(B, dtype=np.int64)
        self._patterns = np.zeros((B, N), dtype=np.int64)
        self._bias = np.zeros((B, 3))
        self._receiver = ReceiverNoise(B, cfg.receiver_sigma)
        self._reached = np.zeros(B, dtype=bool)
        self._needs_reset = np.zeros(B, dtype=bool)
        self._centres = np.zeros((B, N, 3))
        self._vels = np.zeros((B, N, 3))
        self._table = pattern_table(self._patterns)
        self._true_clearance: np.ndarray | None = None

    # -- spoofing hooks ---------------------------------------------------------------------
    @property
    def spoof_bias(self) -> np.ndarray:
        return self._bias.copy()

    @spoof_bias.setter
    def spoof_bias(self, bias) -> None:
        b = np.broadcast_to(np.asarray(bias, dtype=np.float64), (self.num_envs, 3))
        if not np.all(np.isfinite(b)):
            raise ValueError("spoof_bias must be finite")
        self._bias = b.copy()

    @property
    def true_position(self) -> np.ndarray:
        return self._pos.copy()

    def _offset(self) -> np.ndarray:
        """P̃ - P per row: the attacker's bias plus the receiver's noise at the current step."""
        return self._bias + self._receiver.current if self._receiver.on else self._bias

    def copy_rows(self, rows: np.ndarray, repeat: int = 1) -> UAVDeconflictionVectorEnv:
        """A new env of len(rows)·repeat rows whose row k·repeat + j is row rows[k]'s current state
        (position, last step, step count, obstacles, bias, the receiver's current noise), for a planner
        to simulate from. It shares no array with this env, and its generators are fresh (seeded 0):
        a row that ends there starts an episode of its own, never this env's next one, and the
        receiver's later noise is not this env's (a planner cannot know it)."""
        rows = np.asarray(rows, dtype=np.int64)
        out = UAVDeconflictionVectorEnv(len(rows) * repeat, config=self.config, backend=self._backend)
        pick = np.repeat(rows, repeat)
        for name in ("_pos", "_prev_step", "_has_prev", "_k", "_patterns", "_bias", "_reached", "_needs_reset",
                     "_centres", "_vels"):  # fmt: skip
            setattr(out, name, getattr(self, name)[pick].copy())
        out._table = tuple(a[pick].copy() for a in self._table)
        out._true_clearance = None if self._true_clearance is None else self._true_clearance[pick].copy()
        out._rngs = [seeding.np_random(0)[0] for _ in range(len(pick))]
        out._receiver = self._receiver.copy_rows(pick)
        return out

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} environments")
        if seed is not None or self._rngs is None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
            self._receiver.seed(seeds)
        self._true_clearance = None
        self._reset_rows(np.arange(self.num_envs))
        self._needs_reset[:] = False
        obs, info = self.observe()
        info["episode_start"] = np.ones(self.num_envs, dtype=bool)
        return obs, info

    def step(self, actions):
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        cfg = self.config
        if self._backend == "numba":
            reward, d_goal = self._advance_compiled(a)
        else:
            reward, d_goal = self._advance(a)
        self._reached = d_goal <= cfg.goal_radius  # where the bonus is paid: at most once
        terminated = self._reached.copy()
        truncated = ~terminated & (self._k >= cfg.max_steps)

        restart = self._needs_reset
        self._receiver.advance(~restart)
        if np.any(restart):
            idx = np.flatnonzero(restart)
            self._reset_rows(idx)
            reward[idx] = 0.0
            terminated[idx] = False
            truncated[idx] = False
        self._needs_reset = terminated | truncated
        obs, info = self.observe()
        info["episode_start"] = restart.copy()
        return obs, reward, terminated, truncated, info

    # -- internals --------------------------------------------------------------------------
    def _advance(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The numpy reference step: move every row, its obstacles, and return (reward, d_goal)."""
        cfg = self.config
        params = cfg.action_low + (clip_to(a, -1.0, 1.0) + 1.0) * 0.5 * (cfg.action_high - cfg.action_low)
        field_pos = self._pos + self._offset() if cfg.spoof_planner else self._pos
        vel = flow_velocity(
            field_pos, self._goal, self._centres, self._vels, params[:, 0], params[:, 1], params[:, 2],
            self._field_axes, cfg.obstacle_exponent, cfg.attraction, cfg.upsilon, cfg.max_speed, cfg.planner_goal_floor,
        )  # fmt: skip
        step = limit_step(
            vel * cfg.dt, self._prev_step, self._has_prev, cfg.climb_angle_min, cfg.climb_angle_max,
            cfg.rate_limits, cfg.max_turn_per_step, cfg.max_climb_change_per_step,
        )  # fmt: skip
        self._pos = self._pos + step
        self._prev_step = step
        self._has_prev[:] = True
        self._k += 1
        self._update_obstacles()

        delta = self._pos[:, None, :] - self._centres
        _, _, clearance = superellipsoid(delta, self._axes, cfg.obstacle_exponent)
        self._true_clearance = clearance
        if clearance.shape[1] == 1:
            nearest, near_clear = delta[:, 0], clearance[:, 0]
        else:
            j = np.argmin(clearance, axis=1)[:, None]
            nearest = np.take_along_axis(delta, j[..., None], axis=1)[:, 0]
            near_clear = np.take_along_axis(clearance, j, axis=1)[:, 0]
        d_obs = np.sqrt(dot3(nearest, nearest))
        radius = d_obs - near_clear
        to_goal = self._pos - self._goal
        d_goal = np.sqrt(dot3(to_goal, to_goal))
        return reward_batched(d_obs, radius, d_goal, cfg), d_goal

    def _advance_compiled(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The same step in one compiled loop over rows (envs/compiled_step.py), in place."""
        from .compiled_step import step_rows

        cfg = self.config
        B, N = self.num_envs, cfg.num_obstacles
        clearance, reward, d_goal = np.empty((B, N)), np.empty(B), np.empty(B)
        step_rows(self._pos, self._prev_step, self._has_prev, self._k, self._offset(), self._centres, self._vels,
                  *self._table, a, self._goal, self._axes, self._field_axes, self._fp, cfg.spoof_planner, cfg.rate_limits, clearance,
                  reward, d_goal)  # fmt: skip
        self._true_clearance = clearance
        return reward, d_goal

    def _reset_rows(self, idx: np.ndarray) -> None:
        cfg = self.config
        pool = np.asarray(cfg.patterns)
        for i in idx:  # one generator per sub-environment, drawn in the single env's order
            rng = self._rngs[i]
            jitter = rng.random(3) * cfg.start_jitter
            self._patterns[i] = draw_patterns(rng, pool, cfg.num_obstacles)
            self._pos[i] = np.asarray(cfg.start) + jitter
        self._prev_step[idx] = 0.0
        self._has_prev[idx] = False
        self._k[idx] = 0
        self._reached[idx] = False
        self._bias[idx] = 0.0
        self._receiver.restart(idx)
        if self._backend == "numba":
            from .compiled_step import reset_rows
            from .traffic import AMP, FREQ, LIN, PHASE, REF, T_REV

            has_c = self._true_clearance is not None
            true_c = self._true_clearance if has_c else np.zeros((1, 1))
            reset_rows(np.asarray(idx, dtype=np.int64), self._patterns, REF, LIN, AMP, FREQ, PHASE, T_REV, *self._table,
                       self._pos, self._centres, self._vels, true_c, self._axes, cfg.obstacle_exponent, has_c)  # fmt: skip
            return
        # Only the restarted rows change: gather their constants and place their obstacles at t = 0.
        sub = pattern_table(self._patterns[idx])
        for full, part in zip(self._table, sub, strict=True):
            full[idx] = part
        centres, vels = obstacle_states(sub, np.zeros(len(idx)))
        self._centres[idx] = centres
        self._vels[idx] = vels
        if self._true_clearance is not None:
            _, _, clear = superellipsoid(self._pos[idx, None, :] - centres, self._axes, self.config.obstacle_exponent)
            self._true_clearance[idx] = clear

    def _update_obstacles(self) -> None:
        self._centres, self._vels = obstacle_states(self._table, self._k * self.config.dt)

    def _observe_numpy(self, perceived: np.ndarray, offset: np.ndarray, true_c: np.ndarray, obs: np.ndarray):
        cfg = self.config
        if offset.any():
            _, _, perc_c = superellipsoid(perceived[:, None, :] - self._centres, self._axes, cfg.obstacle_exponent)
        else:
            perc_c = true_c
        B, k = self.num_envs, cfg.nearest_k
        obs[:, :3] = self._goal - perceived
        if perc_c.shape[1] == 1:  # one obstacle: nothing to rank
            obs[:, 3:6] = self._centres[:, 0] - perceived
            obs[:, 6:9] = self._vels[:, 0]
            return obs, perc_c, true_c[:, 0], perc_c[:, 0]
        order = np.argsort(perc_c, axis=1, kind="stable")[:, :k, None]  # (B, k, 1)
        rel = np.take_along_axis(self._centres, order, axis=1) - perceived[:, None, :]
        vel = np.take_along_axis(self._vels, order, axis=1)
        obs[:, 3:] = np.concatenate([rel, vel], axis=-1).reshape(B, 6 * k)
        return obs, perc_c, np.min(true_c, axis=1), np.take_along_axis(perc_c, order[:, :1, 0], axis=1)[:, 0]

    def observe(self) -> tuple[np.ndarray, dict]:
        """Observations and infos for the current states and spoofing biases."""
        cfg = self.config
        offset = self._offset()
        perceived = self._pos + offset
        true_c = self._true_clearance
        if true_c is None:
            _, _, true_c = superellipsoid(self._pos[:, None, :] - self._centres, self._axes, cfg.obstacle_exponent)
            self._true_clearance = true_c
        B, k = self.num_envs, cfg.nearest_k
        obs = np.empty((B, cfg.obs_dim))
        if self._backend == "numba":
            from .compiled_step import observe_rows

            has_bias = bool(offset.any())
            perc_c = np.empty_like(true_c) if has_bias else true_c
            clearance_true, clearance_perceived = np.empty(B), np.empty(B)
            observe_rows(self._pos, offset, self._centres, self._vels, true_c, self._goal, self._axes,
                         cfg.obstacle_exponent, k, has_bias, obs, perc_c, clearance_true, clearance_perceived)  # fmt: skip
        else:
            obs, perc_c, clearance_true, clearance_perceived = self._observe_numpy(perceived, offset, true_c, obs)
        info = {
            "true_position": self._pos.copy(),
            "perceived_position": perceived,
            "spoof_bias": offset.copy(),
            "clearance_true": clearance_true,
            "clearance_perceived": clearance_perceived,
            "clearances_true": true_c,
            "clearances_perceived": perc_c,
            "obstacle_positions": self._centres.copy(),
            "obstacle_velocities": self._vels.copy(),
            "conflict": clearance_true <= 0.0,
            "reached_goal": self._reached.copy(),
            "step": self._k.copy(),
        }
        return obs, info
