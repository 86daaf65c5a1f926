"""Interfered fluid dynamic system (IFDS) flow field and kinematic limits, batched in numpy.

Paper eq. 1-3 and Appendix A (eq. A.1-A.9). Shapes: B environments, N obstacles.
The scalar twin in `flow_field_scalar.py` computes the same quantities in pure Python for the
single environment; tests hold the two equal to 1e-9.

Numerics: Γ^(1/ρ) and ρ = ρ0·exp(1 - 1/(d_goal·d_surface)) overflow or underflow near and inside
an obstacle. Both are evaluated in log space with clamped exponents, so no NaN or inf can arise:
    log ρ  = log ρ0 + 1 - 1/x,  x = d_goal·d_surface (|x| floored at 1e-300)
    1/Γ^(1/ρ) = exp(-log Γ · exp(-log ρ)),  both exponents clamped.
Disturbance weights (eq. A.3) are computed in log space and normalised to sum to one, so that
far from every obstacle the modulation matrix is the identity and the flow equals the attractive
field (eq. A.3 as typeset sums to one only for N <= 2).
"""

from __future__ import annotations

import numpy as np

TINY_X = 1e-300  # floor of |d_goal·d_surface|
G_FLOOR = 1e-12  # floor of Γ - 1 in the weights (inside an obstacle Γ - 1 < 0)
LOG_GAMMA_FLOOR = -690.0  # log Γ at the obstacle centre
EXP_CLAMP_RHO = 700.0  # |exponent| of 1/ρ
EXP_MIN_FACTOR, EXP_MAX_FACTOR = -700.0, 50.0  # exponent range of 1/Γ^(1/ρ)


# The batched step is bound by per-call overhead, not arithmetic: these helpers avoid the slow
# generic paths (np.clip's Python wrapper, einsum, reductions over an axis of length one).
def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def clip_to(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)


def _sum_n(x: np.ndarray) -> np.ndarray:
    """Sum over the obstacle axis of a (B, N) array."""
    return x[:, 0] if x.shape[1] == 1 else x.sum(axis=1)


def superellipsoid(delta: np.ndarray, axes: np.ndarray, p: float):
    """Γ, ∇Γ and the radial surface distance of super-ellipsoids at offsets delta = P - centre.

    delta: (..., 3). Returns gamma (...), grad (..., 3), clearance (...).
    clearance = |Δ| - R(Δ̂) with R(Δ̂) the centre-to-surface distance along Δ̂ (exact for spheres:
    |Δ| - radius). Cost O(size of delta).
    """
    dist = np.sqrt(dot3(delta, delta))
    if p == 1.0:
        scaled = delta / axes
        gamma = dot3(scaled, scaled)
        grad = 2.0 * scaled / axes
        if axes[0] == axes[1] == axes[2]:  # sphere: the radius is the same in every direction
            return gamma, grad, dist - axes[0]
    else:
        r = np.abs(delta) / axes
        gamma = np.sum(r ** (2.0 * p), axis=-1)
        grad = (2.0 * p) * np.sign(delta) * r ** (2.0 * p - 1.0) / axes
    safe = np.maximum(dist, TINY_X)
    gamma_dir = np.sum((np.abs(delta) / (safe[..., None] * axes)) ** (2.0 * p), axis=-1)
    gamma_dir = np.where(dist > 0, gamma_dir, np.max(1.0 / axes) ** (2.0 * p))
    radius = gamma_dir ** (-1.0 / (2.0 * p))
    return gamma, grad, dist - radius


def disturbance_weights(gamma: np.ndarray) -> np.ndarray:
    """Normalised weights w_n of eq. A.3 from Γ of shape (B, N); returns (B, N), rows sum to 1."""
    if gamma.shape[-1] == 1:
        return np.ones_like(gamma)
    logg = np.log(np.maximum(gamma - 1.0, G_FLOOR))
    pair = logg[..., :, None] - np.logaddexp(logg[..., :, None], logg[..., None, :])  # [i, n]
    lw = np.sum(pair, axis=-2) + np.log(2.0)  # drop the i = n term, which is -log 2
    lw -= np.max(lw, axis=-1, keepdims=True)
    w = np.exp(lw)
    return w / np.sum(w, axis=-1, keepdims=True)


def _inverse_power(log_gamma: np.ndarray, log_coef: np.ndarray, inv_x: np.ndarray) -> np.ndarray:
    """1 / Γ^(1/ρ) with log ρ = log_coef + 1 - inv_x, evaluated stably."""
    inv_rho = np.exp(clip_to(inv_x - 1.0 - log_coef, -EXP_CLAMP_RHO, EXP_CLAMP_RHO))
    return np.exp(clip_to(-log_gamma * inv_rho, EXP_MIN_FACTOR, EXP_MAX_FACTOR))


def flow_velocity(
    pos: np.ndarray,
    goal: np.ndarray,
    centres: np.ndarray,
    velocities: np.ndarray,
    rho0: np.ndarray,
    sigma0: np.ndarray,
    theta: np.ndarray,
    axes: np.ndarray,
    exponent: float,
    attraction: float,
    upsilon: float,
    max_speed: float,
    goal_floor: float = 0.0,
) -> np.ndarray:
    """Modulated IFDS velocity v̄ = M̄ (v - v_obs) + v_obs with the speed clipped (eq. 2, A.2-A.9).

    pos (B, 3), goal (3,), centres and velocities (B, N, 3), rho0/sigma0/theta (B,); goal_floor:
    EnvConfig.planner_goal_floor (the goal distance in x = d_goal·clearance floored at it).
    Returns (B, 3). Cost O(B·N²) (the weights are pairwise), no Python loop.
    """
    # Work component by component on (B, N) arrays: with a trailing axis of 3, every numpy call
    # pays its overhead on tiny strides, and the step is overhead-bound.
    gx, gy, gz = pos[:, 0] - goal[0], pos[:, 1] - goal[1], pos[:, 2] - goal[2]
    d_goal = np.sqrt(gx * gx + gy * gy + gz * gz)  # (B,)
    k = -attraction / np.maximum(d_goal, TINY_X)

    delta = pos[:, None, :] - centres  # (B, N, 3)
    gamma, grad, clearance = superellipsoid(delta, axes, exponent)
    w = disturbance_weights(gamma)  # (B, N)

    f_obs = w * np.exp(-gamma / upsilon)
    ox = _sum_n(f_obs * velocities[..., 0])
    oy = _sum_n(f_obs * velocities[..., 1])
    oz = _sum_n(f_obs * velocities[..., 2])
    rx, ry, rz = k * gx - ox, k * gy - oy, k * gz - oz  # v - v_obs, (B,)

    tx, ty, tz = grad[..., 0], grad[..., 1], grad[..., 2]
    horiz2 = tx * tx + ty * ty
    horiz = np.sqrt(horiz2)
    inv_t = 1.0 / np.maximum(np.sqrt(horiz2 + tz * tz), TINY_X)  # (B, N)
    nx, ny, nz = tx * inv_t, ty * inv_t, tz * inv_t  # t̂
    # Directly above or below the centre (t_xy = 0) the tangent plane's basis is undefined and
    # h is taken as 0 (no tangential term): a measure-zero set, handled the same in both twins.
    inv_h = 1.0 / np.maximum(horiz, TINY_X)
    cx, cy = tx * inv_h, ty * inv_h
    c_t, s_t = np.cos(theta)[:, None], np.sin(theta)[:, None]
    # h = cosθ·h1 + sinθ·h2, h1 = (cy, -cx, 0), h2 = (cx·t̂z, cy·t̂z, -|t_xy|/|t|) (eq. A.5-A.6)
    s_tz = s_t * nz
    hx, hy, hz = c_t * cy + s_tz * cx, s_tz * cy - c_t * cx, -s_t * horiz * inv_t

    x = np.maximum(d_goal, goal_floor)[:, None] * clearance
    x = np.where(np.abs(x) < TINY_X, TINY_X, x)
    inv_x = 1.0 / x
    log_gamma = np.maximum(np.log(np.maximum(gamma, 1e-300)), LOG_GAMMA_FLOOR)
    f_rho = _inverse_power(log_gamma, np.log(rho0)[:, None], inv_x)
    f_sigma = _inverse_power(log_gamma, np.log(sigma0)[:, None], inv_x)

    tv = w * (nx * rx[:, None] + ny * ry[:, None] + nz * rz[:, None])  # w·(t̂·(v - v_obs)), (B, N)
    a_s, a_r = tv * f_sigma, tv * f_rho
    vbar = np.stack(
        [
            rx + _sum_n(a_s * hx - a_r * nx) + ox,
            ry + _sum_n(a_s * hy - a_r * ny) + oy,
            rz + _sum_n(a_s * hz - a_r * nz) + oz,
        ],
        axis=-1,
    )
    speed = np.sqrt(dot3(vbar, vbar))
    scale = np.where(speed > max_speed, max_speed / np.maximum(speed, TINY_X), 1.0)
    return vbar * scale[:, None]


def limit_step(
    step: np.ndarray,
    prev: np.ndarray,
    has_prev: np.ndarray,
    climb_min: float,
    climb_max: float,
    rate_limits: bool,
    max_turn: float,
    max_climb_change: float,
) -> np.ndarray:
    """Apply the kinematic limits to displacement vectors, keeping their length.

    step, prev (B, 3): this and the previous displacement; has_prev (B,) bool.
    Limits: climb angle in [climb_min, climb_max]; with rate_limits, the heading turns by at most
    max_turn and the climb angle changes by at most max_climb_change per step.
    """
    length = np.sqrt(dot3(step, step))
    horiz = np.sqrt(step[:, 0] ** 2 + step[:, 1] ** 2)
    climb = np.arctan2(step[:, 2], horiz)
    heading = np.arctan2(step[:, 1], step[:, 0])
    if rate_limits:
        p_horiz = np.sqrt(prev[:, 0] ** 2 + prev[:, 1] ** 2)
        p_len = np.sqrt(p_horiz**2 + prev[:, 2] ** 2)
        active = has_prev & (p_len > 0)
        p_climb = np.arctan2(prev[:, 2], p_horiz)
        climb = np.where(
            active, np.minimum(np.maximum(climb, p_climb - max_climb_change), p_climb + max_climb_change), climb
        )
        turn_ok = active & (p_horiz > 0)
        p_heading = np.arctan2(prev[:, 1], prev[:, 0])
        turn = np.remainder(heading - p_heading + np.pi, 2.0 * np.pi) - np.pi
        limited = p_heading + clip_to(turn, -max_turn, max_turn)
        # A vertical step has no heading of its own: it keeps the previous one.
        heading = np.where(turn_ok, np.where(horiz > 0, limited, p_heading), heading)
    climb = clip_to(climb, climb_min, climb_max)
    cos_c = np.cos(climb)
    out = np.stack([cos_c * np.cos(heading), cos_c * np.sin(heading), np.sin(climb)], axis=-1)
    return out * length[:, None]
