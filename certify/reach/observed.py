"""The action the closed loop takes over a set of perceived positions: the actor's CROWN bounds
(certify.reach.actor_bounds) on the observation the env builds, with the obstacle it shows (the
nearest by perceived clearance, nearest_k 1), where several obstacles may be the nearest over a
set, the hull of the actions with each.
"""

from __future__ import annotations

import numpy as np

from .actor_bounds import ActorBounds
from .domain import as_domain
from .interval import Interval, norm3
from .step_interval import put_rows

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


def observed_action(bounds: ActorBounds, perceived, centres: np.ndarray, vels: np.ndarray, splits: int, domain=None):
    """The action over each row's perceived set, with the obstacle the env's observation shows:
    where one obstacle is nearest over the whole set, the action with it; where several may be,
    the hull of their actions (a fresh box: the union over which one is shown is a superset of
    what the env does). Values of `domain` (certify.reach.domain; None: the default), as
    perceived; rows independent."""
    domain = as_domain(domain)

    def action(rows, n):
        return domain.actor(bounds, perceived[rows], centres[n], vels[n], splits)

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
