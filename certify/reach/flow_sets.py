"""The IFDS flow field over sets (the faithful mode: on the perceived position): sound bounds of
envs.flow_field.flow_velocity for no obstacle, one sphere, or several (N <= 4) with the
normalised disturbance weights of eq. A.3, in interval or affine arithmetic.

Several obstacles: the env's weights w_n ∝ Π_{i≠n} g_i/(g_i + g_n), g = max(Γ - 1, G_FLOOR)
(computed there in log space and normalised), are bounded in the equivalent form
    w_n = 1 / (1 + Σ_{m≠n} exp(x_mn)),
    x_mn = log g_n - log g_m + Σ_{i∉{m,n}} [log(g_i + g_n) - log(g_i + g_m)],
where the pair (m, n)'s own factors cancel exactly (tighter than the ratio of two bounded
products). An exponent above X_CAP is capped there: the real w_n is then below e^-X_CAP, and the
bounds are widened by W_SLACK >= e^-X_CAP, so the cap costs nothing in soundness. Each weight is
kept inside [0, 1].

Where a bound would need a case this module does not handle (the box reaches an obstacle's
surface or the goal), it raises `Unbounded`. Cost: O(B·N²) interval or affine operations.
"""

from __future__ import annotations

import numpy as np

from envs.flow_field import EXP_CLAMP_RHO, EXP_MAX_FACTOR, EXP_MIN_FACTOR, G_FLOOR, LOG_GAMMA_FLOOR, TINY_X

from .interval import Interval, Unbounded, norm3, round_down, stack

# below it a box's horizontal norm is taken to reach the obstacle's axis (1 / AXIS_FLOOR stays far
# from overflow); the direction's entries are then bounded by UNIT_SLACK, 1 plus the rounding of the
# env's sqrt of a sum of two squares (a few ulps) with room to spare
AXIS_FLOOR = 1e-9
UNIT_SLACK = 1.0 + 1e-12
X_CAP = 700.0  # the largest exponent of a weight's denominator evaluated as is (e^700 < float max / 8)
W_SLACK = 1e-300  # >= e^-X_CAP (9.9e-305): what the cap can move a weight


def _inverse_power(log_gamma, log_coef, inv_x):
    inv_rho = (inv_x - 1.0 - log_coef).clip(-EXP_CLAMP_RHO, EXP_CLAMP_RHO).exp()
    return (-(log_gamma * inv_rho)).clip(EXP_MIN_FACTOR, EXP_MAX_FACTOR).exp()


def _nonnegative(x):
    """An exponential, known >= 0: an affine form whose range dips below 0 (a convex function's
    linear enclosure over a wide input does) is cut there (on a fresh symbol; an interval's
    rounded-down 0 becomes 0)."""
    return x.intersect(0.0, np.inf)


def disturbance_weights(gammas: list) -> list:
    """Bounds of envs.flow_field.disturbance_weights from Γ_n of each obstacle (a list of N values
    (B,), intervals or affine): the list of w_n (B,), each within [0, 1] (see the module's
    docstring for the form and the cap)."""
    N = len(gammas)
    if N == 1:
        return [None]  # w = 1: the one-obstacle field is the formula without weights
    g = [(gm - 1.0).maximum(G_FLOOR) for gm in gammas]
    logg = [gi.log() for gi in g]
    pair = {(i, n): (g[i] + g[n]).log() for i in range(N) for n in range(i + 1, N)}

    def log_sum(i, n):
        return pair[(min(i, n), max(i, n))]

    out = []
    for n in range(N):
        denom = None
        for m in range(N):
            if m == n:
                continue
            x = logg[n] - logg[m]
            for i in range(N):
                if i not in (m, n):
                    x = x + (log_sum(i, n) - log_sum(i, m))
            term = _nonnegative(x.minimum(X_CAP).exp())
            denom = term if denom is None else denom + term
        w = (denom + 1.0).reciprocal().widened(W_SLACK)
        out.append(w.intersect(0.0, 1.0))
    return out


def _shape(pos, centre: np.ndarray, radius: float):
    """(Γ, ∇Γ's components, the clearance) of one sphere over the box; Unbounded where the box
    reaches its surface."""
    delta = pos - centre
    scaled = delta / radius  # constants that are not floats (1/1.5, 2/1.5) stay intervals
    sc = [scaled[:, i] for i in range(3)]
    gamma = sc[0].sqr() + sc[1].sqr() + sc[2].sqr()
    t = [s * (Interval.point(2.0) / radius) for s in sc]
    clearance = norm3(delta) - radius
    if np.any(clearance.lo <= 0):
        raise Unbounded("the box reaches the obstacle")
    return gamma, t, clearance


def _horizontal_direction(tx, ty, horiz):
    """(t_x, t_y) / max(|t_xy|, TINY_X), the env's horizontal unit vector of the normal, whose
    entries lie in [-1, 1] wherever it is evaluated (|t_x|, |t_y| <= |t_xy|; below TINY_X both are
    below the floor too). Where a box's horizontal norm can reach AXIS_FLOOR (the obstacle's
    vertical axis, over or under its centre, where the direction turns through every heading) the
    entries are that whole range; elsewhere the quotient's own bound, cut to it."""
    near_axis = horiz.lo <= AXIS_FLOOR
    inv_h = horiz.replaced(near_axis, 1.0, 1.0).reciprocal()
    return tuple((ti * inv_h).replaced(near_axis, -UNIT_SLACK, UNIT_SLACK).intersect(-UNIT_SLACK, UNIT_SLACK, wider=1.5)
                 for ti in (tx, ty))  # fmt: skip


def _frame(t: list, theta):
    """The unit normal n and the tangential direction h (eq. A.5-A.6) of one obstacle."""
    horiz = (t[0].sqr() + t[1].sqr()).sqrt()
    inv_t = (horiz.sqr() + t[2].sqr()).sqrt().maximum(TINY_X).reciprocal()
    n = [ti * inv_t for ti in t]
    cx, cy = _horizontal_direction(t[0], t[1], horiz)
    c_t, s_t = theta.cos(), theta.sin()
    s_tz = s_t * n[2]
    h = [c_t * cy + s_tz * cx, s_tz * cy - c_t * cx, -(s_t * horiz * inv_t)]
    return n, h


def _powers(d_goal, gamma, clearance, rho0, sigma0, field_floor: float):
    """(1/Γ^(1/ρ), 1/Γ^(1/σ)) of one obstacle (x = max(d_goal, field_floor)·clearance > 0 here,
    so the env's |x| < TINY_X branch is max(x, TINY_X); field_floor: EnvConfig.planner_goal_floor,
    a no-op at 0 since d_goal > 0 here)."""
    near = d_goal if field_floor <= 0.0 else d_goal.maximum(field_floor)
    # both factors are positive here; their product's affine form can dip below 0, the product of
    # their ranges' lower ends cannot
    x = near * clearance
    if np.any(lost := x.lo <= 0):
        x = x.replaced(lost, round_down(near.lo * clearance.lo), x.hi)
    inv_x = x.maximum(TINY_X).reciprocal()
    log_gamma = gamma.maximum(1e-300).log().maximum(LOG_GAMMA_FLOOR)
    return _inverse_power(log_gamma, rho0.log(), inv_x), _inverse_power(log_gamma, sigma0.log(), inv_x)


def _goal_distance(g, goal_floor: float):
    d_goal = norm3(g)
    if np.any(d_goal.lo <= max(TINY_X, goal_floor)):
        # the affine sum of squares can dip below 0 near the goal, where the interval norm of
        # the same box (its exact range up to rounding) still keeps away from it; and no
        # trajectory still flying comes nearer than goal_floor
        exact = norm3(g.interval())
        lo = np.maximum(exact.lo, goal_floor)
        if np.any(lo > exact.hi):
            raise Unbounded("no point of the box is still flying")  # every trajectory in it has ended
        d_goal = d_goal.intersect(lo, exact.hi)
    if np.any(d_goal.lo <= TINY_X):
        raise Unbounded("the box reaches the goal")
    return d_goal


def flow_velocity(pos, goal: np.ndarray, centre: np.ndarray, vel: np.ndarray, rho0, sigma0, theta,
                  radius: float | None, cfg, goal_floor: float = 0.0):  # fmt: skip
    """Bounds (B, 3) of envs.flow_field.flow_velocity over every perceived position in `pos`
    (B, 3) and every parameter in rho0, sigma0, theta (B,): Intervals, or affine values
    (certify.reach.affine.Aff), which keep the dependencies between them. centre, vel: one
    obstacle's (3,), or several obstacles' (N, 3); radius None: no obstacle. goal_floor: a lower
    bound on the perceived distance to the goal of every trajectory still flying (its episode
    ends inside the goal ball: see displacement's caller), so the bounds hold over the box's
    points at least that far from the goal, the only ones that still move."""
    g = pos - goal
    d_goal = _goal_distance(g, goal_floor)
    k = d_goal.reciprocal() * (-cfg.attraction)
    r = [k * g[:, i] for i in range(3)]
    if radius is None:
        vbar = r
    else:
        centres = np.atleast_2d(np.asarray(centre, dtype=np.float64))
        vels = np.atleast_2d(np.asarray(vel, dtype=np.float64))
        shapes = [_shape(pos, c, radius) for c in centres]
        weights = disturbance_weights([s[0] for s in shapes])
        o = None
        for (gamma, _, _), w, v in zip(shapes, weights, vels, strict=True):
            f_obs = (-(gamma / cfg.upsilon)).exp()
            f_obs = f_obs if w is None else w * f_obs
            on = [f_obs * float(v[i]) for i in range(3)]
            o = on if o is None else [o[i] + on[i] for i in range(3)]
        r = [r[i] - o[i] for i in range(3)]
        turned = None
        for (gamma, t, clearance), w in zip(shapes, weights, strict=True):
            n, h = _frame(t, theta)
            f_rho, f_sigma = _powers(d_goal, gamma, clearance, rho0, sigma0, cfg.planner_goal_floor)
            tv = n[0] * r[0] + n[1] * r[1] + n[2] * r[2]
            tv = tv if w is None else w * tv
            a_s, a_r = tv * f_sigma, tv * f_rho
            if len(shapes) == 1:  # the one-obstacle form, operation for operation as it always was
                turned = [r[i] + a_s * h[i] - a_r * n[i] for i in range(3)]
            else:
                part = [a_s * h[i] - a_r * n[i] for i in range(3)]
                turned = [r[i] + part[i] for i in range(3)] if turned is None else [turned[i] + part[i] for i in range(3)]
        vbar = [turned[i] + o[i] for i in range(3)]
    v = stack(vbar)
    # an exponent near its clamp (beside an obstacle at the goal, x = d_goal·clearance small) can
    # overflow: an infinite bound, or in an affine form inf - inf, a NaN one, which is no bound at
    # all (and the speed clip below would turn an infinite one into NaN)
    if np.any(lost := ~(np.isfinite(v.lo) & np.isfinite(v.hi))):
        raise Unbounded("the field's bound overflowed (an exponent near its clamp)", lost)
    speed = norm3(v)
    if np.all(speed.hi <= cfg.max_speed):  # the clip is the identity on the whole box
        return v
    # the env's factor min(1, max_speed / max(|v|, TINY_X)) lies in [min(1, max_speed / hi), 1] for
    # every |v| <= hi: only the speed's upper bound enters (a lower bound near or below 0, which the
    # affine norm of a wide box gives, no longer makes the reciprocal Unbounded)
    hi = np.maximum(speed.hi, TINY_X)
    lo = np.where(speed.hi <= cfg.max_speed, 1.0, np.minimum(round_down(cfg.max_speed / hi), 1.0))
    return v * Interval(lo, np.ones_like(lo))[:, None]
