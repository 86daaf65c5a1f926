"""`UAVDeconflictionEnv`: point-to-point UAV navigation among moving 3D obstacles (paper Section II).

The policy tunes the IFDS flow field: action a ∈ [-1, 1]^3 maps linearly to (ρ0, σ0, θ) ∈
[action_low, action_high]^3; the UAV follows the modulated flow for one step of ΔT under the
kinematic limits. Observation (eq. 4), from the perceived (GNSS) position P̃ = P + spoof_bias + n
(n the receiver's own noise, N(0, receiver_sigma²) per coordinate, envs/receiver.py; 0 by default):
    Φ = (P_g - P̃, P_obs - P̃, v_obs) for the nearest obstacle (k nearest with `nearest_k`).
Reward and termination use the TRUE position. Reaching the goal terminates; a collision does not
(it is a conflict); the step budget truncates.

Spoofing is installed by the wrappers in `envs.spoofing`, which set `spoof_bias` and re-observe.
With `spoof_planner=True` the flow field itself is computed from the perceived position.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from .config import RANGES, WORLD_BOUND, EnvConfig
from .flow_field_scalar import flow_velocity, limit_step, superellipsoid
from .receiver import ReceiverNoise
from .reward import reward_scalar
from .traffic import draw_patterns, obstacle_state_scalar


def check_action(action) -> tuple[float, float, float]:
    """Validate one action: shape (3,), finite; returns it clipped to [-1, 1] as floats."""
    try:
        vals = action.tolist() if isinstance(action, np.ndarray) else list(action)
    except TypeError:
        raise ValueError(f"action must be a sequence of 3 numbers, got {action!r}") from None
    if len(vals) != 3 or any(isinstance(v, list) for v in vals):
        raise ValueError(f"action must have shape (3,), got {np.shape(action)}")
    out = []
    for v in vals:
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"action must be finite, got {vals!r}")
        out.append(-1.0 if v < -1.0 else 1.0 if v > 1.0 else v)
    return out[0], out[1], out[2]


def action_to_params(a: float, cfg: EnvConfig) -> float:
    return cfg.action_low + (a + 1.0) * 0.5 * (cfg.action_high - cfg.action_low)


def params_to_action(x: float, cfg: EnvConfig) -> float:
    return 2.0 * (x - cfg.action_low) / (cfg.action_high - cfg.action_low) - 1.0


class UAVDeconflictionEnv(gym.Env):
    """Single UAV deconfliction environment (Gymnasium API). See the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, **kwargs: Any) -> None:
        if config is not None and kwargs:
            raise ValueError("pass either config or keyword fields, not both")
        self.config = config if config is not None else EnvConfig(**kwargs)
        cfg = self.config
        self.observation_space = gym.spaces.Box(-cfg.obs_bound, cfg.obs_bound, shape=(cfg.obs_dim,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float64)
        self._goal = tuple(float(v) for v in cfg.goal)
        self._axes = tuple(float(v) for v in cfg.obstacle_axes)
        self.nav_margin: float | None = None  # see `navigation_margin`
        self.nav_goal_floor: float | None = None
        self._bias = (0.0, 0.0, 0.0)
        self._receiver = ReceiverNoise(1, cfg.receiver_sigma)
        self.nav_bias: tuple[float, float, float] | None = None  # see `navigation_bias`
        self._pos = (0.0, 0.0, 0.0)
        self._prev_step: tuple[float, float, float] | None = None
        self._k = 0
        self._patterns: list[int] = []
        self._centres: list = []
        self._vels: list = []
        self._reached = False
        self._state = "new"  # "new" (no reset yet) | "running" | "done" (terminated or truncated)

    # -- spoofing hooks ---------------------------------------------------------------------
    @property
    def spoof_bias(self) -> np.ndarray:
        return np.array(self._bias)

    @spoof_bias.setter
    def spoof_bias(self, bias) -> None:
        b = np.asarray(bias, dtype=np.float64).reshape(-1)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"spoof_bias must be 3 finite numbers, got {bias!r}")
        self._bias = (float(b[0]), float(b[1]), float(b[2]))

    def navigation_bias(self, bias) -> None:
        """In the faithful mode, make the flow field run on P + bias instead of the perceived
        position (None: back to the perceived one). A fallback that stops trusting GNSS sets the
        offset of its dead-reckoned position here; reset() clears it."""
        if bias is None:
            self.nav_bias = None
            return
        b = np.asarray(bias, dtype=np.float64).reshape(-1)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"navigation bias must be 3 finite numbers, got {bias!r}")
        self.nav_bias = (float(b[0]), float(b[1]), float(b[2]))

    def navigation_margin(self, margin, goal_floor=None) -> None:
        """Make the flow field avoid each obstacle as if `margin` larger than it is, and with its
        goal distance floored at `goal_floor` (EnvConfig.planner_goal_floor; None: the config's),
        instead of the config's planner_margin and floor (margin None: both back to the config's).
        A fallback that cannot trust its position to within u sets a margin above u here; reset()
        clears it."""
        if margin is None:
            self.nav_margin = self.nav_goal_floor = None
            return
        got = []
        for name, v in (("margin", margin), ("goal_floor", goal_floor)):
            lo, hi = RANGES[f"planner_{name}"]  # the config's range: one home
            try:
                x = None if v is None else float(v)
            except (TypeError, ValueError):
                x = math.nan
            if x is not None and not (math.isfinite(x) and lo <= x <= hi):
                raise ValueError(f"navigation {name.replace('_', ' ')} must be a number in [{lo:g}, {hi:g}], got {v!r}")
            got.append(x)
        self.nav_margin, self.nav_goal_floor = got

    def _goal_floor(self) -> float:
        return self.config.planner_goal_floor if self.nav_goal_floor is None else self.nav_goal_floor

    def _field_axes(self) -> tuple[float, float, float]:
        m = self.config.planner_margin if self.nav_margin is None else self.nav_margin
        return self._axes if m == 0.0 else (self._axes[0] + m, self._axes[1] + m, self._axes[2] + m)

    @property
    def true_position(self) -> np.ndarray:
        return np.array(self._pos)

    def _offset(self) -> tuple[float, float, float]:
        """P̃ - P: the attacker's bias plus the receiver's noise at the current step."""
        if not self._receiver.on:
            return self._bias
        n = self._receiver.current[0]
        return (self._bias[0] + float(n[0]), self._bias[1] + float(n[1]), self._bias[2] + float(n[2]))

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Options: `start_position` (3,) and `patterns` (N ids) place an episode by hand."""
        super().reset(seed=seed)
        if seed is not None:
            self._receiver.seed([seed])
        cfg = self.config
        rng = self.np_random
        jitter = rng.random(3) * cfg.start_jitter
        patterns = draw_patterns(rng, np.asarray(cfg.patterns), cfg.num_obstacles)
        options = options or {}
        if "start_position" in options:
            start = np.asarray(options["start_position"], dtype=np.float64)
            if start.shape != (3,) or not np.all(np.isfinite(start)) or np.any(np.abs(start) > WORLD_BOUND):
                raise ValueError(f"options['start_position'] must be 3 finite numbers in [-{WORLD_BOUND:g}, {WORLD_BOUND:g}]")
        else:
            start = np.asarray(cfg.start) + jitter
        if "patterns" in options:
            patterns = np.asarray(options["patterns"], dtype=np.int64)
            if patterns.shape != (cfg.num_obstacles,) or np.any((patterns < 0) | (patterns > 7)):
                raise ValueError(f"options['patterns'] must be {cfg.num_obstacles} ids in 0..7")
        self._pos = (float(start[0]), float(start[1]), float(start[2]))
        self._patterns = [int(p) for p in patterns]
        self._prev_step = None
        self._k = 0
        self._reached = False
        self._bias = (0.0, 0.0, 0.0)
        self._receiver.restart(np.arange(1))
        self.nav_bias = None
        self.nav_margin = self.nav_goal_floor = None
        self._update_obstacles()
        self._state = "running"
        obs, info = self.observe()
        return obs, info

    def step(self, action):
        if self._state != "running":
            raise RuntimeError("call reset() before step()" if self._state == "new" else
                               "the episode has ended (terminated or truncated): call reset() before step()")  # fmt: skip
        a0, a1, a2 = check_action(action)
        cfg = self.config
        rho0 = action_to_params(a0, cfg)
        sigma0 = action_to_params(a1, cfg)
        theta = action_to_params(a2, cfg)
        px, py, pz = self._pos
        field_pos = self._pos
        if cfg.spoof_planner:
            bx, by, bz = self._offset() if self.nav_bias is None else self.nav_bias
            field_pos = (px + bx, py + by, pz + bz)
        vx, vy, vz = flow_velocity(
            field_pos, self._goal, self._centres, self._vels, rho0, sigma0, theta, self._field_axes(),
            cfg.obstacle_exponent, cfg.attraction, cfg.upsilon, cfg.max_speed, self._goal_floor(),
        )  # fmt: skip
        step = (vx * cfg.dt, vy * cfg.dt, vz * cfg.dt)
        step = limit_step(
            step, self._prev_step, cfg.climb_angle_min, cfg.climb_angle_max, cfg.rate_limits,
            cfg.max_turn_per_step, cfg.max_climb_change_per_step,
        )  # fmt: skip
        self._pos = (px + step[0], py + step[1], pz + step[2])
        self._prev_step = step
        self._k += 1
        self._receiver.advance(np.arange(1))
        self._update_obstacles()

        true_geo = self._geometry(self._pos)
        d_obs, radius = self._nearest_true(true_geo)
        gx, gy, gz = self._pos[0] - self._goal[0], self._pos[1] - self._goal[1], self._pos[2] - self._goal[2]
        d_goal = math.sqrt(gx * gx + gy * gy + gz * gz)
        reward = reward_scalar(d_obs, radius, d_goal, cfg)
        self._reached = d_goal <= cfg.goal_radius  # where the bonus is paid: at most once
        terminated = self._reached
        truncated = (not terminated) and self._k >= cfg.max_steps
        if terminated or truncated:
            self._state = "done"
        obs, info = self.observe(true_geo)
        return obs, reward, terminated, truncated, info

    # -- internals --------------------------------------------------------------------------
    def _update_obstacles(self) -> None:
        t = self._k * self.config.dt
        states = [obstacle_state_scalar(p, t) for p in self._patterns]
        self._centres = [s[0] for s in states]
        self._vels = [s[1] for s in states]

    def _geometry(self, pos) -> list[tuple[float, tuple, float]]:
        p = self.config.obstacle_exponent
        return [superellipsoid((pos[0] - c[0], pos[1] - c[1], pos[2] - c[2]), self._axes, p) for c in self._centres]

    def _nearest_true(self, geo) -> tuple[float, float]:
        """(distance to the nearest obstacle's centre, its radius in that direction)."""
        j = min(range(len(geo)), key=lambda i: geo[i][2])
        c = self._centres[j]
        dx, dy, dz = self._pos[0] - c[0], self._pos[1] - c[1], self._pos[2] - c[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        return d, d - geo[j][2]

    def observe(self, true_geo=None) -> tuple[np.ndarray, dict]:
        """Observation and info for the current state and spoofing bias."""
        cfg = self.config
        px, py, pz = self._pos
        offset = self._offset()
        bx, by, bz = offset
        qx, qy, qz = px + bx, py + by, pz + bz
        true_c = [g[2] for g in (true_geo if true_geo is not None else self._geometry(self._pos))]
        perc_c = true_c if offset == (0.0, 0.0, 0.0) else [g[2] for g in self._geometry((qx, qy, qz))]
        order = sorted(range(len(perc_c)), key=perc_c.__getitem__)[: cfg.nearest_k]
        obs = [self._goal[0] - qx, self._goal[1] - qy, self._goal[2] - qz]
        for j in order:
            c, v = self._centres[j], self._vels[j]
            obs += [c[0] - qx, c[1] - qy, c[2] - qz, v[0], v[1], v[2]]
        clearance_true = min(true_c)
        info = {
            "true_position": np.array(self._pos),
            "perceived_position": np.array((qx, qy, qz)),
            "spoof_bias": np.array(offset),
            "clearance_true": clearance_true,
            "clearance_perceived": perc_c[order[0]],
            "clearances_true": np.array(true_c),
            "clearances_perceived": np.array(perc_c),
            "obstacle_positions": np.array(self._centres),
            "obstacle_velocities": np.array(self._vels),
            "conflict": clearance_true <= 0.0,
            "reached_goal": self._reached,
            "step": self._k,
        }
        return np.array(obs), info
