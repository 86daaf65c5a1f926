"""The closed-loop step of the env in torch (float64, differentiable): perceived position = true +
bias; observation; actor (in float32, as the env's policy runs it); action -> IFDS parameters;
the flow field on the perceived position (the faithful mode); kinematic limits; next true
position. Line for line the math of envs.flow_field.flow_velocity and limit_step for one
spherical obstacle (or none), and for several (flow_velocity_several), so that the counterexample search can follow gradients through it;
tests hold it equal to the env to 1e-9.

Shapes: B rows; positions (B, 3).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from agents.networks import batch_invariant
from envs.flow_field import EXP_CLAMP_RHO, EXP_MAX_FACTOR, EXP_MIN_FACTOR, G_FLOOR, LOG_GAMMA_FLOOR, TINY_X


def _dot(a, b):
    return (a * b).sum(-1)


def flow_velocity(pos, goal, centre, vel, rho0, sigma0, theta, radius: float | None, cfg) -> torch.Tensor:
    """envs.flow_field.flow_velocity for N = 1 sphere of `radius` at `centre` (3,) moving at
    `vel` (3,), or no obstacle (radius None). pos (B, 3); rho0, sigma0, theta (B,)."""
    g = pos - goal
    d_goal = torch.sqrt(_dot(g, g))
    k = -cfg.attraction / torch.clamp(d_goal, min=TINY_X)
    r = k[:, None] * g
    if radius is None:
        vbar = r
    else:
        delta = pos - centre
        scaled = delta / radius
        gamma = _dot(scaled, scaled)
        t = 2.0 * scaled / radius
        clearance = torch.sqrt(_dot(delta, delta)) - radius
        f_obs = torch.exp(-gamma / cfg.upsilon)
        o = f_obs[:, None] * vel
        r = r - o
        horiz = torch.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2)
        inv_t = 1.0 / torch.clamp(torch.sqrt(horiz**2 + t[:, 2] ** 2), min=TINY_X)
        n = t * inv_t[:, None]
        inv_h = 1.0 / torch.clamp(horiz, min=TINY_X)
        cx, cy = t[:, 0] * inv_h, t[:, 1] * inv_h
        c_t, s_t = torch.cos(theta), torch.sin(theta)
        s_tz = s_t * n[:, 2]
        h = torch.stack([c_t * cy + s_tz * cx, s_tz * cy - c_t * cx, -s_t * horiz * inv_t], dim=-1)
        x = torch.clamp(d_goal, min=cfg.planner_goal_floor) * clearance  # EnvConfig.planner_goal_floor
        x = torch.where(x.abs() < TINY_X, torch.full_like(x, TINY_X), x)
        inv_x = 1.0 / x
        log_gamma = torch.clamp(torch.log(torch.clamp(gamma, min=1e-300)), min=LOG_GAMMA_FLOOR)

        def inverse_power(log_coef):
            inv_rho = torch.exp(torch.clamp(inv_x - 1.0 - log_coef, -EXP_CLAMP_RHO, EXP_CLAMP_RHO))
            return torch.exp(torch.clamp(-log_gamma * inv_rho, EXP_MIN_FACTOR, EXP_MAX_FACTOR))

        f_rho, f_sigma = inverse_power(torch.log(rho0)), inverse_power(torch.log(sigma0))
        tv = _dot(n, r)
        vbar = r + (tv * f_sigma)[:, None] * h - (tv * f_rho)[:, None] * n + o
    speed = torch.sqrt(_dot(vbar, vbar))
    scale = torch.where(speed > cfg.max_speed, cfg.max_speed / torch.clamp(speed, min=TINY_X), torch.ones_like(speed))
    return vbar * scale[:, None]


def limit_step(step, prev, has_prev: bool, cfg) -> torch.Tensor:
    """envs.flow_field.limit_step (has_prev the same for every row: the step index is shared)."""
    length = torch.sqrt(_dot(step, step))
    horiz = torch.sqrt(step[:, 0] ** 2 + step[:, 1] ** 2)
    climb = torch.atan2(step[:, 2], horiz)
    heading = torch.atan2(step[:, 1], step[:, 0])
    if cfg.rate_limits and has_prev:
        p_horiz = torch.sqrt(prev[:, 0] ** 2 + prev[:, 1] ** 2)
        p_len = torch.sqrt(p_horiz**2 + prev[:, 2] ** 2)
        active = p_len > 0
        p_climb = torch.atan2(prev[:, 2], p_horiz)
        m = cfg.max_climb_change_per_step
        climb = torch.where(active, torch.minimum(torch.maximum(climb, p_climb - m), p_climb + m), climb)
        turn_ok = active & (p_horiz > 0)
        p_heading = torch.atan2(prev[:, 1], prev[:, 0])
        turn = torch.remainder(heading - p_heading + math.pi, 2.0 * math.pi) - math.pi
        limited = p_heading + torch.clamp(turn, -cfg.max_turn_per_step, cfg.max_turn_per_step)
        heading = torch.where(turn_ok, torch.where(horiz > 0, limited, p_heading), heading)
    climb = torch.clamp(climb, cfg.climb_angle_min, cfg.climb_angle_max)
    cos_c = torch.cos(climb)
    out = torch.stack([cos_c * torch.cos(heading), cos_c * torch.sin(heading), torch.sin(climb)], dim=-1)
    return out * length[:, None]


def observation(perceived, goal, centre, vel) -> torch.Tensor:
    """The env's observation for one obstacle (nearest_k 1): goal - P̃, centre - P̃, velocity."""
    B = perceived.shape[0]
    return torch.cat([goal - perceived, centre - perceived, vel.expand(B, 3)], dim=-1)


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


def flow_velocity_several(pos, goal, centres, vels, rho0, sigma0, theta, radius: float, cfg) -> torch.Tensor:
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
    x = torch.clamp(d_goal, min=cfg.planner_goal_floor)[:, None] * clearance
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


def observation_several(perceived, goal, centres, vels, radius: float, k: int) -> torch.Tensor:
    """The env's observation: goal - P̃, then the k nearest obstacles by perceived clearance
    (centre - P̃, velocity), nearest first (a stable sort, as the env's)."""
    rel = centres - perceived[:, None, :]
    clear = torch.sqrt(_dot(rel, rel)) - radius
    order = torch.argsort(clear.detach(), dim=1, stable=True)[:, :k]
    idx = order[..., None].expand(-1, -1, 3)
    near = torch.cat([torch.gather(rel, 1, idx), torch.gather(vels, 1, idx)], dim=-1)  # (B, k, 6)
    return torch.cat([goal - perceived, near.reshape(perceived.shape[0], 6 * k)], dim=-1)


def closed_loop_step(pos, prev, has_prev: bool, bias, actor, scenario, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(next true position, this step's displacement) from the true position at step k under the
    bias b_k (both (B, 3), float64). The obstacles move on their trajectories (known exactly);
    among several, the actor sees the nearest by perceived clearance and the field has them all
    (flow_velocity_several, observation_several)."""
    cfg = scenario.env
    dev = dict(dtype=torch.float64)
    goal = torch.as_tensor(np.asarray(cfg.goal), **dev)
    cs, vs = (torch.as_tensor(a, **dev) for a in scenario.obstacles(k))
    perceived = pos + bias
    several = len(scenario.patterns) > 1
    if several:
        B = pos.shape[0]
        cb, vb = cs.expand(B, -1, 3), vs.expand(B, -1, 3)
        obs = observation_several(perceived, goal, cb, vb, scenario.radius, 1)
    else:
        obs = observation(perceived, goal, cs[0], vs[0])
    a = batch_invariant(actor, obs.float()).double()  # float32, as NumpyPolicy runs it
    params = cfg.action_low + (torch.clamp(a, -1.0, 1.0) + 1.0) * 0.5 * (cfg.action_high - cfg.action_low)
    if several:
        vel = flow_velocity_several(perceived, goal, cb, vb, params[:, 0], params[:, 1], params[:, 2],
                                    scenario.field_radius, cfg)  # fmt: skip
    else:
        radius = None if scenario.pattern is None else scenario.field_radius
        vel = flow_velocity(perceived, goal, cs[0], vs[0], params[:, 0], params[:, 1], params[:, 2], radius, cfg)
    step = limit_step(vel * cfg.dt, prev, has_prev, cfg)
    return pos + step, step


def clearance(pos, scenario, k: int) -> torch.Tensor:
    """True clearance to the nearest obstacle at step k (spheres: distance - radius), (B,)."""
    cs, _ = scenario.obstacles(k)
    d = pos[:, None, :] - torch.as_tensor(cs, dtype=torch.float64)
    return (torch.sqrt(_dot(d, d)) - scenario.radius).min(dim=1).values
