"""The action the closed loop takes over a set of perceived positions: the actor's CROWN bounds
(certify.reach.actor_bounds) on the observation the env builds, with the obstacle it shows (the
nearest by perceived clearance, nearest_k 1), where several obstacles may be the nearest over a
set, the hull of the actions with each.
"""

from __future__ import annotations

import numpy as np

from .actor_bounds import ActorBounds
from .affine import Aff
from .interval import Interval, norm3
from .step_interval import put_rows

SMALL_PERCEIVED = 0.05  # a perceived box narrower than this everywhere: one CROWN box (actor_affine)


def actor_affine(bounds: ActorBounds, perceived: Aff, centre, vel, splits: int) -> Aff:
    """The action over each row's perceived set (ActorBounds.affine), on splits³ CROWN sub-boxes,
    except on the rows whose perceived box is narrower than SMALL_PERCEIVED in every coordinate:
    there CROWN on the box itself (on the DDPG's 0.025-wide constant-bias boxes it was faster and
    certified no fewer steps: issue 13's notes). Decided row by row, so a row's bound does not
    depend on its batch; a mixed batch bounds its wide rows twice (the one-box bound, 1/splits³ of
    the work, then replaced)."""
    small = (perceived.hi - perceived.lo).max(axis=1) < SMALL_PERCEIVED
    if splits <= 1 or np.all(small):
        return bounds.affine(perceived, centre, vel, splits=1)
    if not np.any(small):
        return bounds.affine(perceived, centre, vel, splits=splits)
    wide = np.flatnonzero(~small)
    return put_rows(bounds.affine(perceived, centre, vel, splits=1), wide,
                    bounds.affine(perceived[wide], centre, vel, splits=splits))  # fmt: skip


NEAREST_SLACK = 1e-9  # a float comparison's reach: obstacles this close to the nearest may be the env's pick


def nearest_candidates(perceived, centres: np.ndarray) -> np.ndarray:
    """(B, N) which obstacles the env's observation may show for some point of each row's
    perceived set: the nearest by perceived clearance (for spheres of one radius, by distance to
    the centre), so every obstacle whose distance's lower bound does not exceed the least upper
    bound among them (ties and the env's float comparison covered by NEAREST_SLACK)."""
    box = perceived.interval()
    d = [norm3(box - c) for c in centres]
    lo, hi = np.stack([x.lo for x in d], axis=1), np.stack([x.hi for x in d], axis=1)  # (B, N)
    return lo <= hi.min(axis=1, keepdims=True) + NEAREST_SLACK


def observed_action(bounds: ActorBounds, perceived, centres: np.ndarray, vels: np.ndarray, splits: int):
    """The action over each row's perceived set, with the obstacle the env's observation shows:
    where one obstacle is nearest over the whole set, the action with it; where several may be,
    the hull of their actions (a fresh box: the union over which one is shown is a superset of
    what the env does). Intervals or affine values, as perceived; rows independent."""
    affine = isinstance(perceived, Aff)

    def action(rows, n):
        p = perceived[rows]
        if affine:
            return actor_affine(bounds, p, centres[n], vels[n], splits)
        return bounds.bounds(p, centres[n], vels[n]).clip(-1.0, 1.0)

    if len(centres) == 1:
        return action(slice(None), 0)
    cand = nearest_candidates(perceived, centres)
    single = cand.sum(axis=1) == 1
    for n in range(len(centres)):
        if np.all(single & cand[:, n]):  # one obstacle shown over every row's set: no hull to build
            return action(slice(None), n)
    B = cand.shape[0]
    lo, hi = np.full((B, 3), np.inf), np.full((B, 3), -np.inf)
    parts = []
    for n in range(len(centres)):
        rows = np.flatnonzero(cand[:, n])
        if rows.size:
            a = action(rows, n)
            lo[rows], hi[rows] = np.minimum(lo[rows], a.lo), np.maximum(hi[rows], a.hi)
            parts.append((rows, a))
    out = perceived.lift(Interval(lo, hi))
    for rows, a in parts:  # a row with one candidate keeps its action's own form
        keep = single[rows]
        if np.any(keep):
            out = put_rows(out, rows[keep], a[np.flatnonzero(keep)])
    return out
