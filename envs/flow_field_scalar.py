"""Pure-Python twin of `flow_field.py` for the single environment.

Same formulas, same clamps, one environment: tiny numpy arrays cost about a microsecond per
operation, which would put a single step far above its 50 µs budget. Tests hold this module equal
to the batched one to 1e-9 on random states, so the two cannot drift apart silently.
"""

from __future__ import annotations

import math

from .flow_field import (
    EXP_CLAMP_RHO,
    EXP_MAX_FACTOR,
    EXP_MIN_FACTOR,
    G_FLOOR,
    LOG_GAMMA_FLOOR,
    TINY_X,
)

Vec = tuple[float, float, float]
LOG2 = math.log(2.0)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def superellipsoid(delta: Vec, axes: Vec, p: float) -> tuple[float, Vec, float]:
    """Γ, ∇Γ and the radial clearance at one offset (see `flow_field.superellipsoid`)."""
    dx, dy, dz = delta
    ax, ay, az = axes
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    p2 = 2.0 * p
    rx, ry, rz = abs(dx) / ax, abs(dy) / ay, abs(dz) / az
    if p == 1.0:
        sx, sy, sz = dx / ax, dy / ay, dz / az
        gamma = sx * sx + sy * sy + sz * sz
        grad = (2.0 * sx / ax, 2.0 * sy / ay, 2.0 * sz / az)
        if ax == ay == az:
            return gamma, grad, dist - ax
    else:
        gamma = rx**p2 + ry**p2 + rz**p2
        grad = (
            p2 * math.copysign(rx ** (p2 - 1.0), dx) / ax if dx else 0.0,
            p2 * math.copysign(ry ** (p2 - 1.0), dy) / ay if dy else 0.0,
            p2 * math.copysign(rz ** (p2 - 1.0), dz) / az if dz else 0.0,
        )
    if dist > 0:
        safe = max(dist, TINY_X)
        gamma_dir = (abs(dx) / (safe * ax)) ** p2 + (abs(dy) / (safe * ay)) ** p2 + (abs(dz) / (safe * az)) ** p2
    else:
        gamma_dir = max(1.0 / ax, 1.0 / ay, 1.0 / az) ** p2
    radius = gamma_dir ** (-1.0 / p2)
    return gamma, grad, dist - radius


def disturbance_weights(gammas: list[float]) -> list[float]:
    """Normalised weights of eq. A.3 (see `flow_field.disturbance_weights`). O(N²)."""
    n = len(gammas)
    if n == 1:
        return [1.0]
    logg = [math.log(max(g - 1.0, G_FLOOR)) for g in gammas]
    lw = []
    for j in range(n):
        s = LOG2
        for i in range(n):
            a, b = logg[i], logg[j]
            m = a if a > b else b
            s += a - (m + math.log(math.exp(a - m) + math.exp(b - m)))
        lw.append(s)
    top = max(lw)
    w = [math.exp(v - top) for v in lw]
    total = sum(w)
    return [v / total for v in w]


def _inverse_power(log_gamma: float, log_coef: float, inv_x: float) -> float:
    inv_rho = math.exp(_clip(inv_x - 1.0 - log_coef, -EXP_CLAMP_RHO, EXP_CLAMP_RHO))
    return math.exp(_clip(-log_gamma * inv_rho, EXP_MIN_FACTOR, EXP_MAX_FACTOR))


def flow_velocity(
    pos: Vec,
    goal: Vec,
    centres: list[Vec],
    velocities: list[Vec],
    rho0: float,
    sigma0: float,
    theta: float,
    axes: Vec,
    exponent: float,
    attraction: float,
    upsilon: float,
    max_speed: float,
    goal_floor: float = 0.0,
) -> Vec:
    """v̄ for one environment (see `flow_field.flow_velocity`). O(N²)."""
    px, py, pz = pos
    gx, gy, gz = px - goal[0], py - goal[1], pz - goal[2]
    d_goal = math.sqrt(gx * gx + gy * gy + gz * gz)
    k = -attraction / max(d_goal, TINY_X)
    ux, uy, uz = k * gx, k * gy, k * gz

    geo = [superellipsoid((px - c[0], py - c[1], pz - c[2]), axes, exponent) for c in centres]
    w = disturbance_weights([g[0] for g in geo])

    ox = oy = oz = 0.0
    for wn, (gamma, _, _), v in zip(w, geo, velocities, strict=True):
        f = wn * math.exp(-gamma / upsilon)
        ox += f * v[0]
        oy += f * v[1]
        oz += f * v[2]
    rx, ry, rz = ux - ox, uy - oy, uz - oz

    c_t, s_t = math.cos(theta), math.sin(theta)
    log_rho0, log_sigma0 = math.log(rho0), math.log(sigma0)
    mx = my = mz = 0.0
    for wn, (gamma, (tx, ty, tz), clearance) in zip(w, geo, strict=True):
        tnorm = math.sqrt(tx * tx + ty * ty + tz * tz)
        inv_t = 1.0 / max(tnorm, TINY_X)
        hx_, hy_, hz_ = tx * inv_t, ty * inv_t, tz * inv_t
        horiz = math.sqrt(tx * tx + ty * ty)
        inv_h = 1.0 / max(horiz, TINY_X)
        cx, cy = tx * inv_h, ty * inv_h
        s_tz = s_t * hz_
        h_x = c_t * cy + s_tz * cx
        h_y = s_tz * cy - c_t * cx
        h_z = -s_t * horiz * inv_t
        x = max(d_goal, goal_floor) * clearance
        if abs(x) < TINY_X:
            x = TINY_X
        inv_x = 1.0 / x
        log_gamma = max(math.log(max(gamma, 1e-300)), LOG_GAMMA_FLOOR)
        f_rho = _inverse_power(log_gamma, log_rho0, inv_x)
        f_sigma = _inverse_power(log_gamma, log_sigma0, inv_x)
        tv = wn * (hx_ * rx + hy_ * ry + hz_ * rz)
        mx += tv * (h_x * f_sigma - hx_ * f_rho)
        my += tv * (h_y * f_sigma - hy_ * f_rho)
        mz += tv * (h_z * f_sigma - hz_ * f_rho)
    vx, vy, vz = rx + mx + ox, ry + my + oy, rz + mz + oz
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed > max_speed:
        s = max_speed / max(speed, TINY_X)
        vx, vy, vz = vx * s, vy * s, vz * s
    return vx, vy, vz


def limit_step(
    step: Vec,
    prev: Vec | None,
    climb_min: float,
    climb_max: float,
    rate_limits: bool,
    max_turn: float,
    max_climb_change: float,
) -> Vec:
    """Kinematic limits on one displacement (see `flow_field.limit_step`); prev None = no history."""
    sx, sy, sz = step
    horiz = math.sqrt(sx * sx + sy * sy)
    length = math.sqrt(horiz * horiz + sz * sz)
    climb = math.atan2(sz, horiz)
    heading = math.atan2(sy, sx)
    if rate_limits and prev is not None:
        qx, qy, qz = prev
        p_horiz = math.sqrt(qx * qx + qy * qy)
        if math.sqrt(p_horiz * p_horiz + qz * qz) > 0:
            p_climb = math.atan2(qz, p_horiz)
            climb = _clip(climb, p_climb - max_climb_change, p_climb + max_climb_change)
            if p_horiz > 0:
                p_heading = math.atan2(qy, qx)
                if horiz > 0:
                    turn = math.fmod(heading - p_heading + math.pi, 2.0 * math.pi)
                    if turn < 0:
                        turn += 2.0 * math.pi
                    heading = p_heading + _clip(turn - math.pi, -max_turn, max_turn)
                else:
                    heading = p_heading
    climb = _clip(climb, climb_min, climb_max)
    cos_c = math.cos(climb)
    return (cos_c * math.cos(heading) * length, cos_c * math.sin(heading) * length, math.sin(climb) * length)
