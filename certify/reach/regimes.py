"""Two other forms of the kinematic limits over sets, tried against the polar form of
certify.reach.step_interval (where the rate limits bind on part of a set, the polar form rebuilds
the step from its angles and length and loses the step's own dependencies): measured in
bench/verify_regimes.py, where neither crossed the switch: each certified within one step of the
polar form on every pattern (docs/VERIFY.md, "Keeping the tube through the regime switch").

- `turned_back`: the limited step as the step itself turned back by what the limits cut off.
- `regime_branches`: the limited step as a union over the limits' regimes (heading free, at
  +m_t or at -m_t; climb free, at q ± m_c, at c_min or at c_max), each regime's formula over the
  whole set, so that a set can be carried as several sets, one per regime, over later steps.

Both work on Intervals or affine values (certify.reach.affine) and raise Unbounded where the step's
direction cannot be bounded (as step_interval does); tests hold them to the env's limit_step.
"""

from __future__ import annotations

import numpy as np

from .interval import Interval, norm3, stack
from .step_interval import _turn, _with_angle_rounding, climb_range


def turned_back(step, prev, cfg):
    """envs.flow_field.limit_step as the step turned back: heading' = h - e_h with e_h = turn -
    clip(turn, ±m_t), climb' = c - e_c with e_c = c - clip(clip(c, q ± m_c), c_min, c_max). With
    s = L(cos c·u, sin c), u = s_h/|s_h|:
        out_h = R(-e_h) s_h · (cos e_c + (s_z/|s_h|) sin e_c),   out_z = s_z cos e_c - |s_h| sin e_c
    (L cos(c - e) = |s_h| cos e + s_z sin e, L sin(c - e) = s_z cos e - |s_h| sin e). Where no limit
    binds, e = 0 and the form is s itself; where one binds, only the correction, about |e|·L, is
    relaxed."""
    sx, sy, sz = step[:, 0], step[:, 1], step[:, 2]
    horiz = (sx.sqr() + sy.sqr()).sqrt()
    climb = climb_range(sz, horiz)
    limited, hx, hy = climb, sx, sy
    if cfg.rate_limits and prev is not None:
        px, py, pz = prev[:, 0], prev[:, 1], prev[:, 2]
        p_climb = climb_range(pz, (px.sqr() + py.sqr()).sqrt())
        m = cfg.max_climb_change_per_step
        limited = climb.minimum(p_climb + m).maximum(p_climb - m)
        _, turn, _ = _turn(prev, step)
        mt = cfg.max_turn_per_step
        e_h = (turn - mt).maximum(0.0) - (-turn - mt).maximum(0.0)  # turn - clip(turn, ±m_t)
        cos_m1, sin_e = e_h.cos() - 1.0, e_h.sin()
        hx = sx + cos_m1 * sx + sin_e * sy  # R(-e_h) s_h, its identity part exact
        hy = sy + cos_m1 * sy - sin_e * sx
    e_c = climb - limited.clip(cfg.climb_angle_min, cfg.climb_angle_max)
    cos_m1, sin_e = e_c.cos() - 1.0, e_c.sin()
    f = cos_m1 + (sz / horiz) * sin_e
    return stack([hx + f * hx, hy + f * hy, sz + cos_m1 * sz - horiz * sin_e])


def regime_branches(step, prev, cfg) -> list[tuple[np.ndarray, object]]:
    """The limited step as a union over regimes: [(rows, out)], rows (B,) bool where the regime
    may occur on the row's set (decided by interval bounds, so a superset), out (B, 3) an
    enclosure of the regime's formula over the whole set of every row. For every point of a row's
    set the env's limited step equals the formula of the regime it is in, so it lies in the
    enclosure of a branch whose rows include that row. Formulas, with the previous heading p and
    climb q, the step's length L, horizontal part s_h and climb c, heading' ∈ {h, p + m_t, p - m_t}
    and climb' ∈ {c, clip(q ± m_c, c_min, c_max), c_min, c_max}:
        (h, c): s;  (p ± m_t, c): (|s_h| cos, |s_h| sin, s_z);  (h, γ): (L cos γ · s_h/|s_h|, L sin γ);
        (p ± m_t, γ): L (cos γ cos, cos γ sin, sin γ)."""
    sx, sy, sz = step[:, 0], step[:, 1], step[:, 2]
    B = np.shape(step.lo)[0]
    horiz = (sx.sqr() + sy.sqr()).sqrt()
    length = norm3(step)
    c = climb_range(sz, horiz)
    cmin, cmax = cfg.climb_angle_min, cfg.climb_angle_max
    every = np.ones(B, bool)
    if prev is None or not cfg.rate_limits:
        heads = [(every, None)]
        climbs = [((c.hi >= cmin) & (c.lo <= cmax), None), (c.lo <= cmin, cmin), (c.hi >= cmax, cmax)]
    else:
        phi_p, turn, ref = _turn(prev, step)
        p = _with_angle_rounding(phi_p + ref, ref)
        mt = cfg.max_turn_per_step
        heads = [((turn.lo <= mt) & (turn.hi >= -mt), None), (turn.hi >= mt, p + mt), (turn.lo <= -mt, p - mt)]
        px, py, pz = prev[:, 0], prev[:, 1], prev[:, 2]
        q = climb_range(pz, (px.sqr() + py.sqr()).sqrt())
        m = cfg.max_climb_change_per_step
        dc = c - q
        climbs = [((dc.lo <= m) & (dc.hi >= -m) & (c.hi >= cmin) & (c.lo <= cmax), None),
                  (dc.hi >= m, (q + m).clip(cmin, cmax)), (dc.lo <= -m, (q - m).clip(cmin, cmax)),
                  (c.lo <= cmin, cmin), (c.hi >= cmax, cmax)]  # fmt: skip
    out = []
    for h_rows, head in heads:
        for c_rows, gamma in climbs:
            rows = h_rows & c_rows
            if np.any(rows):
                out.append((rows, _regime(step, horiz, length, head, gamma, B)))
    return out


def _regime(step, horiz, length, head, gamma, B: int):
    sx, sy, sz = step[:, 0], step[:, 1], step[:, 2]
    if head is None and gamma is None:
        return step
    dx, dy = (sx / horiz, sy / horiz) if head is None else (head.cos(), head.sin())
    if gamma is None:
        return stack([horiz * dx, horiz * dy, sz])
    if isinstance(gamma, float):  # c_min or c_max: a float whose cos and sin are rounded outward
        gamma = Interval.point(np.full(B, gamma))
    cg, sg = gamma.cos(), gamma.sin()
    lc = length * cg
    return stack([lc * dx, lc * dy, length * sg])
