"""Where a reachable box's exposure to the obstacles ends, soundly, so that the verifier can run
through the whole encounter and stop there.

A box of true positions at step k ends its exposure in one of two ways:
- **goal**: the whole box lies inside the goal ball at a step k >= 1. The env ends the episode at
  the first step whose true position is within `goal_radius` of the goal (envs.vector_env:
  terminated; it checks after each step, not at the start), so every trajectory in the box has
  ended by step k; nothing after it can collide.
- **out of reach**: however the UAV flies from the box, it cannot touch any obstacle before the
  run's horizon. Each step moves the UAV by at most max_speed·dt (the flow field's speed is
  clipped to max_speed and the kinematic limits keep a step's length), so at step j > k its true
  position lies in the box widened by r_j = (j - k)·(max_speed·dt + margin) in every coordinate
  (the ℓ∞ box around the ℓ2 ball); if that widened box's clearance lower bound to every obstacle
  at its known position at step j is positive for every j up to the horizon, no trajectory from
  the box reaches one. The widened boxes are themselves enclosures of the true positions,
  so the verifier keeps them (and their clearance bounds) as its boxes for those steps.

Neither rule guesses what the policy will do after step k: the first follows the env's own
termination, the second only the speed limit. The second is weak (it grows linearly with the
steps left) and mostly fires for obstacles moving away fast or near the horizon's end; the
first ends most encounters that the tube survives.

Cost: O(B·(H - k)) interval operations per call (every later step's obstacle position at once).
"""

from __future__ import annotations

import numpy as np

from .interval import Interval, norm3, round_down, round_up

GOAL = 1  # Run.ended_how codes
OUT_OF_REACH = 2
STEP_MARGIN = 1e-9  # per step and unit of coordinate size: the env's float64 step (verifier.FLOAT64_MARGIN)


def inside_goal(box: Interval, goal: np.ndarray, goal_radius: float) -> np.ndarray:
    """(B,) whether every point of each box (B, 3) lies within goal_radius of the goal, with the
    env's float64 distance (at most a few ulps above the real one) counted."""
    far = norm3(box - np.asarray(goal, dtype=np.float64)).hi
    return round_up(far * (1.0 + 1e-14)) <= goal_radius


def goal_floor(sc, k: int) -> float:
    """A lower bound on the perceived distance to the goal, |P + b - g|, of every trajectory still
    flying at step k >= 1: its true position is outside the goal ball (the env ends an episode
    at the first step inside it, with its float64 distance, a few ulps from the real one), and
    ||b||_2 <= √3·β. 0 at step 0 (a start is not checked) or where √3·β covers the ball."""
    if k < 1:
        return 0.0
    return max(0.0, sc.env.goal_radius * (1.0 - 1e-12) - np.sqrt(3.0) * sc.beta * (1.0 + 1e-12))


def step_reach(max_speed: float, dt: float, box: Interval) -> np.ndarray:
    """(B,) the most one step can move a true position from each box in any coordinate: the step's
    length bound plus the float margin of the env's step (verifier.FLOAT64_MARGIN)."""
    size = np.maximum(np.abs(box.lo), np.abs(box.hi)).max(axis=1)
    return round_up(max_speed * dt * (1.0 + 1e-12) + STEP_MARGIN * (1.0 + size + 2.0 * max_speed * dt))


def widened(box: Interval, reach: np.ndarray, steps: np.ndarray) -> Interval:
    """Boxes (B, J, 3): each box (B, 3) widened by steps[j]·reach[b] (steps (J,))."""
    r = round_up(reach[:, None, None] * steps[None, :, None].astype(np.float64))
    return Interval(round_down(box.lo[:, None, :] - r), round_up(box.hi[:, None, :] + r))  # outward, as every bound


def clear_after(box: Interval, k: int, centres: np.ndarray, radius: float, max_speed: float, dt: float,
                horizon: int) -> tuple[np.ndarray, Interval, np.ndarray]:  # fmt: skip
    """Whether every obstacle is out of reach of each box (B, 3) at step k for steps k+1..horizon.
    centres: (horizon + 1, N, 3) the obstacles' centres at each step ((horizon + 1, 3): one).
    Returns (ok (B,), the widened boxes (B, horizon - k, 3), their clearance lower bounds to the
    nearest obstacle (B, horizon - k))."""
    B = box.lo.shape[0]
    steps = np.arange(1, horizon - k + 1)
    if steps.size == 0:
        return np.ones(B, dtype=bool), Interval(np.zeros((B, 0, 3)), np.zeros((B, 0, 3))), np.zeros((B, 0))
    wide = widened(box, step_reach(max_speed, dt, box), steps)
    ahead = centres[k + 1:horizon + 1]
    ahead = ahead[:, None, :] if ahead.ndim == 2 else ahead  # (J, N, 3)
    clear = np.min([(norm3(wide - ahead[None, :, n]) - radius).lo for n in range(ahead.shape[1])], axis=0)
    return np.all(clear > 0, axis=1), wide, clear


def obstacle_track(sc) -> np.ndarray | None:
    """(H + 1, N, 3) the obstacles' centres at each step of a run through the encounter (the
    out-of-reach rule's input); None under a fixed horizon or without an obstacle, where only the
    goal rule applies (a box under a fixed horizon keeps its propagated, tighter boxes)."""
    if not sc.encounter or sc.pattern is None:
        return None
    return np.stack([sc.obstacles(j)[0] for j in range(sc.horizon + 1)])


def ends(sc, track: np.ndarray | None, box: Interval, k: int):
    """Whether each box (B, 3) of true positions at step k ends its exposure there. Returns
    (how (B,): 0, GOAL or OUT_OF_REACH; the widened boxes (B, H - k, 3) of steps k+1..H and
    their clearance bounds (B, H - k), meaningful on the OUT_OF_REACH rows; None without a track)."""
    cfg = sc.env
    # the env checks the goal after each step, never at the start: a start inside the ball still flies
    at_goal = inside_goal(box, np.asarray(cfg.goal, dtype=np.float64), cfg.goal_radius) if k >= 1 else np.zeros(len(box.lo), bool)
    how = np.where(at_goal, GOAL, 0)
    if track is None or k >= sc.horizon:
        return how, None, None
    ok, wide, clear = clear_after(box, k, track, sc.radius, cfg.max_speed, cfg.dt, sc.horizon)
    how = np.where((how == 0) & ok, OUT_OF_REACH, how)
    return how, wide, clear


class Ends:
    """The rows whose exposure has ended (certify.reach.encounter), and what their boxes and
    clearance bounds are after it."""

    def __init__(self, sc, B: int) -> None:
        self.sc, self.H = sc, sc.horizon
        self.ended, self.how = np.full(B, -1), np.zeros(B, dtype=int)
        self.later: dict[int, tuple[Interval, np.ndarray]] = {}  # row -> widened boxes and bounds
        self.track = obstacle_track(sc)

    def check(self, box: Interval, rows: np.ndarray, k: int) -> None:
        """Mark the rows (mask) of box (B, 3), the boxes at step k, whose exposure ends there."""
        rows = np.flatnonzero(rows)
        if rows.size == 0 or k >= self.H:
            return
        how, wide, clear = ends(self.sc, self.track, box[rows], k)
        for i in np.flatnonzero(how):
            b = rows[i]
            self.ended[b], self.how[b] = k, how[i]
            if how[i] == OUT_OF_REACH:
                self.later[b] = (Interval(wide.lo[i], wide.hi[i]), clear[i])

    def fill(self, out_pos: list[Interval], out_clear: list[np.ndarray]) -> None:
        for b in np.flatnonzero(self.ended >= 0):
            k = self.ended[b]
            for j in range(k + 1, self.H + 1):
                if self.how[b] == GOAL:
                    out_pos[j].lo[b], out_pos[j].hi[b], out_clear[j][b] = np.nan, np.nan, np.inf
                else:
                    wide, clear = self.later[b]
                    out_pos[j].lo[b], out_pos[j].hi[b] = wide.lo[j - k - 1], wide.hi[j - k - 1]
                    out_clear[j][b] = clear[j - k - 1]
