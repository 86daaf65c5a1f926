"""A verification scenario: one UAV, no obstacle or several (1-4) on their known trajectories, a box
of start positions, a threat set (||b_t||∞ <= β at every step and, optionally, ||b_t - b_{t-1}||∞ <= ρ:
ρ = 0 is one constant bias, the fixed spoofing attack; plus, optionally, a wander of ||e_t||∞ <= w
free at every step: certify.reach.threat), and a horizon H; with what the env needs
to replay it (an EnvConfig and reset options).

The obstacles' centres and velocities at step k are the env's own (envs.traffic.obstacle_states at
t = k·dt, in float64): the verifier treats them as exact, which they are for the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs import EnvConfig
from envs.traffic import obstacle_states, pattern_table

MAX_VERIFIED_OBSTACLES = 4  # densities 1-4: the pairwise weights' cost grows as N²


@dataclass(frozen=True)
class Scenario:
    env: EnvConfig  # num_obstacles 1 + len(others), nearest_k 1, spoof_planner True (faithful), spheres (exponent 1)
    pattern: int | None  # the first obstacle's trajectory pattern; None: no obstacle (the attractive field only)
    start: tuple[float, float, float]  # centre of the start box
    start_radius: float  # start box: start ± start_radius in each coordinate
    beta: float  # ||b_t||∞ <= beta at every step (the total offset of the perceived position)
    horizon: int
    bias_rate: float | None = None  # ||b_t - b_{t-1}||∞ <= bias_rate; None: any sequence; 0: a constant bias
    # run through the whole encounter: horizon = the env's max_steps, and a box stops where its
    # exposure to the obstacle has soundly ended (certify.reach.encounter: the goal, or out of
    # reach); False: a fixed horizon, every box run to it (a box inside the goal ball still stops)
    encounter: bool = False
    # the other obstacles' patterns, in the env's obstacle order after `pattern` (the order breaks
    # ties of the nearest obstacle the actor observes, as the env's stable sort does)
    others: tuple[int, ...] = ()
    # b_t = m_t + e_t: m_t the set above (||m_t||∞ <= beta, the rate cap), e_t a wander of
    # ||e_t||∞ <= wander free at every step (certify.reach.threat): a constant bias plus the
    # receiver's noise, or a bias kept near its value at reset
    wander: float = 0.0

    def __post_init__(self) -> None:
        cfg = self.env
        if not cfg.spoof_planner:
            raise ValueError("verification is for the faithful mode (spoof_planner=True): there the bias moves the flow field")
        if cfg.obstacle_exponent != 1.0 or len(set(cfg.obstacle_axes)) != 1:
            raise ValueError("the verifier bounds spherical obstacles (obstacle_exponent 1, equal axes)")
        if self.pattern is None and self.others:
            raise ValueError("other obstacles need a first one (pattern None is the scene without obstacles)")
        for p in (self.pattern, *self.others) if self.pattern is not None else ():
            if not (isinstance(p, int) and 0 <= p < 8):
                raise ValueError(f"pattern ids must be in 0..7 (or pattern None), got {p!r}")
        if len(set(self.patterns)) != len(self.patterns) or len(self.patterns) > MAX_VERIFIED_OBSTACLES:
            raise ValueError(f"the obstacles' patterns must be distinct, at most {MAX_VERIFIED_OBSTACLES}, got {self.patterns}")
        if cfg.nearest_k != 1 or cfg.num_obstacles != max(1, len(self.patterns)):
            raise ValueError(f"the env must hold the scenario's {max(1, len(self.patterns))} obstacle(s) "
                             f"(num_obstacles {cfg.num_obstacles}) and observe the nearest one (nearest_k 1)")
        if not (np.isfinite(self.beta) and self.beta >= 0 and np.isfinite(self.start_radius) and self.start_radius >= 0):
            raise ValueError("beta and start_radius must be finite and >= 0")
        if not (isinstance(self.wander, int | float) and np.isfinite(self.wander) and self.wander >= 0):
            raise ValueError(f"wander must be finite and >= 0, got {self.wander!r}")
        if self.bias_rate is not None and not (np.isfinite(self.bias_rate) and self.bias_rate >= 0):
            raise ValueError(f"bias_rate must be finite and >= 0 (or None: any sequence), got {self.bias_rate!r}")
        if not (isinstance(self.horizon, int) and 1 <= self.horizon <= cfg.max_steps):
            raise ValueError(f"horizon must be an integer in 1..{cfg.max_steps}")
        if self.encounter and self.horizon != cfg.max_steps:
            raise ValueError(f"the encounter runs to the episode's end: horizon must be max_steps ({cfg.max_steps})")

    @property
    def radius(self) -> float:
        return float(self.env.obstacle_axes[0])

    @property
    def field_radius(self) -> float:
        """The radius the flow field avoids: the obstacle's plus EnvConfig.planner_margin (the
        clearance checked is the true radius's)."""
        return float(self.env.planner_axes[0])

    @property
    def patterns(self) -> tuple[int, ...]:
        """Every obstacle's pattern id, in the env's order; () without an obstacle."""
        return () if self.pattern is None else (self.pattern, *self.others)

    def obstacle(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The first obstacle's (centre, velocity) at step k, each (3,); for no obstacle, a far
        point at rest (unused)."""
        c, v = self.obstacles(k)
        return c[0], v[0]

    def obstacles(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Every obstacle's (centres, velocities) at step k, each (N, 3); for no obstacle, one far
        point at rest (unused)."""
        if self.pattern is None:
            return np.full((1, 3), 1e6), np.zeros((1, 3))
        c, v = obstacle_states(pattern_table(np.array([self.patterns])), np.array([k * self.env.dt]))
        return c[0], v[0]

    @property
    def bias_memory(self) -> bool:
        """Whether the threat ties each step's bias to the previous one (a rate cap below 2β):
        then the bias is part of the verifier's state, and the start set it splits is the
        perceived one (certify.reach.threat)."""
        return self.bias_rate is not None and self.bias_rate < 2.0 * self.beta

    def start_box(self) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(self.start, dtype=np.float64)
        return s - self.start_radius, s + self.start_radius

    def replay(self) -> dict:
        """The env config and reset options that fly this scenario from the start box's centre."""
        return {"env_config": self.env.to_dict(), "reset_options": {"start_position": list(self.start),
                "patterns": list(self.patterns) or None}}  # fmt: skip


def faithful_env(env_config: EnvConfig, density: int = 1) -> EnvConfig:
    """A policy's env config as the verifier flies it: `density` obstacles, the actor shown the
    nearest, the faithful mode (the planner on the perceived position)."""
    return EnvConfig.from_dict({**env_config.to_dict(), "num_obstacles": density, "nearest_k": 1, "spoof_planner": True})
