"""Zonotope order reduction of affine values (Girard 2005): how the reachable set's symbols stay
few across steps."""

from __future__ import annotations

import numpy as np

from .affine import ETA, Aff, Symbols, U
from .symbol_columns import spread, union


def reduce_order(states: list[Aff], keep: int) -> list[Aff]:
    """Zonotope order reduction (Girard 2005) of values that share symbols, row by row: keep each
    row's `keep` symbols with the largest total |coefficient| over all the values, fold the rest,
    and every value's independent error d, into one fresh symbol per element (a box: sound, since
    |Σ_rest g_j ε_j| + d <= Σ_rest |g_j| + d), and drop the other columns. Moving d onto symbols
    matters: an error left in d is re-amplified by every later step without cancellation (the
    wrapping effect), one on a symbol is carried through each step's linearisation. Rows keep
    different symbols (they are independent), so a row's result does not depend on the others.
    Returns the values on a fresh `Symbols`: the kept ones, then the boxes' ones."""
    cols = union([s.cols for s in states])  # the symbols the values have (not every one allocated)
    n = cols.size
    rows = states[0].c.shape[0]
    Gs = [spread(s.G, s.cols, cols).reshape(rows, -1, n) for s in states]  # (rows, elements, n)
    score = sum(np.abs(G).sum(axis=1) for G in Gs)  # (rows, n)
    k = min(keep, n)
    order = np.argsort(-score, axis=1, kind="stable")
    kept = np.sort(order[:, :k], axis=1)  # (rows, k)
    drop = np.ones((rows, n), dtype=bool)
    np.put_along_axis(drop, kept, False, axis=1)
    sizes = [G.shape[1] for G in Gs]  # elements per row of each value
    new = Symbols()
    new.n = k + sum(sizes)
    out, at = [], k
    for s, G, m in zip(states, Gs, sizes, strict=True):
        folded = np.where(drop[:, None, :], np.abs(G), 0.0).sum(axis=-1)  # (rows, m)
        box = (folded + s.d.reshape(rows, m)) * (1 + (n - k + 4) * U) + ETA
        H = np.zeros((rows, m, new.n))
        H[:, :, :k] = np.take_along_axis(G, kept[:, None, :], axis=2)
        H[:, np.arange(m), at + np.arange(m)] = box
        out.append(Aff(s.c, H.reshape(s.c.shape + (new.n,)), np.zeros(s.c.shape), new))
        at += m
    return out
