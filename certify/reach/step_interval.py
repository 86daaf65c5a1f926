"""The closed-loop step over boxes: sound interval bounds of the kinematic limits (the flow field
over sets is certify.reach.flow_sets).

The math is that of envs.flow_field, with two equivalent forms where the env's form cannot be
bounded as written (tests hold each equal to the env's at random points):
- atan2(y, x) over a box that misses the origin: the corners' angles, unwrapped next to a
  reference angle (a convex set that misses the origin lies in an open half-plane, so its angles
  form an arc shorter than π whose ends are attained at corners);
- the turn-rate limit p + clip(remainder(h - p + π, 2π) - π, -m, m): remainder(h - p + π, 2π) - π
  is the signed angle between the previous and this horizontal displacement, atan(cross/dot)
  where dot > 0, so heading' = p + clip(atan(cross/dot), -m, m); likewise climb' = q + clip(c - q,
  -m, m) (see _limited);
- on a row where no limit can bind anywhere on its set (limits_inactive, decided row by row),
  limit_step is the identity.

Where the step's own direction cannot be bounded (its horizontal part may be zero, or it may point
straight back) but the rate limits apply, the limited step is bounded from the previous step alone
(_undirected: heading within ±m_t, climb within ±m_c of the previous one's, whatever the step's).
Where the previous step's heading cannot be bounded either (both near vertical), the limited step
is bounded by its length and the climb alone, any heading (_unheaded). Where a bound would need a
case this module does not handle (the box reaches the obstacle's surface or the goal, a first step
without a direction), it raises `Unbounded`: the verifier then splits or reports "unknown", never a wrong
bound.
"""

from __future__ import annotations

import numpy as np

from .interval import Interval, Unbounded, norm3, round_down, round_up, stack


def angle_range(x, y, ref: np.ndarray):
    """atan2(y, x) over boxes that miss the origin, as angles within π of `ref` (B,). Intervals:
    the corners' angles; affine values: ref' + atan(y'/x') with (x', y') the value rotated by -ref
    (a linear map, kept exact) and ref' the angle of the rotation's float (cos, sin). Each
    representation's own `angle_near` (the set-value protocol)."""
    return x.angle_near(y, ref)


def climb_range(z: Interval, horiz: Interval) -> Interval:
    """atan2(z, h) for the horizontal length h >= 0: atan(z / h) on the rows where h > 0 on the
    whole set; on the others (a near-vertical step, climb_angle_max being past 90°) the angle of
    the box (h, z) seen from the origin, rotated to ±π/2 (angle_range), where z keeps its sign
    (a bound of h below 0 only widens it: the angles of h < 0 lie beyond ±π/2)."""
    vertical = horiz.lo <= 0
    if not np.any(vertical):
        return (z / horiz).atan()
    if np.any(bad := vertical & (z.lo <= 0) & (z.hi >= 0)):
        raise Unbounded("a zero horizontal displacement", bad)
    rows = np.flatnonzero(vertical)
    ref = np.where(z.mid[rows] > 0, 0.5 * np.pi, -0.5 * np.pi)
    steep = angle_range(horiz[rows], z[rows], ref)
    if rows.size == len(vertical):
        return steep
    one = horiz[rows].lift(Interval(np.ones(rows.size), np.ones(rows.size)))  # 1 where the atan form is not used
    return put_rows((z / put_rows(horiz, rows, one)).atan(), rows, steep)


def _rotated_angle(x, y, cr: np.ndarray, sr: np.ndarray):
    """atan(y'/x') with (x', y') = (x, y) rotated by -ref ((cr, sr) = (cos ref, sin ref)): the
    angle of (x, y) minus ref' (the float rotation's own angle), for x' > 0 (else Unbounded).
    With x' close to |(x, y)|, 1/x' stays tight, unlike 1/dot of two small vectors."""
    xr, yr = x.scale(cr) + y.scale(sr), y.scale(cr) - x.scale(sr)
    if np.any(bad := xr.lo <= 0):
        raise Unbounded("a heading more than 90 degrees from its reference", bad)
    return (yr / xr).atan()


def _turn(prev, step):
    """(the previous heading's angle as p_ref' + φ_p, φ_s - φ_p = the signed turn, p_ref'): both
    horizontal parts rotated by the previous one's centre angle, so the turn is a difference of
    two tight angles (equal to the env's remainder(h - p + π, 2π) - π since both lie within π/2
    of the reference). A step more than 90 degrees from the reference (a turn the limit clips
    whatever its size; a saturated policy's field can command one) takes its angle from the
    corners of its rotated box instead (_wide_turn), on those rows only."""
    ref = np.arctan2(prev[:, 1].mid, prev[:, 0].mid)
    cr, sr = np.cos(ref), np.sin(ref)
    phi_p = _rotated_angle(prev[:, 0], prev[:, 1], cr, sr)
    wide = _rotated_x(step, cr, sr).lo <= 0
    if not np.any(wide):
        return phi_p, _rotated_angle(step[:, 0], step[:, 1], cr, sr) - phi_p, np.arctan2(sr, cr)
    turn = _wide_turn(step, phi_p, cr, sr)
    if not np.all(wide):
        rows = np.flatnonzero(~wide)
        try:
            part = _rotated_angle(step[rows, 0], step[rows, 1], cr[rows], sr[rows])
        except Unbounded as e:
            raise e.at(rows, len(wide)) from None
        turn = put_rows(turn, rows, part - phi_p[rows])
    return phi_p, turn, np.arctan2(sr, cr)


def _wide_turn(step, phi_p, cr: np.ndarray, sr: np.ndarray):
    """The signed turn φ_s - φ_p in [-π, π) (the env's remainder form) over every row, from the
    interval angle of the step's horizontal part rotated by -ref (its corners, angle_range: a box
    that misses the origin lies in a half-plane, so its angles form an arc shorter than π with
    ends at corners). A turn range that reaches ±π (the step pointing back along the previous one:
    the limit's sign undecided) or a rotated box around the origin is Unbounded. No range lies
    wholly beyond ±π but by rounding: φ_s's arc contains its box's mid angle m in (-π, π] and
    φ_p's contains 0 (the previous box's mid point defines ref), so turn.lo <= π and turn.hi >= -π
    in real arithmetic, and within (-π, π) the env's remainder form is the difference itself.
    Intervals (an affine input gets a fresh symbol)."""
    sx, sy = step[:, 0], step[:, 1]
    xi = (sx.scale(cr) + sy.scale(sr)).interval()
    yi = (sy.scale(cr) - sx.scale(sr)).interval()
    phi_s = angle_range(xi, yi, np.arctan2(yi.mid, xi.mid))
    p = phi_p.interval()
    turn = phi_s - p
    if np.any(bad := (turn.hi >= np.pi) | (turn.lo <= -np.pi)):
        raise Unbounded("a turn near 180 degrees (the limit's direction undecided)", bad)
    return phi_p.lift(turn)


def limits_inactive(step, prev, cfg) -> np.ndarray:
    """(B,) True for each row where no kinematic limit can bind anywhere on its set: there
    limit_step is the identity (in real arithmetic: the same climb and heading give back the
    same vector). Decided row by row, so a row's bound does not depend on the rows beside it."""
    sx, sy, sz = step[:, 0], step[:, 1], step[:, 2]
    horiz = (sx.sqr() + sy.sqr()).sqrt()
    ok = horiz.lo > 0
    if not np.any(ok):
        return ok
    first = np.flatnonzero(ok)
    climb = (sz[first] / horiz[first]).atan()  # row first[i] is climb's row i
    ok[first] = (climb.lo > cfg.climb_angle_min) & (climb.hi < cfg.climb_angle_max)
    if prev is None or not cfg.rate_limits or not np.any(ok):
        return ok
    px, py, pz = prev[:, 0], prev[:, 1], prev[:, 2]
    p_horiz = (px.sqr() + py.sqr()).sqrt()
    ok &= p_horiz.lo > 0
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return ok
    dc = climb[np.searchsorted(first, rows)] - (pz[rows] / p_horiz[rows]).atan()
    m = cfg.max_climb_change_per_step
    ok[rows] = (dc.lo > -m) & (dc.hi < m)
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return ok
    ps, ss = prev[rows], step[rows]
    ref = np.arctan2(ps[:, 1].mid, ps[:, 0].mid)
    cr, sr = np.cos(ref), np.sin(ref)
    fine = _rotated_x(ps, cr, sr).lo > 0
    fine &= _rotated_x(ss, cr, sr).lo > 0
    ok[rows[~fine]] = False
    rows, ps, ss = rows[fine], ps[fine], ss[fine]
    if rows.size == 0:
        return ok
    _, turn, _ = _turn(ps, ss)
    mt = cfg.max_turn_per_step
    ok[rows] = (turn.lo > -mt) & (turn.hi < mt)
    return ok


def _rotated_x(v, cr: np.ndarray, sr: np.ndarray):
    """The x part of v's horizontal part rotated by -ref (the denominator of _rotated_angle)."""
    return v[:, 0].scale(cr) + v[:, 1].scale(sr)


def limit_step(step, prev, cfg):
    """Bounds (B, 3) of envs.flow_field.limit_step over every displacement in `step` and every
    previous displacement in `prev` (None: the first step of an episode, no previous one): the
    identity on the rows where no limit can bind (limits_inactive), the limited form on the
    others."""
    inactive = limits_inactive(step, prev, cfg)
    if np.all(inactive):
        return step
    if not np.any(inactive):
        return _limited(step, prev, cfg)
    rows = np.flatnonzero(~inactive)
    return put_rows(step, rows, _limited(step[rows], None if prev is None else prev[rows], cfg))


def put_rows(base, rows: np.ndarray, part):
    """base with its rows `rows` replaced by part's (any one representation: its `with_rows`)."""
    return base.with_rows(rows, part)


def _limited(step, prev, cfg):
    """limit_step where a limit may bind: _directed on the rows where the step's own heading and
    climb can be bounded, _undirected (the rate limits' reach from the previous step alone) on
    the rows where they cannot (a horizontal part that may be zero, a turn that may be 180°), and
    _unheaded where the previous step's heading cannot be bounded either."""
    if not (cfg.rate_limits and prev is not None):
        return _directed(step, prev, cfg)
    return _by_rows(_directed, lambda s, p, c: _by_rows(_undirected, _unheaded, s, p, c), step, prev, cfg)


def _by_rows(form, fallback, step, prev, cfg):
    """form(step, prev, cfg) on the rows where it can be bounded, fallback on the others."""
    try:
        return form(step, prev, cfg)
    except Unbounded as e:
        bad = _unbounded_rows(lambda r: form(step[r], prev[r], cfg), len(step.lo), e)
    out = fallback(step[bad], prev[bad], cfg)
    if bad.size == len(step.lo):
        return out
    good = np.setdiff1d(np.arange(len(step.lo)), bad)
    return put_rows(put_rows(step, good, form(step[good], prev[good], cfg)), bad, out)  # step: the rows' frame


def _unheaded(step, prev, cfg):
    """limit_step's bound where neither the step's direction nor the previous step's heading can
    be bounded (both near vertical): the climb' = clip(clip(c, q ± m_c), c_min, c_max) within
    clip(q ± m_c, c_min, c_max) where the previous climb q can be bounded (then |prev| > 0 and the
    rate limits act), else within [c_min, c_max]; any heading; the length kept. So the horizontal
    part lies in the disc of radius |step|·max|cos climb'| (as a box), the vertical in
    |step|·sin climb'. Intervals, lifted to the step's representation."""
    length = norm3(step).interval()
    n = len(length.lo)
    lo, hi = np.full(n, cfg.climb_angle_min), np.full(n, cfg.climb_angle_max)
    px, py, pz = prev[:, 0], prev[:, 1], prev[:, 2]
    try:
        q = climb_range(pz, (px.sqr() + py.sqr()).sqrt()).interval()
        m = cfg.max_climb_change_per_step
        lo, hi = np.maximum(lo, np.minimum(round_down(q.lo - m), hi)), np.minimum(hi, np.maximum(round_up(q.hi + m), lo))
    except Unbounded:
        pass
    climb = Interval(lo, hi)
    cos_c = climb.cos()
    r = round_up(length.hi * np.maximum(np.abs(cos_c.lo), np.abs(cos_c.hi)))
    z = length * climb.sin()
    return step.lift(stack([Interval(-r, r), Interval(-r, r), z]))


def _unbounded_rows(fn, n: int, error: Unbounded | None = None) -> np.ndarray:
    """The rows (of 0..n-1) on which the row-wise bound fn(rows) raises Unbounded: those an error
    names (its `rows`, the rows that fail its test, set aside and fn tried again on the others,
    one run per distinct test that fails), then by halving what no error names. Cost: a few runs
    of fn where the errors name their rows (one per test that fails), about 2·bad·log2(n) runs
    by halving alone."""
    rows, bad = np.arange(n), []
    while error is not None and error.rows is not None and error.rows.shape == rows.shape and error.rows.any():
        bad.extend(rows[error.rows].tolist())
        rows, error = rows[~error.rows], None
        if rows.size:
            try:
                fn(rows)
            except Unbounded as e:
                error = e
    if error is not None:
        bad.extend(_halving(fn, rows))
    return np.array(sorted(bad), dtype=np.int64)


def _halving(fn, rows: np.ndarray) -> list[int]:
    """The rows of `rows` on which fn raises Unbounded, by halving (fn(rows) itself raises)."""
    def search(rows: np.ndarray) -> list[int]:
        try:
            fn(rows)
            return []
        except Unbounded:
            if rows.size == 1:
                return [int(rows[0])]
            h = rows.size // 2
            return search(rows[:h]) + search(rows[h:])

    return search(rows)


def _undirected(step, prev, cfg):
    """limit_step's bound whatever the step's own direction: with the rate limits and a previous
    step of nonzero horizontal part, the env's heading' = p + clip(turn, ±m_t) (p itself for a
    vertical step) lies in p ± m_t, and its climb' = clip(clip(c, q ± m_c), c_min, c_max) in
    clip(q ± m_c, c_min, c_max), for every heading h and climb c of the step; its length is kept."""
    length = norm3(step)
    px, py, pz = prev[:, 0], prev[:, 1], prev[:, 2]
    n = len(length.lo)
    p_climb = climb_range(pz, (px.sqr() + py.sqr()).sqrt())
    m, mt = cfg.max_climb_change_per_step, cfg.max_turn_per_step
    climb = (p_climb + Interval(np.full(n, -m), np.full(n, m))).clip(cfg.climb_angle_min, cfg.climb_angle_max)
    ref = np.arctan2(py.mid, px.mid)
    cr, sr = np.cos(ref), np.sin(ref)
    head = _rotated_angle(px, py, cr, sr) + Interval(np.full(n, -mt), np.full(n, mt)) + np.arctan2(sr, cr)
    head = _with_angle_rounding(head, ref)
    cos_c = climb.cos()
    return stack([cos_c * head.cos(), cos_c * head.sin(), climb.sin()]) * length[:, None]


def _directed(step, prev, cfg):
    """limit_step where a limit may bind, from the step's own heading and climb.

    Equivalent form, with the previous displacement's heading p and climb q: the env's
    turn = remainder(h - p + π, 2π) - π is the signed angle from prev's horizontal part to
    step's (see _turn); heading' = p + clip(turn, ±m_t) = clip(p + turn, p - m_t, p + m_t) and
    climb' = clip(clip(c, q - m_c, q + m_c), c_min, c_max), bounded in that form: each side of a
    clip is a max/min of two angles, whose relaxation keeps the dependencies of both."""
    sx, sy, sz = step[:, 0], step[:, 1], step[:, 2]
    length = norm3(step)
    horiz = (sx.sqr() + sy.sqr()).sqrt()
    climb = climb_range(sz, horiz)
    if cfg.rate_limits and prev is not None:
        px, py, pz = prev[:, 0], prev[:, 1], prev[:, 2]
        p_horiz = (px.sqr() + py.sqr()).sqrt()
        p_climb = climb_range(pz, p_horiz)  # p_len > 0 and p_horiz > 0 follow from p_horiz.lo > 0
        m = cfg.max_climb_change_per_step
        # climb' = q + clip(c - q, ±m) = clip(c, q - m, q + m): bounded as the clip of c
        # between q ± m, so that the relaxation of each side keeps both c's and q's dependency
        climb = climb.minimum(p_climb + m).maximum(p_climb - m)
        phi_p, turn, ref = _turn(prev, step)
        mt = cfg.max_turn_per_step
        phi_s = phi_p + turn  # the step's own heading angle, minus ref' (likewise)
        head = phi_s.minimum(phi_p + mt).maximum(phi_p - mt) + ref
        head = _with_angle_rounding(head, ref)
    else:
        head = angle_range(sx, sy, np.arctan2(sy.mid, sx.mid))
    climb = climb.clip(cfg.climb_angle_min, cfg.climb_angle_max)
    cos_c = climb.cos()
    return stack([cos_c * head.cos(), cos_c * head.sin(), climb.sin()]) * length[:, None]


def _with_angle_rounding(head, ref: np.ndarray):
    """ref' (the float rotation's angle, from arctan2) is within 1e-15 + 4e-16|ref| of exact."""
    return head.widened(1e-15 + 4e-16 * np.abs(ref))
