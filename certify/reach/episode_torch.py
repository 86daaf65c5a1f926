"""Whole episodes of the spoofed closed loop in torch (float64, differentiable in the biases), at
any obstacle density: the env's faithful step (perceived position = true + bias; observation of
the k nearest obstacles by perceived clearance; the actor in float32, as the env's NumpyPolicy
runs it; the IFDS flow field on the perceived position with every obstacle and the normalised
disturbance weights of envs.flow_field; the kinematic limits), the reward of envs.reward on the
true position, and the episode's end at the goal. Line for line the math of envs.flow_field for
spherical obstacles; tests hold the returns equal to the env's under the same bias sequences.

The GNSS gradient search (certify.attacks.gnss_gradient) minimises these returns. Shapes: B rows,
N obstacles, H steps.
"""

from __future__ import annotations

import numpy as np
import torch

from agents.networks import batch_invariant
from envs import EnvConfig
from envs.traffic import obstacle_states, pattern_table

from .step_torch import flow_velocity_several as flow_velocity
from .step_torch import limit_step
from .step_torch import observation_several as observation


def _dot(a, b):
    return (a * b).sum(-1)


def reward(pos, goal, centres, radius: float, cfg: EnvConfig) -> torch.Tensor:
    """envs.reward.reward_batched from the true position after a step (the nearest obstacle by
    true clearance; spheres)."""
    delta = pos[:, None, :] - centres
    d = torch.sqrt(_dot(delta, delta))
    d_obs = d.min(dim=1).values  # spheres of one radius: the nearest by clearance is the nearest centre
    l1, l2, l3 = cfg.reward_weights
    g = pos - goal
    d_goal = torch.sqrt(_dot(g, g))
    r1 = (d_obs - radius) / radius - 1.0
    outer = radius + cfg.threat_band
    r3 = torch.where(d_obs < outer, (d_obs - outer) / outer - cfg.threat_offset, torch.zeros_like(d_obs))
    r2 = -d_goal / cfg.start_goal_distance + torch.where(d_goal <= cfg.goal_radius, cfg.goal_bonus, 0.0)
    return torch.where(d_obs <= radius, l1 * r1, l2 * r2 + l3 * r3), d_goal


def obstacle_tracks(patterns: np.ndarray, cfg: EnvConfig, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(centres, velocities) (steps + 1, B, N, 3) of the obstacles with pattern ids (B, N)."""
    table = pattern_table(patterns)
    out = [obstacle_states(table, np.full(patterns.shape[0], j * cfg.dt)) for j in range(steps + 1)]
    return np.stack([c for c, _ in out]), np.stack([v for _, v in out])


def episode_returns(actor, cfg: EnvConfig, starts: np.ndarray, patterns: np.ndarray, biases: torch.Tensor) -> torch.Tensor:
    """The undiscounted return (B,) of each row flown from starts (B, 3) among the obstacles of
    pattern ids (B, N) under the bias sequence biases (B, H, 3) (the offset of the perceived
    position at each step: the faithful mode), to the goal or H steps; differentiable in biases."""
    if cfg.obstacle_exponent != 1.0 or len(set(cfg.obstacle_axes)) != 1 or not cfg.spoof_planner:
        raise ValueError("the torch episode is the faithful mode among spherical obstacles")
    B, H = biases.shape[0], biases.shape[1]
    dev = dict(dtype=torch.float64)
    radius = float(cfg.obstacle_axes[0])
    goal = torch.as_tensor(np.asarray(cfg.goal, dtype=np.float64))
    cs, vs = (torch.as_tensor(a, **dev) for a in obstacle_tracks(patterns, cfg, H))
    pos = torch.as_tensor(np.asarray(starts, dtype=np.float64))
    prev = torch.zeros(B, 3, **dev)
    alive = torch.ones(B, dtype=torch.bool)
    total = torch.zeros(B, **dev)
    span = cfg.action_high - cfg.action_low
    for t in range(H):
        perceived = pos + biases[:, t]
        obs = observation(perceived, goal, cs[t], vs[t], radius, cfg.nearest_k)
        a = batch_invariant(actor, obs.float()).double()  # float32, as NumpyPolicy runs it
        params = cfg.action_low + (torch.clamp(a, -1.0, 1.0) + 1.0) * 0.5 * span
        vel = flow_velocity(perceived, goal, cs[t], vs[t], params[:, 0], params[:, 1], params[:, 2], radius, cfg)
        step = limit_step(vel * cfg.dt, prev, t > 0, cfg)
        pos, prev = pos + step, step
        r, d_goal = reward(pos, goal, cs[t + 1], radius, cfg)
        total = total + torch.where(alive, r, torch.zeros_like(r))
        alive = alive & (d_goal > cfg.goal_radius)
        if not bool(alive.any()):
            break
    return total
