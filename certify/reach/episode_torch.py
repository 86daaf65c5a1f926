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

from envs import EnvConfig
from envs.flow_field import EXP_CLAMP_RHO, EXP_MAX_FACTOR, EXP_MIN_FACTOR, G_FLOOR, LOG_GAMMA_FLOOR, TINY_X
from envs.traffic import obstacle_states, pattern_table

from .step_torch import limit_step


def _dot(a, b):
    return (a * b).sum(-1)


def disturbance_weights(gamma: torch.Tensor) -> torch.Tensor:
    """envs.flow_field.disturbance_weights: (B, N) Γ -> normalised weights (B, N)."""
    if gamma.shape[-1] == 1:
        return torch.ones_like(gamma)
    logg = torch.log(torch.clamp(gamma - 1.0, min=G_FLOOR))
    pair = logg[..., :, None] - torch.logaddexp(logg[..., :, None], logg[..., None, :])
    lw = pair.sum(dim=-2) + np.log(2.0)
    lw = lw - lw.max(dim=-1, keepdim=True).values
    w = torch.exp(lw)
    return w / w.sum(dim=-1, keepdim=True)


def flow_velocity(pos, goal, centres, vels, rho0, sigma0, theta, radius: float, cfg: EnvConfig) -> torch.Tensor:
    """envs.flow_field.flow_velocity for N spheres of `radius`: pos (B, 3), centres and vels
    (B, N, 3), rho0/sigma0/theta (B,). Returns (B, 3)."""
    g = pos - goal
    d_goal = torch.sqrt(_dot(g, g))
    k = -cfg.attraction / torch.clamp(d_goal, min=TINY_X)
    delta = pos[:, None, :] - centres
    scaled = delta / radius
    gamma = _dot(scaled, scaled)
    t = 2.0 * scaled / radius
    clearance = torch.sqrt(_dot(delta, delta)) - radius
    w = disturbance_weights(gamma)
    f_obs = w * torch.exp(-gamma / cfg.upsilon)
    o = (f_obs[..., None] * vels).sum(dim=1)
    r = k[:, None] * g - o  # v - v_obs, (B, 3)
    horiz = torch.sqrt(t[..., 0] ** 2 + t[..., 1] ** 2)
    inv_t = 1.0 / torch.clamp(torch.sqrt(horiz**2 + t[..., 2] ** 2), min=TINY_X)
    n = t * inv_t[..., None]
    inv_h = 1.0 / torch.clamp(horiz, min=TINY_X)
    cx, cy = t[..., 0] * inv_h, t[..., 1] * inv_h
    c_t, s_t = torch.cos(theta)[:, None], torch.sin(theta)[:, None]
    s_tz = s_t * n[..., 2]
    h = torch.stack([c_t * cy + s_tz * cx, s_tz * cy - c_t * cx, -s_t * horiz * inv_t], dim=-1)
    x = d_goal[:, None] * clearance
    x = torch.where(x.abs() < TINY_X, torch.full_like(x, TINY_X), x)
    inv_x = 1.0 / x
    log_gamma = torch.clamp(torch.log(torch.clamp(gamma, min=1e-300)), min=LOG_GAMMA_FLOOR)

    def inverse_power(log_coef):
        inv_rho = torch.exp(torch.clamp(inv_x - 1.0 - log_coef[:, None], -EXP_CLAMP_RHO, EXP_CLAMP_RHO))
        return torch.exp(torch.clamp(-log_gamma * inv_rho, EXP_MIN_FACTOR, EXP_MAX_FACTOR))

    f_rho, f_sigma = inverse_power(torch.log(rho0)), inverse_power(torch.log(sigma0))
    tv = w * _dot(n, r[:, None, :])
    vbar = r + ((tv * f_sigma)[..., None] * h - (tv * f_rho)[..., None] * n).sum(dim=1) + o
    speed = torch.sqrt(_dot(vbar, vbar))
    scale = torch.where(speed > cfg.max_speed, cfg.max_speed / torch.clamp(speed, min=TINY_X), torch.ones_like(speed))
    return vbar * scale[:, None]


def observation(perceived, goal, centres, vels, radius: float, k: int) -> torch.Tensor:
    """The env's observation: goal - P̃, then the k nearest obstacles by perceived clearance
    (centre - P̃, velocity), nearest first (a stable sort, as the env's)."""
    rel = centres - perceived[:, None, :]
    clear = torch.sqrt(_dot(rel, rel)) - radius
    order = torch.argsort(clear.detach(), dim=1, stable=True)[:, :k]
    idx = order[..., None].expand(-1, -1, 3)
    near = torch.cat([torch.gather(rel, 1, idx), torch.gather(vels, 1, idx)], dim=-1)  # (B, k, 6)
    return torch.cat([goal - perceived, near.reshape(perceived.shape[0], 6 * k)], dim=-1)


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
        a = actor(obs.float()).double()  # float32, as NumpyPolicy runs it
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
