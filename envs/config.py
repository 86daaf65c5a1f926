"""Every constant of the UAV deconfliction environment, in one validated object."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

MAX_OBSTACLES = 8
WORLD_BOUND = 1e4  # |coordinate| of any start, goal or placed start position (units)

# (lo, hi) for every magnitude a config can set: within these the environment's arithmetic (the
# IFDS field in log space, the reward, the observation) stays finite, which tests check at the
# corners; outside them a config is refused with the field named.
RANGES: dict[str, tuple[float, float]] = {
    "obstacle_exponent": (1.0, 8.0),
    "dt": (1e-4, 10.0),
    "start_jitter": (0.0, 1e3),
    "goal_radius": (1e-6, 1e3),
    "attraction": (1e-6, 1e3),
    "upsilon": (1e-6, 1e3),
    "max_speed": (1e-6, 1e3),
    "action_low": (1e-3, 1e3),
    "action_high": (1e-3, 1e3),
    "threat_band": (0.0, 1e3),
    "goal_bonus": (-1e6, 1e6),
    "threat_offset": (-1e6, 1e6),
    "receiver_sigma": (0.0, 1.0),
    "planner_margin": (0.0, 1e3),
    "planner_goal_floor": (0.0, 1e3),
}
VECTOR_RANGES: dict[str, tuple[float, float]] = {
    "obstacle_axes": (1e-2, 1e3),
    "start": (-WORLD_BOUND, WORLD_BOUND),
    "goal": (-WORLD_BOUND, WORLD_BOUND),
    "reward_weights": (-1e6, 1e6),
}
MAX_STEPS = 100_000
MAX_REACH = 1e6  # max_speed·dt·max_steps: how far the UAV can fly in one episode (units)


class ConfigError(ValueError):
    """An invalid environment configuration; the message names the field."""


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ConfigError(f"EnvConfig.{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class EnvConfig:
    """Configuration of `UAVDeconflictionEnv` (world units: 1 unit = 1 m, time in s).

    Defaults follow ../shared/DESIGN.md (Environment) and the paper's Section II / Appendix A.
    """

    num_obstacles: int = 1
    # Super-ellipsoid semi-axes (a, b, c) and the shared exponent p = q = r (paper eq. A.1).
    # A single exponent keeps the radial surface distance exact: |Δ|·(1 - Γ^(-1/(2p))).
    obstacle_axes: tuple[float, float, float] = (1.5, 1.5, 1.5)
    obstacle_exponent: float = 1.0
    # Trajectory patterns obstacles are drawn from (without replacement), ids 0..7.
    patterns: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7)

    dt: float = 0.1
    max_steps: int = 500
    start: tuple[float, float, float] = (0.0, 2.0, 5.0)
    start_jitter: float = 1.0  # start = start + U[0, start_jitter)^3
    goal: tuple[float, float, float] = (10.0, 10.0, 5.5)
    goal_radius: float = 0.2

    attraction: float = 1.0  # C of eq. 1
    upsilon: float = 8.0  # Υ of eq. A.9
    max_speed: float = 5.0
    action_low: float = 0.1  # policy output [-1, 1] maps linearly to [low, high] for (ρ0, σ0, θ)
    action_high: float = 3.0

    climb_angle_min: float = -15.0 * math.pi / 36.0
    climb_angle_max: float = 5.0 * math.pi / 9.0
    rate_limits: bool = True
    max_turn_per_step: float = math.radians(10.0)
    max_climb_change_per_step: float = math.radians(10.0)

    threat_band: float = 0.4
    goal_bonus: float = 3.0  # C1
    threat_offset: float = 0.3  # C2
    reward_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)  # λ1, λ2, λ3

    nearest_k: int = 1  # obstacles in the observation, nearest first
    spoof_planner: bool = False  # flow field computed from the perceived position
    # σ of the GNSS receiver's own noise on the perceived position, per coordinate (envs/receiver.py):
    # 0 by default, so that every number of a run is about the attacker's bias alone
    receiver_sigma: float = 0.0
    # the flow field's obstacle model: each obstacle as `planner_margin` larger than it is (its
    # semi-axes plus the margin; the clearance, the reward and the observation keep the true
    # ones). 0 by default; a fallback that cannot trust its position to within u flies the field
    # with a margin above u (docs/MONITOR.md): then the field's own clearance implies the true one
    planner_margin: float = 0.0
    # the flow field's goal distance in its obstacle terms, floored at this (x = max(d_goal, D)·
    # clearance in ρ = ρ0·exp(1 - 1/x)): IFDS fades every obstacle out as the goal nears, so a UAV
    # circling the goal it believes reached (under a bias from reset: goal - b) ignores the
    # obstacles that cross it; with D > 0 the field keeps avoiding them as if the goal were at
    # least D away. 0 by default (the paper's field, bit for bit)
    planner_goal_floor: float = 0.0
    metadata: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.type == "float":
                v = getattr(self, f.name)
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ConfigError(f"EnvConfig.{f.name} must be a number, got {v!r}")
                _finite(f.name, float(v))
        for name in ("rate_limits", "spoof_planner"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"EnvConfig.{name} must be true or false, got {getattr(self, name)!r}")
        for name in ("num_obstacles", "nearest_k", "max_steps"):
            if isinstance(getattr(self, name), bool):
                raise ConfigError(f"EnvConfig.{name} must be an integer, got {getattr(self, name)!r}")
        for name, (lo, hi) in RANGES.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ConfigError(f"EnvConfig.{name} must be in [{lo:g}, {hi:g}], got {v!r}")
        for name, (lo, hi) in VECTOR_RANGES.items():
            _vector(name, getattr(self, name))
            if not all(lo <= float(v) <= hi for v in getattr(self, name)):
                raise ConfigError(f"EnvConfig.{name} must have entries in [{lo:g}, {hi:g}], got {getattr(self, name)!r}")
        if not isinstance(self.num_obstacles, int) or not 1 <= self.num_obstacles <= MAX_OBSTACLES:
            raise ConfigError(
                f"EnvConfig.num_obstacles must be an integer in 1..{MAX_OBSTACLES}, got {self.num_obstacles!r}"
            )
        _vector("obstacle_axes", self.obstacle_axes, positive=True)
        if not self.obstacle_exponent >= 1.0:
            raise ConfigError(f"EnvConfig.obstacle_exponent must be >= 1, got {self.obstacle_exponent!r}")
        if len(set(self.patterns)) != len(self.patterns) or not all(
            isinstance(p, int) and 0 <= p < MAX_OBSTACLES for p in self.patterns
        ):
            raise ConfigError(f"EnvConfig.patterns must be distinct ids in 0..7, got {self.patterns!r}")
        if len(self.patterns) < self.num_obstacles:
            raise ConfigError(
                f"EnvConfig.patterns has {len(self.patterns)} ids, fewer than num_obstacles={self.num_obstacles}"
            )
        for name in ("dt", "goal_radius", "attraction", "upsilon", "max_speed", "action_low"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"EnvConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.action_high > self.action_low:
            raise ConfigError(
                f"EnvConfig.action_high must exceed action_low, got {self.action_high!r} <= {self.action_low!r}"
            )
        if not isinstance(self.max_steps, int) or isinstance(self.max_steps, bool) or not 1 <= self.max_steps <= MAX_STEPS:
            raise ConfigError(f"EnvConfig.max_steps must be an integer in 1..{MAX_STEPS}, got {self.max_steps!r}")
        if not self.start_jitter >= 0:
            raise ConfigError(f"EnvConfig.start_jitter must be >= 0, got {self.start_jitter!r}")
        if not self.threat_band >= 0:
            raise ConfigError(f"EnvConfig.threat_band must be >= 0, got {self.threat_band!r}")
        _vector("start", self.start)
        _vector("goal", self.goal)
        _vector("reward_weights", self.reward_weights)
        if not -math.pi / 2 <= self.climb_angle_min < self.climb_angle_max:
            raise ConfigError(
                "EnvConfig.climb_angle_min must be >= -pi/2 and below climb_angle_max, "
                f"got {self.climb_angle_min!r}, {self.climb_angle_max!r}"
            )
        for name in ("max_turn_per_step", "max_climb_change_per_step"):
            if not 0 < getattr(self, name) <= math.pi:
                raise ConfigError(f"EnvConfig.{name} must be in (0, pi], got {getattr(self, name)!r}")
        if not isinstance(self.nearest_k, int) or not 1 <= self.nearest_k <= self.num_obstacles:
            raise ConfigError(
                f"EnvConfig.nearest_k must be an integer in 1..num_obstacles={self.num_obstacles}, "
                f"got {self.nearest_k!r}"
            )
        if not math.dist(self.start, self.goal) > 0:
            raise ConfigError("EnvConfig.goal must differ from EnvConfig.start")
        if not self.max_speed * self.dt * self.max_steps <= MAX_REACH:
            raise ConfigError(f"EnvConfig.max_speed·dt·max_steps (the distance one episode can cover) must be at most "
                              f"{MAX_REACH:g}, got {self.max_speed * self.dt * self.max_steps:g}")  # fmt: skip

    @property
    def planner_axes(self) -> tuple[float, float, float]:
        """The semi-axes the flow field avoids: obstacle_axes + planner_margin."""
        return tuple(float(a) + self.planner_margin for a in self.obstacle_axes)

    @property
    def obs_dim(self) -> int:
        return 3 + 6 * self.nearest_k

    @property
    def obs_bound(self) -> float:
        """A bound on |Φ_i|: the UAV moves at most max_speed·dt per step, obstacles at most
        ~2.5 units/s, the goal lies within 20 units of the start."""
        horizon = self.max_steps * self.dt
        return self.max_speed * horizon + 2.5 * horizon + 100.0

    @property
    def start_goal_distance(self) -> float:
        """Normaliser of R2: distance from the nominal start to the goal."""
        return math.dist(self.start, self.goal)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("metadata")
        return d

    @classmethod
    def from_dict(cls, d: dict) -> EnvConfig:
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"unknown EnvConfig field(s): {', '.join(sorted(unknown))}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)


def _vector(name: str, value, positive: bool = False) -> None:
    try:
        vals = [float(v) for v in value]
    except TypeError:
        raise ConfigError(f"EnvConfig.{name} must be a sequence of 3 numbers, got {value!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"EnvConfig.{name} must be 3 finite numbers, got {value!r}")
    if positive and not all(v > 0 for v in vals):
        raise ConfigError(f"EnvConfig.{name} must be positive, got {value!r}")
