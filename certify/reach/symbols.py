"""The noise symbols of affine arithmetic (certify.reach.affine): one counter per computation,
and the fresh symbol of every element of a row; the unit roundoff, the underflow floor and the
rounding bound of a few float operations."""

from __future__ import annotations

import numpy as np

U = 2.0**-53
ETA = 1e-290  # absolute floor of a rounding error (underflow)


class Symbols:
    """Allocates fresh noise symbols for one computation."""

    def __init__(self) -> None:
        self.n = 0

    def fresh(self, count: int) -> np.ndarray:
        idx = np.arange(self.n, self.n + count)
        self.n += count
        return idx


def _fresh(sym: Symbols, shape: tuple) -> np.ndarray:
    """The fresh symbol of every element (flattened, row-major) of an array of `shape`: one per
    element of a row, the same indices in every row."""
    per = int(np.prod(shape[1:])) if len(shape) > 1 else 1
    size = int(np.prod(shape)) if shape else 1
    return sym.fresh(per)[np.arange(size) % per]


def _rnd(c: np.ndarray, G: np.ndarray) -> np.ndarray:
    """A bound on the rounding error of computing (c, G) by a few float operations per entry."""
    return 4.0 * U * (np.abs(c) + np.abs(G).sum(axis=-1)) + ETA
