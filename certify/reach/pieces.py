"""One closed-loop step bounded piece by piece, then joined back into one affine value that keeps
the step's dependency on the perceived position and on the previous displacement.

Why: the step is strongly nonlinear in the perceived position where the actor's θ leaves
saturation and a rate limit binds on part of the set; one affine form over the whole set then
carries a remainder several times the true spread, and the next step feeds that back (the
regime switch of issue 13). Cut the inputs' boxes into pieces and the step is nearly affine on
each, or on one side of a limit.

The inputs x = (P̃, prev) (P̃ the perceived position, prev the previous displacement; P̃ alone on
an episode's first step) have boxes; an m³ grid over P̃'s box times an m_prev³ grid over prev's
gives pieces Q_j (centre q_j, radius r_j per coordinate). On a piece the inputs get local symbols,
x = q_j + r_j ∘ s with s ∈ [-1, 1]^k, and the step is bounded by the same arithmetic as the
unsplit one (certify.reach.step_interval, the actor by CROWN):

    step ∈ c_j + A_j (x - q_j) ± R_j          (A_j = G_j[s] / r_j)

where R_j collects the piece's own fresh symbols and error. The pieces cover the boxes, and the
inputs are independent inside a piece (a relaxation: it holds for every pair, the true ones
included). The join is one affine form with A* = mean_j A_j:

    step ∈ c* + A* (x - q) ± d*,    d* >= |c_j - A*(q_j - q) - c*| + |A_j - A*| r_j + R_j   for every j

(the triangle inequality on each piece, with x - q_j bounded by r_j). Substituting the inputs'
own affine forms for x keeps the dependency of the next position on the current one,
pos + step(pos + b, prev): the contraction that interval hulls of pieces lose.

Float rounding: c* and A* are any chosen floats; only d* must be rounded up, which it is with a
relative margin on every term of its sum (below), and the substitution runs on the affine
arithmetic's own rounded operations.

Cost: the unsplit step's work on B·m³·m_prev³ rows (one CROWN call on as many boxes: the
actor's own sub-boxes are not needed inside a piece).
"""

from __future__ import annotations

import numpy as np

from .affine import ETA, Aff, U
from .affine import stack as aff_stack
from .interval import Interval


def piece_boxes(box: Interval, m: int) -> Interval:
    """(B·m³, 3) the boxes of an m×m×m grid over each of the B boxes (B, 3), row b's pieces at
    rows b·m³ .. (b + 1)·m³ - 1; adjacent pieces share their float edges and the outer edges
    are the box's own, so the pieces cover the box."""
    t = np.arange(m + 1) / m
    edges = box.lo[:, :, None] + (box.hi - box.lo)[:, :, None] * t  # (B, 3, m + 1)
    edges[:, :, 0], edges[:, :, -1] = box.lo, box.hi
    idx = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
    ax = np.arange(3)[None, :]
    lo, hi = edges[:, ax, idx], edges[:, ax, idx + 1]  # (B, m³, 3)
    return Interval(lo.reshape(-1, 3), hi.reshape(-1, 3))


def pieced_step(displacement, perceived: Aff, prev: Aff | None, m: int, m_prev: int) -> Aff:
    """The limited displacement (B, 3) over the perceived set `perceived` (B, 3) and the previous
    displacement `prev` (B, 3, or None), bounded on the pieces of an m³ grid over the perceived
    box times an m_prev³ grid over the previous displacement's box, and joined.
    displacement(perceived_rows, prev_rows) -> Aff is the unsplit step (raises Unbounded where
    it cannot bound a piece; so does this)."""
    inputs = [perceived] if prev is None else [perceived, prev]
    grids = [m] if prev is None else [m, m_prev]
    sym = perceived.sym
    B = perceived.c.shape[0]
    counts = [g**3 for g in grids]
    M = int(np.prod(counts))
    local, centres, radii, idx = [], [], [], []
    for i, (v, g) in enumerate(zip(inputs, grids, strict=True)):
        boxes = piece_boxes(Interval(v.lo, v.hi), g)  # (B·g³, 3)
        # the product grid: input i's piece index varies with period prod(counts[i + 1:])
        inner = int(np.prod(counts[i + 1:]))
        order = np.arange(B * M)
        piece = (order // inner) % counts[i] + (order // M) * counts[i]
        box = Interval(boxes.lo[piece], boxes.hi[piece])
        first = sym.n
        loc = Aff.from_interval(box, sym)
        cols = np.arange(first, first + 3)
        local.append(loc)
        centres.append(loc.c)
        radii.append(loc.coefficients(cols)[:, np.arange(3), np.arange(3)])
        idx.append(cols)
    step = displacement(local[0], local[1] if prev is not None else None)
    k = 3 * len(inputs)
    q_j = np.concatenate(centres, 1).reshape(B, M, k)
    r = np.concatenate(radii, 1).reshape(B, M, k)
    return join(step, inputs, q_j, r, np.concatenate(idx))


def join(step: Aff, inputs: list[Aff], q_j: np.ndarray, r: np.ndarray, idx: np.ndarray) -> Aff:
    """The join of the pieces' steps (B·M, 3) into one affine value (B, 3) in the inputs' affine
    forms (x = the inputs side by side, (B, k); see the module docstring: P̃ there is x here).
    Every column of a piece's step but the local symbols' (its own fresh symbols, and any older
    one) is folded into R_j: sound whatever the displacement reads."""
    B, M, kdim = q_j.shape
    n = step.cols.size + kdim  # a bound on the terms of every sum below
    c = step.c.reshape(B, M, 3)
    Gs = step.coefficients(idx).reshape(B, M, 3, kdim)  # (B, M, out, k): coefficients of the local symbols
    own = ~np.isin(step.cols, idx)
    R = np.abs(step.G[..., own]).sum(-1).reshape(B, M, 3) + step.d.reshape(B, M, 3)
    A = Gs / r[:, :, None, :]  # (B, M, out, k)
    # A_j in floats is Gs / r (1 + δ), |δ| <= u: its error times |x - q_j| <= r is <= u |Gs|
    R = R + 2.0 * U * np.abs(Gs).sum(-1)
    A_star = A.mean(axis=1)  # (B, out, k)
    x = [v[:, i] for v in inputs for i in range(3)]
    q = np.stack([xi.c for xi in x], 1)  # (B, k): the reference point
    dq = q_j - q[:, None, :]
    off = c - np.einsum("boi,bmi->bmo", A_star, dq)
    w = np.einsum("bmoi,bmi->bmo", np.abs(A - A_star[:, None]), r) + R
    # rounding of off and w (a few operations on each of at most n + k terms, all bounded by
    # the magnitudes below), taken with a wide relative margin
    mag = np.abs(c) + np.einsum("boi,bmi->bmo", np.abs(A_star), np.abs(dq) + np.abs(q_j) + np.abs(q)[:, None, :])
    slack = (n + 16) * 4.0 * U * (mag + w) + ETA
    hi, lo = (off + w + slack).max(axis=1), (off - w - slack).min(axis=1)
    c_star = 0.5 * (hi + lo)
    d_star = np.maximum(hi - c_star, c_star - lo) * (1 + 8 * U) + ETA
    parts = []
    for o in range(3):
        lin = x[0].scale(A_star[:, o, 0])
        for i in range(1, kdim):
            lin = lin + x[i].scale(A_star[:, o, i])
        const = c_star[:, o] - np.einsum("bi,bi->b", A_star[:, o], q)
        err = (kdim + 4) * 2.0 * U * (np.abs(c_star[:, o]) + np.einsum("bi,bi->b", np.abs(A_star[:, o]), np.abs(q))) + ETA
        parts.append(lin + Aff(const, np.zeros((B, 0)), d_star[:, o] + err, step.sym))
    return aff_stack(parts)


def narrower(a: Aff, b: Aff) -> Aff:
    """Elementwise the tighter of two affine enclosures of one value on one Symbols (each
    element's enclosure holds for every symbol value, so any mix of elements does)."""
    return Aff.where(b.rad < a.rad, b, a)

