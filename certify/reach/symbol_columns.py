"""The column layout of an affine value's generator matrix (certify.reach.affine): a value stores
the coefficients of the symbols it depends on only, G[..., k] being symbol cols[k]'s (cols sorted,
shared by every row of the value), not one column per symbol of the whole computation.

Why: a computation allocates a fresh symbol per element of every nonlinear operation, and a value
depends on a few of them; on the README's verify example a value had a median 67 nonzero columns
out of 1,994 allocated (95% of a dense matrix zeros, each copied and re-summed by every operation).
Operands on different columns are aligned on the union of theirs: O(rows · |union|) per operation
instead of O(rows · symbols allocated)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=4096)
def prefix(m: int) -> np.ndarray:
    """Columns 0..m-1 (the dense layout), read-only: shared by every value that has it."""
    out = np.arange(m)
    out.setflags(write=False)
    return out


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a is b or (a.shape == b.shape and bool(np.array_equal(a, b)))


def union(cols: list[np.ndarray]) -> np.ndarray:
    """The sorted union of several column lists (the first where all are the same)."""
    first = cols[0]
    rest = [c for c in cols[1:] if not same(c, first) and c.size]
    if not rest:
        return first  # every other list is the same or empty (so, if first is empty, all are)
    if not first.size and len(rest) == 1:
        return rest[0]
    return np.unique(np.concatenate([first, *rest]))


def spread(G: np.ndarray, cols: np.ndarray, onto: np.ndarray) -> np.ndarray:
    """G (S + (len(cols),)) on the columns `onto` (a superset of cols): G itself where they are the
    same, else a new array with zeros in the columns G does not have."""
    if same(cols, onto):
        return G
    out = np.zeros(G.shape[:-1] + (onto.size,))
    if cols.size:
        pos = np.searchsorted(onto, cols)
        if pos[-1] - pos[0] + 1 == pos.size:  # a contiguous run: a slice, not a scatter
            out[..., pos[0] : pos[0] + pos.size] = G
        else:
            out[..., pos] = G
    return out


def positions(cols: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For global symbol indices idx: (where each sits in cols, whether cols has it)."""
    pos = np.searchsorted(cols, idx)
    pos = np.minimum(pos, max(cols.size - 1, 0))
    has = cols[pos] == idx if cols.size else np.zeros(idx.shape, dtype=bool)
    return pos, has
