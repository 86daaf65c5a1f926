"""The batched step compiled with numba: flow field, kinematic limits, traffic, clearance, reward
and observation, one loop over rows (no per-call numpy overhead on 256-row arrays).

The same math as envs/flow_field.py, envs/traffic.py and envs/reward.py, written per row in the
numpy path's order of operations (log-space IFDS factors with the same clamps, logaddexp as numpy
computes it); the numpy path stays the reference and tests hold the two equal to 1e-9 on random
states and along trajectories. Compiled on first use (a few seconds, cached on disk).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .flow_field import EXP_CLAMP_RHO, EXP_MAX_FACTOR, EXP_MIN_FACTOR, G_FLOOR, LOG_GAMMA_FLOOR, TINY_X

_LOG2 = math.log(2.0)


@njit(cache=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@njit(cache=True)
def _logaddexp(a, b):
    if a == b:
        return a + _LOG2
    d = a - b
    if d > 0:
        return a + math.log1p(math.exp(-d))
    return b + math.log1p(math.exp(d))


@njit(cache=True)
def _surface(dx, dy, dz, axes, p, out, i):
    """Γ, ∇Γ (3) and the radial clearance of one offset into out[i, 0:5]."""
    ax, ay, az = axes[0], axes[1], axes[2]
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if p == 1.0:
        sx, sy, sz = dx / ax, dy / ay, dz / az
        out[i, 0] = sx * sx + sy * sy + sz * sz
        out[i, 1], out[i, 2], out[i, 3] = 2.0 * sx / ax, 2.0 * sy / ay, 2.0 * sz / az
        if ax == ay and ay == az:
            out[i, 4] = dist - ax
            return
    else:
        q = 2.0 * p
        rx, ry, rz = abs(dx) / ax, abs(dy) / ay, abs(dz) / az
        out[i, 0] = rx**q + ry**q + rz**q
        out[i, 1] = q * np.sign(dx) * rx ** (q - 1.0) / ax
        out[i, 2] = q * np.sign(dy) * ry ** (q - 1.0) / ay
        out[i, 3] = q * np.sign(dz) * rz ** (q - 1.0) / az
    q = 2.0 * p
    if dist > 0:
        safe = max(dist, TINY_X)
        gdir = (abs(dx) / (safe * ax)) ** q + (abs(dy) / (safe * ay)) ** q + (abs(dz) / (safe * az)) ** q
    else:
        gdir = max(1.0 / ax, max(1.0 / ay, 1.0 / az)) ** q
    out[i, 4] = dist - gdir ** (-1.0 / q)


@njit(cache=True)
def _inverse_power(log_gamma, log_coef, inv_x):
    inv_rho = math.exp(_clip(inv_x - 1.0 - log_coef, -EXP_CLAMP_RHO, EXP_CLAMP_RHO))
    return math.exp(_clip(-log_gamma * inv_rho, EXP_MIN_FACTOR, EXP_MAX_FACTOR))


@njit(cache=True)
def _flow(px, py, pz, goal, cen, vel, b, rho0, sigma0, theta, axes, p, attraction, upsilon, max_speed, goal_floor, surf,
          w, out):  # fmt: skip
    """IFDS velocity of row b (eq. 2, A.2-A.9) into out[0:3]; cen, vel (B, N, 3). Rows are
    indexed, not sliced: a view per row and argument costs more than the row's arithmetic."""
    n_obs = cen.shape[1]
    gx, gy, gz = px - goal[0], py - goal[1], pz - goal[2]
    d_goal = math.sqrt(gx * gx + gy * gy + gz * gz)
    k = -attraction / max(d_goal, TINY_X)
    for n in range(n_obs):
        _surface(px - cen[b, n, 0], py - cen[b, n, 1], pz - cen[b, n, 2], axes, p, surf, n)
    if n_obs == 1:
        w[0] = 1.0
    else:
        for n in range(n_obs):
            w[n] = math.log(max(surf[n, 0] - 1.0, G_FLOOR))  # log(Γ - 1), kept in w for now
        lw = np.empty(n_obs)
        for n in range(n_obs):
            acc = 0.0
            for i in range(n_obs):
                acc += w[i] - _logaddexp(w[i], w[n])
            lw[n] = acc + _LOG2
        top = lw.max()
        tot = 0.0
        for n in range(n_obs):
            lw[n] = math.exp(lw[n] - top)
            tot += lw[n]
        for n in range(n_obs):
            w[n] = lw[n] / tot
    ox = oy = oz = 0.0
    for n in range(n_obs):
        f = w[n] * math.exp(-surf[n, 0] / upsilon)
        ox += f * vel[b, n, 0]
        oy += f * vel[b, n, 1]
        oz += f * vel[b, n, 2]
    rx, ry, rz = k * gx - ox, k * gy - oy, k * gz - oz
    c_t, s_t = math.cos(theta), math.sin(theta)
    log_r, log_s = math.log(rho0), math.log(sigma0)
    sx = sy = sz = 0.0
    for n in range(n_obs):
        tx, ty, tz = surf[n, 1], surf[n, 2], surf[n, 3]
        horiz2 = tx * tx + ty * ty
        horiz = math.sqrt(horiz2)
        inv_t = 1.0 / max(math.sqrt(horiz2 + tz * tz), TINY_X)
        nx, ny, nz = tx * inv_t, ty * inv_t, tz * inv_t
        inv_h = 1.0 / max(horiz, TINY_X)
        cx, cy = tx * inv_h, ty * inv_h
        s_tz = s_t * nz
        hx, hy, hz = c_t * cy + s_tz * cx, s_tz * cy - c_t * cx, -s_t * horiz * inv_t
        x = max(d_goal, goal_floor) * surf[n, 4]
        if abs(x) < TINY_X:
            x = TINY_X
        inv_x = 1.0 / x
        log_g = max(math.log(max(surf[n, 0], 1e-300)), LOG_GAMMA_FLOOR)
        f_rho = _inverse_power(log_g, log_r, inv_x)
        f_sigma = _inverse_power(log_g, log_s, inv_x)
        tv = w[n] * (nx * rx + ny * ry + nz * rz)
        a_s, a_r = tv * f_sigma, tv * f_rho
        sx += a_s * hx - a_r * nx
        sy += a_s * hy - a_r * ny
        sz += a_s * hz - a_r * nz
    vx, vy, vz = rx + sx + ox, ry + sy + oy, rz + sz + oz
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    scale = max_speed / max(speed, TINY_X) if speed > max_speed else 1.0
    out[0], out[1], out[2] = vx * scale, vy * scale, vz * scale


@njit(cache=True)
def _limit(sx, sy, sz, prev, b, has_prev, climb_min, climb_max, rate_limits, max_turn, max_climb, out):
    length = math.sqrt(sx * sx + sy * sy + sz * sz)
    horiz = math.sqrt(sx * sx + sy * sy)
    climb = math.atan2(sz, horiz)
    heading = math.atan2(sy, sx)
    if rate_limits:
        p_horiz = math.sqrt(prev[b, 0] ** 2 + prev[b, 1] ** 2)
        p_len = math.sqrt(p_horiz**2 + prev[b, 2] ** 2)
        active = has_prev and p_len > 0
        if active:
            p_climb = math.atan2(prev[b, 2], p_horiz)
            climb = min(max(climb, p_climb - max_climb), p_climb + max_climb)
        if active and p_horiz > 0:
            p_heading = math.atan2(prev[b, 1], prev[b, 0])
            turn = (heading - p_heading + math.pi) % (2.0 * math.pi) - math.pi  # Python % = np.remainder
            limited = p_heading + _clip(turn, -max_turn, max_turn)
            heading = limited if horiz > 0 else p_heading
    climb = _clip(climb, climb_min, climb_max)
    cos_c = math.cos(climb)
    out[0], out[1], out[2] = cos_c * math.cos(heading) * length, cos_c * math.sin(heading) * length, math.sin(climb) * length


@njit(cache=True)
def _obstacles(ref, lin, amp, freq, phase, t_rev, b, t, cen, vel):
    for n in range(ref.shape[1]):
        forward = t < t_rev[b, n]
        tau = t if forward else 2.0 * t_rev[b, n] - t
        for j in range(3):
            arg = freq[b, n, j] * tau + phase[b, n, j]
            cen[b, n, j] = ref[b, n, j] + lin[b, n, j] * tau + amp[b, n, j] * math.sin(arg)
            v = lin[b, n, j] + amp[b, n, j] * freq[b, n, j] * math.cos(arg)
            vel[b, n, j] = v if forward else -v


@njit(cache=True)
def step_rows(pos, prev_step, has_prev, steps, bias, centres, vels, ref, lin, amp, freq, phase, t_rev, actions,
              goal, axes, field_axes, fp, spoof_planner, rate_limits, clearance, reward, d_goal_out):  # fmt: skip
    """One step of every row, in place: pos, prev_step, has_prev, steps, centres, vels,
    clearance (B, N, true, after the step), reward (B,), d_goal_out (B,). axes: the obstacles'
    semi-axes; field_axes: those the flow field avoids (EnvConfig.planner_axes).
    fp: (p, attraction, upsilon, max_speed, dt, climb_min, climb_max, max_turn, max_climb,
    action_low, action_high, threat_band, threat_offset, goal_bonus, goal_radius, d0, l1, l2, l3)."""
    p, attraction, upsilon, max_speed, dt = fp[0], fp[1], fp[2], fp[3], fp[4]
    climb_min, climb_max, max_turn, max_climb = fp[5], fp[6], fp[7], fp[8]
    a_lo, a_hi, band, c2, c1, r_goal, d0, l1, l2, l3 = fp[9], fp[10], fp[11], fp[12], fp[13], fp[14], fp[15], \
        fp[16], fp[17], fp[18]  # fmt: skip
    goal_floor = fp[19]
    B, N = centres.shape[0], centres.shape[1]
    surf = np.empty((N, 5))
    w = np.empty(N)
    v = np.empty(3)
    st = np.empty(3)
    prm = np.empty(3)
    for b in range(B):
        for j in range(3):
            prm[j] = a_lo + (_clip(actions[b, j], -1.0, 1.0) + 1.0) * 0.5 * (a_hi - a_lo)
        fx, fy, fz = pos[b, 0], pos[b, 1], pos[b, 2]
        if spoof_planner:
            fx, fy, fz = fx + bias[b, 0], fy + bias[b, 1], fz + bias[b, 2]
        _flow(fx, fy, fz, goal, centres, vels, b, prm[0], prm[1], prm[2], field_axes, p, attraction, upsilon, max_speed,
              goal_floor, surf, w, v)  # fmt: skip
        _limit(v[0] * dt, v[1] * dt, v[2] * dt, prev_step, b, has_prev[b], climb_min, climb_max, rate_limits,
               max_turn, max_climb, st)  # fmt: skip
        for j in range(3):
            pos[b, j] = pos[b, j] + st[j]
            prev_step[b, j] = st[j]
        has_prev[b] = True
        steps[b] += 1
        _obstacles(ref, lin, amp, freq, phase, t_rev, b, steps[b] * dt, centres, vels)
        best = 0
        for n in range(N):
            _surface(pos[b, 0] - centres[b, n, 0], pos[b, 1] - centres[b, n, 1], pos[b, 2] - centres[b, n, 2], axes,
                     p, surf, n)  # fmt: skip
            clearance[b, n] = surf[n, 4]
            if surf[n, 4] < surf[best, 4]:
                best = n
        dx, dy, dz = pos[b, 0] - centres[b, best, 0], pos[b, 1] - centres[b, best, 1], pos[b, 2] - centres[b, best, 2]
        d_obs = math.sqrt(dx * dx + dy * dy + dz * dz)
        radius = d_obs - surf[best, 4]
        gx, gy, gz = pos[b, 0] - goal[0], pos[b, 1] - goal[1], pos[b, 2] - goal[2]
        d_goal = math.sqrt(gx * gx + gy * gy + gz * gz)
        d_goal_out[b] = d_goal
        if d_obs <= radius:
            reward[b] = l1 * ((d_obs - radius) / radius - 1.0)
        else:
            outer = radius + band
            r3 = (d_obs - outer) / outer - c2 if d_obs < outer else 0.0
            r2 = -d_goal / d0 + (c1 if d_goal <= r_goal else 0.0)
            reward[b] = l2 * r2 + l3 * r3


def float_params(cfg) -> np.ndarray:
    l1, l2, l3 = cfg.reward_weights
    return np.array([cfg.obstacle_exponent, cfg.attraction, cfg.upsilon, cfg.max_speed, cfg.dt, cfg.climb_angle_min,
                     cfg.climb_angle_max, cfg.max_turn_per_step, cfg.max_climb_change_per_step, cfg.action_low,
                     cfg.action_high, cfg.threat_band, cfg.threat_offset, cfg.goal_bonus, cfg.goal_radius,
                     cfg.start_goal_distance, l1, l2, l3, cfg.planner_goal_floor], dtype=np.float64)  # fmt: skip


@njit(cache=True)
def observe_rows(pos, bias, centres, vels, true_c, goal, axes, p, k, has_bias, obs, perc_c, clear_true, clear_perc):
    """Observations (B, 3 + 6k) and perceived clearances, in place: the nearest k obstacles by
    perceived clearance, ties to the lower index (numpy's stable argsort)."""
    B, N = centres.shape[0], centres.shape[1]
    surf = np.empty((1, 5))
    used = np.zeros(N, dtype=np.bool_)
    for b in range(B):
        px, py, pz = pos[b, 0] + bias[b, 0], pos[b, 1] + bias[b, 1], pos[b, 2] + bias[b, 2]
        obs[b, 0], obs[b, 1], obs[b, 2] = goal[0] - px, goal[1] - py, goal[2] - pz
        low = true_c[b, 0]
        for n in range(N):
            if has_bias:
                _surface(px - centres[b, n, 0], py - centres[b, n, 1], pz - centres[b, n, 2], axes, p, surf, 0)
                perc_c[b, n] = surf[0, 4]
            else:
                perc_c[b, n] = true_c[b, n]
            low = min(low, true_c[b, n])
            used[n] = False
        clear_true[b] = low
        for r in range(k):
            j = -1
            for n in range(N):
                if not used[n] and (j < 0 or perc_c[b, n] < perc_c[b, j]):
                    j = n
            used[j] = True
            if r == 0:
                clear_perc[b] = perc_c[b, j]
            o = 3 + 6 * r
            obs[b, o], obs[b, o + 1], obs[b, o + 2] = centres[b, j, 0] - px, centres[b, j, 1] - py, centres[b, j, 2] - pz
            obs[b, o + 3], obs[b, o + 4], obs[b, o + 5] = vels[b, j, 0], vels[b, j, 1], vels[b, j, 2]


@njit(cache=True)
def reset_rows(idx, patterns, REF, LIN, AMP, FREQ, PHASE, T_REV, ref, lin, amp, freq, phase, t_rev, pos, centres,
               vels, true_c, axes, p, has_clearance):  # fmt: skip
    """The restarted rows' pattern constants, obstacles at t = 0 and true clearances, in place."""
    surf = np.empty((1, 5))
    for b in idx:
        for n in range(patterns.shape[1]):
            q = patterns[b, n]
            t_rev[b, n] = T_REV[q]
            for j in range(3):
                ref[b, n, j], lin[b, n, j], amp[b, n, j] = REF[q, j], LIN[q, j], AMP[q, j]
                freq[b, n, j], phase[b, n, j] = FREQ[q, j], PHASE[q, j]
        _obstacles(ref, lin, amp, freq, phase, t_rev, b, 0.0, centres, vels)
        if has_clearance:
            for n in range(patterns.shape[1]):
                _surface(pos[b, 0] - centres[b, n, 0], pos[b, 1] - centres[b, n, 1], pos[b, 2] - centres[b, n, 2],
                         axes, p, surf, 0)  # fmt: skip
                true_c[b, n] = surf[0, 4]
